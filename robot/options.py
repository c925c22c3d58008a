"""Validated command-line options: argparse converters that check an option the way
`robot.config` checks a config field (range with its unit, finite, paths), and
`ArgParser`, whose errors read ``prog: error: --option: what is allowed, got ...``
(exit status 2). Standard library only, like `robot.config`.
"""
from __future__ import annotations

import argparse
import math
import os
import re
from pathlib import Path
from typing import Callable

from robot.config import ConfigError, check_lcm_url

class ArgParser(argparse.ArgumentParser):
    """argparse whose errors read ``prog: error: --option: what is allowed, got ...``
    (exit status 2); sub-parsers are of the same class."""

    def error(self, message: str):
        super().error(message.removeprefix("argument "))


def _bad(msg: str):
    return argparse.ArgumentTypeError(msg)


def _range_text(lo, hi, unit: str, lo_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo}, {hi}]" + (f" {unit}" if unit else "")


def float_arg(lo: float, hi: float, unit: str = "", *, lo_open: bool = False) -> Callable[[str], float]:
    """argparse type: a finite number in [lo, hi] (``lo_open``: (lo, hi])."""
    rng = _range_text(lo, hi, unit, lo_open)

    def conv(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise _bad(f"must be a number in {rng}, got {s!r}") from None
        if not math.isfinite(v) or v < lo or v > hi or (lo_open and v == lo):
            raise _bad(f"must be a finite number in {rng}, got {s!r}")
        return v
    conv.__name__ = "number"
    return conv


def int_arg(lo: int, hi: int, unit: str = "") -> Callable[[str], int]:
    """argparse type: an integer in [lo, hi]."""
    rng = _range_text(lo, hi, unit, False)

    def conv(s: str) -> int:
        try:
            v = int(s.strip(), 10)
        except ValueError:
            raise _bad(f"must be an integer in {rng}, got {s!r}") from None
        if not lo <= v <= hi:
            raise _bad(f"must be an integer in {rng}, got {s!r}")
        return v
    conv.__name__ = "integer"
    return conv


def float_list_arg(lo: float, hi: float, unit: str = "", max_len: int = 100) -> Callable[[str], list[float]]:
    """argparse type: comma-separated finite numbers, each in [lo, hi], 1..max_len of them."""
    one = float_arg(lo, hi, unit)

    def conv(s: str) -> list[float]:
        parts = [x for x in s.split(",")]
        if not s.strip() or len(parts) > max_len:
            raise _bad(f"must be 1..{max_len} comma-separated numbers in "
                       f"{_range_text(lo, hi, unit, False)}, got {s!r}")
        out = []
        for x in parts:
            try:
                out.append(one(x))
            except argparse.ArgumentTypeError as e:
                raise _bad(f"each value {e}") from None
        return out
    conv.__name__ = "list"
    return conv


def path_arg(kind: str = "file") -> Callable[[str], Path]:
    """argparse type: an existing file (``kind="file"``) or directory (``"dir"``)."""
    def conv(s: str) -> Path:
        if not s:
            raise _bad(f"must name an existing {kind}, got ''")
        p = Path(s)
        if not p.exists():
            raise _bad(f"no such {kind}: {s!r}")
        if kind == "file" and not p.is_file():
            raise _bad(f"must be a regular file, got {s!r}")
        if kind == "dir" and not p.is_dir():
            raise _bad(f"must be a directory, got {s!r}")
        if not os.access(p, os.R_OK):
            raise _bad(f"not readable: {s!r}")
        return p
    conv.__name__ = kind
    return conv


IMAGE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".eps", ".ps", ".tif", ".tiff", ".webp")


def out_path_arg(suffix: str | tuple[str, ...] | None = None,
                 allow_empty: bool = False) -> Callable[[str], str]:
    """argparse type: a file to write: its directory exists, it is not a directory;
    with ``suffix`` (".png", or a tuple of them) it must end so. ``allow_empty``: ''
    means "none"."""
    suffixes = (suffix,) if isinstance(suffix, str) else suffix
    def conv(s: str) -> str:
        if s == "" and allow_empty:
            return s
        if not s.strip():
            raise _bad("must be a file name, got ''")
        p = Path(s)
        if p.is_dir() or s.endswith(os.sep):
            raise _bad(f"must be a file, {s!r} is a directory")
        parent = p.parent if str(p.parent) else Path(".")
        if not parent.is_dir():
            raise _bad(f"directory {str(parent)!r} does not exist (for {s!r})")
        if suffixes and p.suffix.lower() not in suffixes:
            raise _bad(f"must end in {' | '.join(suffixes)}, got {s!r}")
        return s
    conv.__name__ = "file"
    return conv


def dir_arg(create: bool = True) -> Callable[[str], str]:
    """argparse type: a directory to work in (created later if missing, when ``create``);
    an existing non-directory, or a missing parent, is refused."""
    def conv(s: str) -> str:
        if not s.strip():
            raise _bad("must be a directory name, got ''")
        p = Path(s)
        if p.exists() and not p.is_dir():
            raise _bad(f"{s!r} exists and is not a directory")
        if not p.exists() and not (create and p.parent.is_dir()):
            raise _bad(f"no such directory: {s!r}")
        return s
    conv.__name__ = "directory"
    return conv


def text_arg(max_len: int = 200) -> Callable[[str], str]:
    """argparse type: a non-empty string of printable characters, at most ``max_len``."""
    def conv(s: str) -> str:
        if not s or len(s) > max_len or not s.isprintable():
            raise _bad(f"must be 1..{max_len} printable characters, got {s!r}")
        return s
    conv.__name__ = "text"
    return conv


def regex_arg(s: str) -> str:
    """argparse type: a non-empty regular expression that compiles."""
    if not s:
        raise _bad("must be a regular expression, got ''")
    try:
        re.compile(s)
    except re.error as e:
        raise _bad(f"not a valid regular expression ({e}): {s!r}") from None
    return s


def lcm_url_arg(max_ttl: int = 0) -> Callable[[str], str]:
    """argparse type: an LCM URL (known provider, ttl at most ``max_ttl``)."""
    def conv(s: str) -> str:
        try:
            return check_lcm_url(s, max_ttl, "URL")
        except ConfigError as e:
            raise _bad(str(e)) from None
    conv.__name__ = "URL"
    return conv


def finite_arg(name: str):
    """argparse type: a finite number, the error naming the option."""
    def conv(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {s!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {s!r}")
        return v
    return conv
