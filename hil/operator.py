"""Operator side: one-shot commands (``hil cmd``, hil.operator_cmd), the interactive
console (``hil console``, hil.console), and command scripts (hil.operator_script), over
the shared client plumbing of hil.operator_client.

    python -m hil.operator cmd ...         # = hil cmd ...
    python -m hil.operator console ...     # = hil console ...
"""
from __future__ import annotations

import sys

from hil.operator_client import EXIT_USAGE
__all__ = ["cmd_main", "console_main", "main"]


def cmd_main(argv=None, lc=None) -> int:
    from hil.operator_cmd import cmd_main as main
    return main(argv, lc)


def console_main(argv=None, lc=None) -> int:
    from hil.console import console_main as main
    return main(argv, lc)


def main(argv=None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["cmd"]:
        return cmd_main(args[1:])
    if args[:1] == ["console"]:
        return console_main(args[1:])
    print("usage: hil {cmd|console} ...   (python -m hil.operator {cmd|console} ...)", file=sys.stderr)
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
