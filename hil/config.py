"""Typed, validated configuration from TOML.

`load(path, cls, limits)` builds the (nested, frozen) dataclass `cls` from a TOML file:
every field must be present with the right type (int accepted for float), unknown
keys are rejected, numbers must be finite and inside `limits` (dotted names).
Errors name the file, the field and the limit, and nothing is built half-way.
"""
from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import typing
from typing import Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG_DIR = os.path.join(ROOT, "config")


class ConfigError(ValueError):
    pass


def _check_number(name: str, v: Any, limits: dict[str, tuple[float, float]], src: str) -> None:
    if not math.isfinite(v):
        raise ConfigError(f"{src}: {name} must be a finite number, got {v}")
    if name in limits:
        lo, hi = limits[name]
        if not lo <= v <= hi:
            raise ConfigError(f"{src}: {name} = {v} is outside [{lo}, {hi}]")


def build(cls, data: dict, limits: dict[str, tuple[float, float]], src: str, prefix: str = ""):
    if not isinstance(data, dict):
        raise ConfigError(f"{src}: {prefix.rstrip('.') or 'top level'} must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = set(data) - set(fields)
    if unknown:
        raise ConfigError(f"{src}: unknown field(s) {', '.join(prefix + u for u in sorted(unknown))}")
    kw = {}
    for name, f in fields.items():
        full = prefix + name
        if name not in data:
            raise ConfigError(f"{src}: missing field {full}")
        v = data[name]
        t = hints[name]
        if dataclasses.is_dataclass(t):
            kw[name] = build(t, v, limits, src, full + ".")
            continue
        origin = typing.get_origin(t)
        if t is bool:
            if not isinstance(v, bool):
                raise ConfigError(f"{src}: {full} must be true or false, got {v!r}")
        elif t is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"{src}: {full} must be a number, got {v!r}")
            v = float(v)
            _check_number(full, v, limits, src)
        elif t is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigError(f"{src}: {full} must be an integer, got {v!r}")
            _check_number(full, v, limits, src)
        elif t is str:
            if not isinstance(v, str):
                raise ConfigError(f"{src}: {full} must be a string, got {v!r}")
        elif origin is tuple:
            if not isinstance(v, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                raise ConfigError(f"{src}: {full} must be a list of numbers, got {v!r}")
            for x in v:
                _check_number(full, float(x), limits, src)
            v = tuple(float(x) for x in v)
        kw[name] = v
    return cls(**kw)


def read_toml(path) -> dict:
    """The TOML file as a dict; ConfigError naming the file if missing or invalid."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None


def load(path: str, cls, limits: dict[str, tuple[float, float]] | None = None):
    return build(cls, read_toml(path), limits or {}, path)


def finite_arg(name: str):
    """argparse type: a finite number, the error naming the option."""
    import argparse

    def conv(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {s!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {s!r}")
        return v
    return conv


def config_path(name: str) -> str:
    return os.path.join(CONFIG_DIR, name)
