"""``r2r recipe show NAME --json``: a built-in (or file) recipe in the schema ``--recipe FILE`` reads."""

from __future__ import annotations

import argparse
import json
from typing import Any

from control_core.recipe import BUILTIN_NAMES, load_recipe


def add_parser(sub: Any) -> None:
    p = sub.add_parser("recipe", help="show recipes")
    rsub = p.add_subparsers(dest="recipe_command", metavar="ACTION", required=True)
    show = rsub.add_parser("show", help="print a recipe")
    show.add_argument("name", help="built-in recipe name or recipe JSON file")
    show.add_argument("--json", action="store_true", help="print the recipe as JSON (the schema --recipe reads)")
    show.set_defaults(func=_show)
    ls = rsub.add_parser("list", help="list the built-in recipes")
    ls.set_defaults(func=_list)


def _show(args: argparse.Namespace) -> int:
    r = load_recipe(args.name)
    if args.json:
        print(json.dumps(r.model_dump(mode="json"), indent=2))
        return 0
    print(f"{r.name}: {r.description}")
    print(f"  yarn {r.yarn.name}, rolls u={r.rolls.unwinder_radius_m} m r={r.rolls.rewinder_radius_m} m "
          f"core={r.rolls.core_radius_m} m, {len(r.profile)} segments, {r.duration_s} s")
    for i, s in enumerate(r.profile):
        print(f"  [{i}] {s.duration_s:6.1f} s  T={s.tension_n:5.2f} N  "
              f"v={s.line_speed_m_s:+5.2f} m/s  ramp {s.ramp_s} s")
    return 0


def _list(args: argparse.Namespace) -> int:
    for name in BUILTIN_NAMES:
        print(name)
    return 0
