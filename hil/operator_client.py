"""What ``hil cmd`` and ``hil console`` share to talk to a controller as its operator:
the ``--lcm-url`` / ``--key`` options, opening LCM, and sending one command for its ack."""
from __future__ import annotations

import argparse

from robot.options import lcm_url_arg
from lcmtypes import channels
from lcmtypes.messages import CommandAck, OperatorCommand, SimCommand

from hil.cli_vocabulary import renamed

EXIT_ACCEPTED, EXIT_REFUSED, EXIT_USAGE, EXIT_NO_ACK = 0, 1, 2, 3


def add_lcm_url(ap: argparse.ArgumentParser) -> None:
    """``--lcm-url`` (ttl at most 1: the operator may sit on the next host) and the
    refusal of the old ``--url``."""
    ap.add_argument("--lcm-url", type=lcm_url_arg(1), default=None, metavar="URL",
                    help=f"LCM URL (default $LCM_DEFAULT_URL or {channels.DEFAULT_HIL_URL}; "
                    "ttl at most 1)")
    renamed(ap, "--url", "--lcm-url")


def key_file(s: str) -> bytes:
    """argparse type of ``--key``: the HMAC key read from a file."""
    from robot.config import ConfigError
    from hil.process_config import read_hmac_key
    try:
        return read_hmac_key(s, "key file")
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_key(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--key", type=key_file, default=None, metavar="FILE",
                    help="HMAC key file: sign the commands (controllers with lcm.hmac_key_file)")


def open_lcm(url: str | None):
    """An LCM instance on ``url`` (None: $LCM_DEFAULT_URL or the HIL default)."""
    import lcm
    return lcm.LCM(channels.resolve_url(url))


def send_command(lc, cmd: OperatorCommand | SimCommand, timeout_s: float = 1.0,
                 retries: int = 2, client=None) -> CommandAck:
    """Publish ``cmd`` and return its ack (TimeoutError when none comes)."""
    from lcmtypes.command_channel import CommandClient
    if client is not None:
        return client.send(cmd, timeout_s=timeout_s, retries=retries)
    kind = "operator" if isinstance(cmd, OperatorCommand) else "sim"
    client = CommandClient(lc, kind=kind)
    try:
        return client.send(cmd, timeout_s=timeout_s, retries=retries)
    finally:
        client.close()
