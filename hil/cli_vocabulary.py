"""The option names every ``hil`` subcommand shares, and the refusal of the old ones.

One name for one thing: a push is ``--impulse NS --direction D [--phase F]
[--push-duration S]``, the LCM address is ``--lcm-url URL``, and ``--duration S`` only
ever means how long to run. An option renamed to this vocabulary stays known under its
old name only to be refused with exit status 2 and a message naming the new name
(``error: --push-impulse was renamed --impulse``), so a script written for the old
name fails loudly instead of being misread.
"""
from __future__ import annotations

import argparse
from typing import Callable

DIRECTIONS = ("left", "right", "forward", "backward")
PACKAGE = "hubo-hil"


class _Renamed(argparse.Action):
    """Refuses an old option name, naming the new one (exit 2 via ``parser.error``)."""

    def __init__(self, option_strings, dest, new: str = "", **kw):
        kw.pop("default", None)
        super().__init__(option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                         nargs="?", help=argparse.SUPPRESS)
        self.new = new

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error(f"{option_string} was renamed {self.new}")


def renamed(parser: argparse.ArgumentParser, old: str, new: str) -> None:
    """Make ``old`` an error naming ``new`` in ``parser`` (hidden from --help)."""
    parser.add_argument(old, action=_Renamed, new=new)


def add_push_options(p: argparse.ArgumentParser, impulse_type: Callable, *, impulse_default=None,
                     direction_default: str | None = None, duration_type: Callable,
                     duration_default: float = 0.1, impulse_help: str | None = None) -> None:
    """``--impulse``, ``--direction``, ``--push-duration`` (required when no default),
    and the refusal of ``--push-impulse`` / ``--push-direction``."""
    p.add_argument("--impulse", type=impulse_type, metavar="NS", help=impulse_help,
                   **({"required": True} if impulse_default is None else {"default": impulse_default}))
    p.add_argument("--direction", choices=DIRECTIONS,
                   **({"required": True} if direction_default is None else {"default": direction_default}))
    p.add_argument("--push-duration", type=duration_type, default=duration_default, metavar="S",
                   help="how long the push force acts (s)")
    renamed(p, "--push-impulse", "--impulse")
    renamed(p, "--push-direction", "--direction")


def version() -> str:
    """The installed package's version (``hil --version``)."""
    from importlib.metadata import PackageNotFoundError, version as v
    try:
        return f"hil {v(PACKAGE)}"
    except PackageNotFoundError:
        return f"hil (package {PACKAGE} not installed: version unknown)"
