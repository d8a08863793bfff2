"""``skyform rehearse``: fly a show headless, print the report and the safety verdict."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import sim.physics.plant
from shared.control.factory import CONTROLLER_ALIASES, CONTROLLERS
from shared.errors import ConfigError
from shared.renamed import renamed
from shared.show.evaluate import compile_show
from shared.show.files import check_output_file, import_path, write_output
from sim.physics.sensors import SENSORS, SPEC_KEYS, sensor_spec
from sim.physics.wind import check_seed, parse_wind
from sim.rehearsal import RehearsalConfig, RehearsalResult, planned_separation, rehearse
from sim.rehearsal.text import format_comparison, format_report
from sim.rehearsal.verdict import judge

__all__ = ["register"]

_PROGRESS_MIN_STEPS = 150_000
"""Drone-steps × controllers above which a run is long enough for a progress bar."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "rehearse",
        help="fly a show headless in simulation and print a report",
        description="Fast rehearsal: the whole fleet in simulated time, in wind, with faults. "
        "Exit 0 when the safety verdict passes (with --compare: judged on smdo-dsc), 1 when it "
        "fails, 2 on bad input (unreadable show, bad option).",
    )
    p.add_argument("show", help="show: skyform-show/1 JSON, Skybrush .skyc, CSV ZIP or CSV folder")
    p.add_argument("--fast", action="store_true", help="fast vectorised mode (the default)")
    p.add_argument(
        "--controller",
        default="smdo-dsc",
        choices=CONTROLLERS,
        type=renamed("--controller", CONTROLLER_ALIASES),
    )
    p.add_argument("--compare", action="store_true", help="run every controller, same wind")
    p.add_argument(
        "--plant",
        default="multirotor",
        choices=plant_names(),
        type=renamed("--plant", sim.physics.plant.PLANT_ALIASES),
    )
    p.add_argument(
        "--wind",
        default="none",
        help="none|light|moderate|severe or a spec, e.g. steady=6@270,shear,turb=moderate,gust=3",
    )
    p.add_argument(
        "--sensor",
        default="none",
        help=f"sensor model: {'|'.join(SENSORS)}, or a spec of key=value items, a preset "
        f"first if wanted ({', '.join(SPEC_KEYS)}), e.g. rate=10,lat=0.08,sigma_xy=0.016",
    )
    p.add_argument("--latency", type=float, default=None, help="fix latency, s")
    p.add_argument(
        "--spread", type=float, default=0.3, help="actuator time-constant spread (0.3 = ±30 %%)"
    )
    p.add_argument("--no-downwash", action="store_true", help="ignore neighbour downwash")
    p.add_argument("--rate", type=float, default=50.0, help="control rate, Hz (default 50)")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same numbers)")
    p.add_argument(
        "--json", metavar="PATH", help="write the report as JSON ('-': stdout, the text to stderr)"
    )
    p.add_argument("--plot", metavar="PNG", help="write views, errors and observer plots")
    p.add_argument("--animate", metavar="GIF", help="render the flown show (GIF, or .mp4)")
    p.add_argument("--quiet", action="store_true", help="no text report, no progress bar")
    # --- full-stack rehearsal (issue 8): options and dispatch live in sim/fullstack/cli.py ---
    from sim.fullstack.cli import add_wire_args

    add_wire_args(p)
    # --- end full-stack rehearsal ---
    p.set_defaults(func=run)


def plant_names() -> tuple[str, ...]:
    """The ``--plant`` choices: the plants :func:`sim.physics.plant.make_plant` builds."""
    return sim.physics.plant.PLANTS


def _config(args: argparse.Namespace, controller: str) -> RehearsalConfig:
    return RehearsalConfig(
        controller=controller,
        plant=args.plant,
        wind=args.wind,
        rate=args.rate,
        seed=args.seed,
        tau_spread=args.spread,
        sensor=args.sensor,
        latency_s=args.latency,
        downwash=not args.no_downwash,
    )


def run(args: argparse.Namespace) -> int:
    if not 5.0 <= args.rate <= 1000.0:
        raise ConfigError("control rate out of range", where="--rate", why="5..1000 Hz")
    if not 0.0 <= args.spread < 1.0:
        raise ConfigError("spread out of range", where="--spread", why="0 ≤ spread < 1")
    sensor_spec(args.sensor, args.latency)
    check_seed(args.seed)
    if args.animate:
        _check_animation_path(args.animate)
        check_output_file(args.animate, "--animate")
    if args.plot:
        check_plot_path(args.plot)
    if args.json and args.json != "-":
        check_output_file(args.json, "--json")
    wire = getattr(args, "wire", False) and not args.fast
    if not wire:
        from sim.fullstack.cli import refuse_wire_only

        refuse_wire_only(
            args, "--fast runs the fast rehearsal" if args.fast else "add --wire to fly it"
        )
    imp = import_path(args.show)
    show = imp.show
    if imp.format != "json":
        print(f"{args.show}: rehearsing its skyform conversion ({imp.format})", file=sys.stderr)
    for note in imp.notes:
        print(f"note: {note}", file=sys.stderr)
    parse_wind(args.wind, show.drones, args.seed)  # reject a bad spec before any work
    # --- full-stack rehearsal (issue 8) ---
    if wire:
        from sim.fullstack.cli import run_wire_cli, too_big_for_wire

        if not too_big_for_wire(args, show.drones):
            return run_wire_cli(args, imp)
    # --- end full-stack rehearsal ---
    names = list(CONTROLLERS) if args.compare else [args.controller]
    planned = planned_separation(compile_show(show))
    work = show.drones * show.duration * args.rate * len(names)
    bar = not args.quiet and sys.stderr.isatty() and work > _PROGRESS_MIN_STEPS
    results: list[tuple[str, RehearsalResult]] = []
    if bar:
        from rich.progress import Progress, TaskID

        with Progress(transient=True) as prog:
            for name in names:
                task = prog.add_task(f"rehearsing {name}", total=1.0)

                def tick(f: float, task: TaskID = task) -> None:
                    prog.update(task, completed=f)

                res = rehearse(show, _config(args, name), planned=planned, progress=tick)
                results.append((name, res))
    else:
        results = [(n, rehearse(show, _config(args, n), planned=planned)) for n in names]
    rows = [r.scored().to_json() for _, r in results]
    for row in rows:
        row["verdict"] = judge(row, show.limits)
    verdict = rows[0]["verdict"]
    if not args.quiet:
        # stdout is the JSON's with --json -: the text goes to stderr then
        out = sys.stderr if args.json == "-" else sys.stdout
        print(format_report(rows[0]), file=out)
        if args.compare:
            print(file=out)
            print(format_comparison(rows), file=out)
    if args.plot:
        from sim.rehearsal.plots import plot_rehearsal

        write_output(args.plot, lambda: plot_rehearsal(show, results, args.plot))
    if args.animate:
        from sim.rehearsal.plots import animate_rehearsal

        write_output(args.animate, lambda: animate_rehearsal(show, results[0][1], args.animate))
    if args.json:
        doc: dict[str, Any] = {"runs": rows, "verdict": verdict} if args.compare else rows[0]
        text = json.dumps(doc, indent=2)
        if args.json == "-":
            sys.stdout.write(text + "\n")
        else:
            write_output(args.json, lambda: Path(args.json).write_text(text + "\n"))
    return 0 if verdict["pass"] else 1


def check_plot_path(path: str) -> None:
    """Refuse a plot path before the rehearsal runs: a format matplotlib cannot write
    (``p.txt`` was a ValueError after the run) or no suffix at all (``adir`` became
    ``adir.png``), a directory, a place that cannot be written."""
    from matplotlib.backend_bases import FigureCanvasBase

    suffix = Path(path).suffix.lower()
    kinds = FigureCanvasBase.get_supported_filetypes()
    if suffix[1:] not in kinds:
        raise ConfigError(
            f"unknown plot format {suffix or '(none)'!r}",
            where="--plot",
            why="one of " + ", ".join(f".{k}" for k in sorted(kinds)),
        )
    check_output_file(path, "--plot")


def _check_animation_path(path: str) -> None:
    """Refuse an animation format before the rehearsal runs, not after it."""
    suffix = Path(path).suffix.lower()
    if suffix == ".gif":
        return
    if suffix == ".mp4":
        from matplotlib import animation

        if animation.writers.is_available("ffmpeg"):
            return
        raise ConfigError("an .mp4 needs ffmpeg, which is not installed", where="--animate",
                          why="install ffmpeg, or write a .gif")  # fmt: skip
    raise ConfigError(
        f"unknown animation format {suffix or '(none)'!r}", where="--animate", why=".gif or .mp4"
    )
