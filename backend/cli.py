"""The ``r2r`` command line: one sub-command per module in ``backend.commands``.

Each command module exposes ``add_parser(subparsers)`` registering its parser with
``set_defaults(func=...)``; ``func(args) -> int`` is the exit code. Bad input is reported as one
line on stderr (``r2r: error: ...``) with a non-zero exit, and nothing is written.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from control_core.errors import R2RError

COMMANDS = ("simulate", "recipe", "sysid", "train", "evaluate", "bench", "worker", "serve", "backup", "restore")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Every command's parser, or with ``only`` (a name of :data:`COMMANDS`) that one command's: a command's
    module imports what it needs (``train`` scikit-learn, ``simulate`` the plots), so ``r2r serve`` does not
    pay ~1.5 s of CPU importing what another command uses."""
    parser = argparse.ArgumentParser(prog="r2r", description="R2R Supervisor: control, monitoring and HMI "
                                     "for a roll-to-roll yarn line.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in (only,) if only in COMMANDS else COMMANDS:
        try:
            module = importlib.import_module(f"backend.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"backend.commands.{name}":
                continue  # command not built yet
            raise
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(words[0] if words else None)
    args = parser.parse_args(words)
    try:
        code: int = args.func(args)
    except R2RError as exc:
        print(f"r2r {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
