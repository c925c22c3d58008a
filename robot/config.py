"""Typed, validated configuration from TOML, and validated command-line options.

`load(path, cls, limits)` builds the (nested, frozen) dataclass `cls` from a TOML file:
every field must be present with the right type (int accepted for float), unknown
keys are rejected, numbers must be finite and inside `limits`, strings inside
`choices`. Errors name the file, the field, the value and the limit, and nothing is
built half-way.

A limits table maps a dotted field name to ``(lo, hi, unit)``; it is the one place
where a config file kind states what each number may be (`missing_limits` lists the
numeric fields a table forgets, for the tests). The argparse converters that
check an option the same way are in `robot.options`.

Only the standard library is imported here: every config file kind of every package
(controller, process, buses, fake robot) is loaded through this module.
"""
from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import types
import typing
from pathlib import Path
from typing import Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG_DIR = os.path.join(ROOT, "config")

Limits = dict[str, tuple]          # dotted field -> (lo, hi, unit)


class ConfigError(ValueError):
    """Invalid configuration; the message names the file, the field, the value and the limit."""


# ------------------------------------------------------------------ numbers
def limit_text(lim: tuple) -> str:
    """``[lo, hi] unit`` of a limits-table entry."""
    lo, hi = lim[0], lim[1]
    unit = lim[2] if len(lim) > 2 and lim[2] else ""
    return f"[{lo}, {hi}]" + (f" {unit}" if unit else "")


def check_number(name: str, v: Any, limits: Limits, src: str, key: str | None = None) -> None:
    """ConfigError unless ``v`` is finite and inside ``limits[key]`` (``key`` defaults
    to ``name``; when listed)."""
    if not math.isfinite(v):
        raise ConfigError(f"{src}: {name} must be a finite number, got {v}")
    lim = limits.get(name if key is None else key)
    if lim is not None and not lim[0] <= v <= lim[1]:
        raise ConfigError(f"{src}: {name} = {v!r} is outside {limit_text(lim)}")


def _optional(t: Any) -> tuple[Any, bool]:
    """(X, True) for ``X | None``, else (t, False)."""
    if typing.get_origin(t) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(t) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(t)) == 2:
            return args[0], True
    return t, False


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def build(cls, data: dict, limits: Limits, src: str, prefix: str = "", *,
          choices: dict[str, tuple[str, ...]] | None = None, defaults: bool = False,
          key: str | None = None):
    """The dataclass ``cls`` from the TOML table ``data``.

    ``prefix`` names the table in messages (``bus[leg_l_upper].``), ``key`` in the
    limits and choices tables (``bus.``; default ``prefix``). ``choices``: dotted
    field -> allowed strings. ``defaults``: a field missing from ``data`` takes the
    dataclass default (files whose tables may be partial); without it every field
    must be present (files that state every value)."""
    choices = choices or {}
    key = prefix if key is None else key
    if not isinstance(data, dict):
        raise ConfigError(f"{src}: {prefix.rstrip('.') or 'top level'} must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = set(data) - set(fields)
    if unknown:
        raise ConfigError(f"{src}: unknown field(s) {', '.join(prefix + u for u in sorted(unknown))}"
                          f" (allowed: {', '.join(sorted(fields))})")
    kw = {}
    for name, f in fields.items():
        full = prefix + name
        if name not in data:
            has_default = (f.default is not dataclasses.MISSING
                           or f.default_factory is not dataclasses.MISSING)
            if defaults and has_default:
                continue
            raise ConfigError(f"{src}: missing field {full}")
        kw[name] = _value(data[name], hints[name], full, key + name, limits, choices, src,
                          defaults)
    return cls(**kw)


def _value(v: Any, t: Any, full: str, k: str, limits: Limits, choices: dict, src: str,
           defaults: bool) -> Any:
    """One field's value: ``full`` is its name in messages, ``k`` in the tables."""
    t, _ = _optional(t)
    if dataclasses.is_dataclass(t):
        return build(t, v, limits, src, full + ".", choices=choices, defaults=defaults,
                     key=k + ".")
    origin = typing.get_origin(t)
    if t is bool:
        if not isinstance(v, bool):
            raise ConfigError(f"{src}: {full} must be true or false, got {v!r}")
    elif t is float:
        if not _is_number(v):
            raise ConfigError(f"{src}: {full} must be a number, got {v!r}")
        v = float(v)
        check_number(full, v, limits, src, k)
    elif t is int:
        if not isinstance(v, int) or isinstance(v, bool):
            raise ConfigError(f"{src}: {full} must be an integer, got {v!r}")
        check_number(full, v, limits, src, k)
    elif t is str:
        if not isinstance(v, str):
            raise ConfigError(f"{src}: {full} must be a string, got {v!r}")
        if k in choices and v not in choices[k]:
            raise ConfigError(f"{src}: {full} = {v!r} must be one of {' | '.join(choices[k])}")
    elif origin is tuple:
        item = typing.get_args(t)[0]
        if item is str:
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                raise ConfigError(f"{src}: {full} must be a list of strings, got {v!r}")
            return tuple(v)
        if not isinstance(v, list) or not all(_is_number(x) for x in v):
            raise ConfigError(f"{src}: {full} must be a list of numbers, got {v!r}")
        for x in v:
            check_number(full, float(x), limits, src, k)
        v = tuple(float(x) for x in v)
    else:  # pragma: no cover - a dataclass field of a type this loader does not know
        raise TypeError(f"{full}: cannot load a field of type {t!r} from TOML")
    return v


def numeric_fields(cls, prefix: str = "") -> list[str]:
    """Dotted names of every int / float / number-tuple field of ``cls`` (nested)."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        t, _ = _optional(hints[f.name])
        if dataclasses.is_dataclass(t):
            out += numeric_fields(t, prefix + f.name + ".")
        elif t in (int, float) or (typing.get_origin(t) is tuple
                                   and typing.get_args(t)[0] in (int, float)):
            out.append(prefix + f.name)
    return out


def missing_limits(cls, limits: Limits, prefix: str = "") -> list[str]:
    """The numeric fields of ``cls`` without an entry (with a unit) in ``limits``."""
    return [n for n in numeric_fields(cls, prefix)
            if n not in limits or len(limits[n]) < 3 or not limits[n][2]]


# ------------------------------------------------------------------ files
def read_toml(path) -> dict:
    """The TOML file as a dict; ConfigError naming the file if missing or invalid."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a config file") from None
    except PermissionError:
        raise ConfigError(f"{path}: cannot read the config file (permission denied)") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML (not UTF-8: {e.reason})") from None


def load(path: str, cls, limits: Limits | None = None, **kw):
    return build(cls, read_toml(path), limits or {}, str(path), **kw)


def existing_file(path: str | os.PathLike, what: str) -> Path:
    """``path`` if it is a readable regular file, else ConfigError naming ``what``."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{what} = {str(path)!r}: file not found")
    if not p.is_file():
        raise ConfigError(f"{what} = {str(path)!r}: not a regular file")
    if not os.access(p, os.R_OK):
        raise ConfigError(f"{what} = {str(path)!r}: not readable")
    return p


def config_path(name: str) -> str:
    return os.path.join(CONFIG_DIR, name)


# ------------------------------------------------------------------ LCM URLs
LCM_SCHEMES = ("udpm", "memq", "file", "tcpq", "mpudpm")


def url_ttl(url: str) -> int:
    """The multicast ttl an LCM URL asks for (udpm's default is 0); other providers
    (memq://, file://) send nothing over the network: 0."""
    from urllib.parse import parse_qs, urlsplit
    parts = urlsplit(url)
    if parts.scheme != "udpm":
        return 0
    vals = parse_qs(parts.query).get("ttl", ["0"])
    try:
        return int(vals[-1])
    except ValueError:
        raise ConfigError(f"LCM URL {url!r}: ttl = {vals[-1]!r} is not an integer") from None


def check_lcm_url(url: str, max_ttl: int, what: str = "lcm.url") -> str:
    """``url`` if its scheme is an LCM provider and its ttl is at most ``max_ttl``;
    otherwise ConfigError naming ``what``, the ttl and the limit."""
    from urllib.parse import urlsplit
    try:
        scheme = urlsplit(url).scheme
    except ValueError as e:
        raise ConfigError(f"{what} = {url!r}: not a URL ({e})") from None
    if scheme not in LCM_SCHEMES:
        raise ConfigError(f"{what} = {url!r}: not an LCM URL (scheme one of "
                          f"{', '.join(LCM_SCHEMES)})")
    try:
        ttl = url_ttl(url)
    except ConfigError as e:
        raise ConfigError(f"{what} = {url!r}: {str(e).split(': ', 1)[1]}") from None
    if not 0 <= ttl <= 255:
        raise ConfigError(f"{what} = {url!r}: ttl = {ttl} is outside [0, 255]")
    if ttl > max_ttl:
        raise ConfigError(f"{what} = {url!r}: ttl = {ttl} is above lcm.max_ttl = {max_ttl} "
                          "(the messages would leave this host; raise lcm.max_ttl in the "
                          "config only for a robot on a LAN)")
    return url
