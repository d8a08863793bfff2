"""``skyform validate`` and ``skyform schema``."""

from __future__ import annotations

import argparse
import json
import sys

from shared.errors import ShowError
from shared.show import compile_show, load_show
from shared.show.model import Show
from shared.topology import build_graph

__all__ = ["register"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    v = sub.add_parser(
        "validate",
        help="check a show file",
        description="Exit 0 valid, 1 invalid (every problem listed), 2 unreadable.",
    )
    v.add_argument("show")
    v.add_argument("--json", action="store_true", help="print the findings as JSON")
    v.set_defaults(func=run_validate)
    s = sub.add_parser("schema", help="print the show format's JSON Schema")
    s.set_defaults(func=run_schema)


def run_validate(args: argparse.Namespace) -> int:
    try:
        show = load_show(args.show)
        cs = compile_show(show)
        build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    except ShowError as exc:
        unreadable = not exc.details
        if args.json:
            print(json.dumps({"valid": False, "error": exc.what, "findings": exc.details}))
        else:
            print(f"skyform validate: {exc.message}", file=sys.stderr)
        return 2 if unreadable else 1
    except Exception as exc:
        from shared.errors import SkyformError

        if not isinstance(exc, SkyformError):
            raise
        if args.json:
            print(json.dumps({"valid": False, "error": exc.message, "findings": [exc.message]}))
        else:
            print(f"skyform validate: invalid show: {exc.message}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"valid": True, "name": show.name, "drones": show.drones, "findings": []}))
    else:
        print(f"{args.show}: valid — {show.name!r}, {show.drones} drones, {show.duration:.1f} s")
    return 0


def run_schema(args: argparse.Namespace) -> int:
    print(json.dumps(Show.model_json_schema(), indent=2))
    return 0
