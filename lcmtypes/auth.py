"""Optional authentication of operator commands: HMAC-SHA256 with a shared key.

The tag covers the whole encoded ``operator_command_t`` with ``auth_len = 0`` (LCM
encoding is deterministic, so the receiver re-encodes the decoded message without
its tag and compares). The standard library's ``hmac`` does the work;
``hmac.compare_digest`` keeps the comparison constant-time.
"""
from __future__ import annotations

import hashlib
import hmac

from lcmtypes.hubo_lcm import operator_command_t

TAG_BYTES = 32


def untagged(m: operator_command_t) -> bytes:
    """``m`` encoded without its tag (``m`` itself is left as it was)."""
    auth_len, auth = m.auth_len, m.auth
    m.auth_len, m.auth = 0, b""
    try:
        return m.encode()
    finally:
        m.auth_len, m.auth = auth_len, auth


def sign(m: operator_command_t, key: bytes) -> operator_command_t:
    """Set ``m``'s tag for ``key`` (in place; returns ``m``)."""
    tag = hmac.new(key, untagged(m), hashlib.sha256).digest()
    m.auth_len, m.auth = TAG_BYTES, tag
    return m


def verify(m: operator_command_t, key: bytes) -> str | None:
    """None if ``m`` carries the right tag for ``key``; else why not."""
    if m.auth_len == 0:
        return "not authenticated (no HMAC tag; this controller requires one)"
    if m.auth_len != TAG_BYTES:
        return f"auth_len = {m.auth_len}: an HMAC-SHA256 tag has {TAG_BYTES} bytes"
    want = hmac.new(key, untagged(m), hashlib.sha256).digest()
    if not hmac.compare_digest(want, bytes(m.auth)):
        return "wrong HMAC tag (another key, or the message was altered)"
    return None
