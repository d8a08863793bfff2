"""``skyform generate``: write a valid test show of any size."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from shared.errors import SkyformError
from shared.show import parse_show
from shared.show.generate import KINDS, generate
from shared.text import counted

__all__ = ["register"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("generate", help="write a test show (demo, ring, grid, sphere)")
    p.add_argument("kind", choices=KINDS)
    p.add_argument("--drones", type=int, required=True)
    p.add_argument("--out", required=True, help="output file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    doc = generate(args.kind, args.drones)
    show = parse_show(doc)
    try:
        Path(args.out).write_text(json.dumps(doc, separators=(",", ":")) + "\n")
    except OSError as exc:
        raise SkyformError("cannot write the show", where=args.out, why=str(exc)) from None
    n = counted(show.drones, "drone")
    print(f"wrote {args.out}: {show.name!r}, {n}, {show.duration:.1f} s")
    return 0
