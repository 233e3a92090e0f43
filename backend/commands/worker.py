"""``r2r worker``: run the control worker process alone (the backend normally spawns it)."""

from __future__ import annotations

import argparse
from typing import Any


def add_parser(sub: Any) -> None:
    from control_core.runtime.worker import build_parser

    inner = build_parser()
    p = sub.add_parser("worker", help="run the 1 kHz control worker (shared-memory interface)",
                       description=inner.description, parents=[inner], add_help=False, conflict_handler="resolve")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from control_core.runtime.worker import run_worker

    return run_worker(args)
