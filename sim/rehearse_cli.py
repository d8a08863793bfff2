"""``skyform rehearse``: fly a show headless and print the report."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from shared.control.factory import CONTROLLERS
from shared.errors import ConfigError, SkyformError
from shared.show import load_show
from sim.rehearsal import RehearsalConfig, rehearse
from sim.report import format_comparison, format_report
from sim.wind import parse_wind

__all__ = ["register"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "rehearse",
        help="fly a show headless in simulation and print a report",
        description="Fast rehearsal: the whole fleet in simulated time. Exit 0 on success, "
        "2 on bad input (unreadable show, bad option).",
    )
    p.add_argument("show", help="show file (skyform-show/1 JSON)")
    p.add_argument("--fast", action="store_true", help="fast vectorised mode (the default)")
    p.add_argument("--controller", default="smdo-dsc", choices=CONTROLLERS)
    p.add_argument("--compare", action="store_true", help="run every controller, same wind")
    p.add_argument("--plant", default="multirotor", choices=("multirotor", "seed"))
    p.add_argument("--wind", default="none", help="preset or spec, e.g. steady=5@270,sine=1@0.2")
    p.add_argument("--rate", type=float, default=50.0, help="control rate, Hz (default 50)")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same numbers)")
    p.add_argument("--json", metavar="PATH", help="write the report as JSON ('-' for stdout)")
    p.add_argument("--quiet", action="store_true", help="no text report")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not 5.0 <= args.rate <= 1000.0:
        raise ConfigError("control rate out of range", where="--rate", why="5..1000 Hz")
    show = load_show(args.show)
    parse_wind(args.wind, show.drones, args.seed)  # reject a bad spec before any work
    names = list(CONTROLLERS) if args.compare else [args.controller]
    rows = []
    for name in names:
        cfg = RehearsalConfig(
            controller=name, plant=args.plant, wind=args.wind, rate=args.rate, seed=args.seed
        )
        rows.append(rehearse(show, cfg).report)
    if not args.quiet:
        if args.compare:
            print(format_report(rows[0]))
            print()
            print(format_comparison(rows))
        else:
            print(format_report(rows[0]))
    if args.json:
        doc = {"runs": rows} if args.compare else rows[0]
        text = json.dumps(doc, indent=2)
        if args.json == "-":
            sys.stdout.write(text + "\n")
        else:
            try:
                Path(args.json).write_text(text + "\n")
            except OSError as exc:
                raise SkyformError(
                    "cannot write the JSON report", where=args.json, why=str(exc)
                ) from None
    return 0
