"""The ``--wire`` options of ``skyform rehearse`` and their run (from sim/rehearsal/cli.py)."""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from shared.errors import ConfigError, SkyformError
from shared.importers import Imported
from shared.show.files import write_output
from shared.show.model import Limits
from sim.fullstack.config import WireConfig
from sim.fullstack.faults import (
    check_fault_times,
    check_one_per_sysid,
    parse_clock_offset,
    parse_kill,
)
from sim.sitl.fleet import check_telemetry_sensor

if TYPE_CHECKING:
    from sim.rehearsal import RehearsalResult

__all__ = [
    "WIRE_REALTIME_MAX",
    "add_wire_args",
    "format_wire",
    "refuse_wire_only",
    "run_wire_cli",
]

WIRE_REALTIME_MAX = 40
"""Most drones this 2-core machine rehearses with --wire in real time (bench/bench_wire.py)."""


def add_wire_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("full-stack rehearsal (--wire)")
    g.add_argument(
        "--wire",
        "--full-stack",
        dest="wire",
        action="store_true",
        help="fly through the whole stack: GCS + broker, SITL, one agent per vehicle",
    )
    d = _WIRE_DEFAULTS
    g.add_argument("--mqtt", default=d["mqtt"], help="embedded | process | mqtt://HOST:PORT")
    g.add_argument("--api", default=d["api"], choices=("pymavlink", "mavsdk"))
    g.add_argument("--loss", type=float, default=d["loss"], help="neighbour packet loss P (0..1)")
    g.add_argument("--kill-agent", action="append", default=[], metavar="SYSID@T")
    g.add_argument("--restart-gcs", type=float, default=d["restart_gcs"], metavar="T")
    g.add_argument("--clock-offset", action="append", default=[], metavar="SYSID=MS")
    g.add_argument(
        "--speedup", type=float, default=d["speedup"], help="SITL speed-up (1 only, for now)"
    )
    g.add_argument("--workers", type=int, default=d["workers"], help="agent processes (default 2+)")
    g.add_argument(
        "--log-dir",
        type=Path,
        default=d["log_dir"],
        help="each agent's control log (CSV) and tlog here",
    )
    g.add_argument(
        "--lead", type=float, default=d["lead"], help="start this many s after the command"
    )
    g.add_argument(
        "--force-wire", action="store_true", help=f"--wire even above {WIRE_REALTIME_MAX} drones"
    )


# The options only a --wire run honours, by dest, with their defaults: one given while
# the fast rehearsal runs (no --wire, --fast, or a show too large) would be dropped
# without a word, and a fault asked for is the point of the run.
_WIRE_DEFAULTS: dict[str, Any] = {
    "mqtt": "embedded",
    "api": "pymavlink",
    "loss": 0.0,
    "kill_agent": [],
    "restart_gcs": None,
    "clock_offset": [],
    "speedup": 1.0,
    "workers": None,
    "log_dir": None,
    "lead": 8.0,
    "force_wire": False,
}


def refuse_wire_only(args: argparse.Namespace, why: str) -> None:
    """A ConfigError for the first --wire option given (``why``: why the fast rehearsal
    runs instead), before any work."""
    for dest, default in _WIRE_DEFAULTS.items():
        if getattr(args, dest, default) != default:
            flag = "--" + dest.replace("_", "-")
            raise ConfigError(f"{flag} is a --wire option", where=flag, why=why)


# Fast-rehearsal options a --wire run cannot honour (it flies the agents' own smdo-dsc on
# the SITL's multirotor, with the SITL's true states): each was silently ignored.
_FAST_ONLY = (
    ("compare", False, "--compare", "the four controllers are compared in the fast rehearsal"),
    ("controller", "smdo-dsc", "--controller", "the agents fly smdo-dsc"),
    ("plant", "multirotor", "--plant", "the SITL's vehicles are multirotors"),
    ("latency", None, "--latency", "the SITL reports its true states"),
    ("spread", 0.3, "--spread", "the SITL's vehicles have no actuator spread"),
    ("no_downwash", False, "--no-downwash", "the SITL has no downwash"),
)


def _refuse_fast_only(args: argparse.Namespace) -> None:
    for attr, default, flag, why in _FAST_ONLY:
        if getattr(args, attr, default) != default:
            raise ConfigError(
                f"{flag} is a fast-rehearsal option", where=flag, why=f"{why}; add --fast"
            )


def wire_config(args: argparse.Namespace, duration_s: float | None = None) -> WireConfig:
    """The run's configuration, every option checked (``duration_s``: the show's, for
    the fault times); a ConfigError names the first bad one, before anything starts."""
    if not 0.0 <= args.loss < 1.0:
        raise ConfigError("loss out of range", where="--loss", why="0 ≤ P < 1")
    if args.workers is not None and not 1 <= args.workers <= 32:
        raise ConfigError("bad worker count", where="--workers", why="1..32")
    if not 2.0 <= args.lead <= 120.0:
        raise ConfigError("bad lead time", where="--lead", why="2..120 s")
    _refuse_fast_only(args)
    kills = tuple(parse_kill(k) for k in args.kill_agent)
    offsets = tuple(parse_clock_offset(c) for c in args.clock_offset)
    check_one_per_sysid(kills, offsets)
    if duration_s is not None:
        check_fault_times(kills, args.restart_gcs, duration_s)
    if args.log_dir is not None:
        from companion.cli import check_log_dir

        check_log_dir(args.log_dir)
    if args.mqtt not in ("embedded", "process") and not args.mqtt.startswith(
        ("mqtt://", "mqtts://")
    ):
        raise ConfigError("bad broker", where="--mqtt", why="embedded, process or mqtt://HOST:PORT")
    check_telemetry_sensor(args.sensor)
    return WireConfig(
        wind=args.wind,
        seed=args.seed,
        sensor=args.sensor,
        mqtt=args.mqtt,
        api=args.api,
        loss=args.loss,
        kills=kills,
        restart_gcs_s=args.restart_gcs,
        clock_offsets_ms=offsets,
        speedup=args.speedup,
        rate=args.rate,
        workers=args.workers,
        lead_s=args.lead,
        log_dir=args.log_dir,
        progress=None if args.quiet else (lambda m: print(f"[wire] {m}", file=sys.stderr)),
    )


def too_big_for_wire(args: argparse.Namespace, drones: int) -> bool:
    """True (after a message) when --wire should give way to the fast rehearsal; a
    ConfigError when a --wire option was given (a fault the fast rehearsal would not fly)."""
    if drones <= WIRE_REALTIME_MAX or args.force_wire:
        return False
    refuse_wire_only(
        args,
        f"{drones} drones is beyond the {WIRE_REALTIME_MAX} this machine rehearses with --wire "
        "in real time, and the fast rehearsal that runs instead has no such option; "
        "add --force-wire, or drop it",
    )
    print(
        f"skyform rehearse: {drones} drones is beyond the {WIRE_REALTIME_MAX} this machine "
        "rehearses with --wire in real time; running the fast rehearsal instead "
        "(--force-wire to insist)",
        file=sys.stderr,
    )
    return True


def run_wire_cli(args: argparse.Namespace, imp: Imported) -> int:
    """Fly ``imp`` (the show ``args.show`` read and converted) through the whole stack."""
    from sim.fullstack.orchestrator import run_wire
    from sim.fullstack.procs import ChildError

    cfg = wire_config(args, float(imp.show.duration))
    show = imp.show
    # What the GCS is given: the operator's own file when it is skyform JSON, else the
    # conversion that flies (a CSV folder has no single file to upload).
    text = (
        Path(args.show).read_bytes()
        if imp.format == "json"
        else show.model_dump_json(exclude_none=True).encode()
    )
    # Ctrl-C lands the fleet (run_wire), also where SIGINT came in ignored (a
    # background job): the children live in their own sessions and never see it.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        results: dict[str, RehearsalResult] = {}
        report = asyncio.run(run_wire(show, text, cfg, results)).to_json()
    except KeyboardInterrupt:
        print("skyform rehearse: interrupted", file=sys.stderr)
        return 130
    except ChildError as exc:  # a worker died or refused: the stack's fault, not the input's
        err = SkyformError("the full-stack rehearsal failed", where="--wire", why=str(exc))
        print(f"skyform rehearse: error: {err.message}", file=sys.stderr)
        return 1
    report["verdict"] = judge_wire(report, show.limits)
    if not args.quiet:
        # stdout is the JSON's with --json -: the text goes to stderr then
        print(format_wire(report), file=sys.stderr if args.json == "-" else sys.stdout)
    if args.json:
        text_out = json.dumps(report, indent=2)
        if args.json == "-":
            sys.stdout.write(text_out + "\n")
        else:
            try:
                Path(args.json).write_text(text_out + "\n")
            except OSError as exc:
                raise SkyformError(
                    "cannot write the output", where=args.json, why=str(exc)
                ) from None
    if args.plot and "wire" in results:
        from sim.rehearsal.plots import plot_rehearsal

        runs = [(name, results[name]) for name in ("wire", "fast") if name in results]
        write_output(args.plot, lambda: plot_rehearsal(show, runs, args.plot))
    if getattr(args, "animate", None) and "wire" in results:
        from sim.rehearsal.plots import animate_rehearsal

        flown = results["wire"]
        write_output(args.animate, lambda: animate_rehearsal(show, flown, args.animate))
    if report["interrupted"]:
        return 130
    # judge_wire fails a run that did not fly or left a vehicle up: the verdict says it all
    return 0 if report["verdict"].get("pass") is True else 1


def judge_wire(report: dict[str, Any], limits: Limits) -> dict[str, Any]:
    """The fast rehearsal's verdict over a --wire report, and never a pass for a run
    that was interrupted (Ctrl-C): the rest of the show was not flown, so not judged;
    nor for one that did not fly (the start refused) or left a vehicle not down and
    disarmed at the end (the exit status said 1 while the verdict said PASS)."""
    from sim.rehearsal.verdict import judge

    try:
        v = judge(report, limits)
    except (KeyError, TypeError) as exc:  # a key the judge wants that --wire lacks
        v = {"pass": None, "judged_on": report["controller"], "findings": [f"not judged: {exc!r}"]}
    landed = report.get("landed") or {}
    if landed and not landed.get("all", True):
        down = landed.get("not_landed", [])
        who = ("vehicles " if len(down) > 1 else "vehicle ") + ", ".join(map(str, down))
        v = {
            **v,
            "pass": False,
            "findings": [f"not landed: {who} not down and disarmed at the end", *v["findings"]],
        }
    if not report.get("flown", True):
        refused = report.get("start_refused")
        why = "start refused by the GCS" if refused else "never started"
        not_ready = refused.get("not_ready") if isinstance(refused, dict) else None
        each = [f"vehicle {s}: {r}" for s, r in (not_ready or {}).items()]
        v = {**v, "pass": False, "findings": [f"not flown ({why})", *each, *v["findings"]]}
    if report.get("interrupted"):
        v = {**v, "pass": False, "findings": ["interrupted", *v["findings"]]}
    return v


def _cm(d: dict[str, float] | None) -> str:
    if not d:
        return "n/a"
    return f"rms {d['rms'] * 100:.2f} cm  p95 {d['p95'] * 100:.2f} cm  max {d['max'] * 100:.2f} cm"


def _ms(d: dict[str, float] | None) -> str:
    return (
        "n/a" if not d else f"p50 {d['p50']:.1f} ms  p95 {d['p95']:.1f} ms  max {d['max']:.1f} ms"
    )


def _links(nb: dict[str, Any]) -> str:
    """The neighbour packets' loss, a fraction in the JSON, as a percentage here ('0.2
    lost of 1000 sent' read as a count)."""
    if not nb["sent"]:
        return "none sent (no neighbours)"
    lost = "n/a" if nb["loss"] is None else f"{nb['loss']:.1%}"
    return f"{lost} lost of {nb['sent']} sent (injected {nb['injected_loss']:.0%})"


def format_wire(r: dict[str, Any]) -> str:
    from sim.rehearsal.text import format_report

    lines = [format_report(r).replace("Skyform rehearsal", "Skyform rehearsal (--wire)", 1)]
    ld, lp, nb, cl = r["landed"], r["loop_deadline_misses"], r["neighbour_packets"], r["cpu"]
    lines += [
        f"  flown / landed   {'yes' if r['flown'] else 'NO'} / {ld['count']} of {r['drones']} "
        f"down and disarmed (max {ld['max_dist_from_home_m']:.2f} m from home)",
        f"  control loops    {lp['missed']} of {lp['ticks']} deadlines missed "
        f"({(lp['fraction'] or 0) * 100:.2f} %), jitter p99 ≤ {lp['jitter_p99_ms_max']:.2f} ms",
        f"  neighbour links  {_links(nb)}",
        f"  GCS → agent      load {_ms(r['command_latency_ms']['load'])}; "
        f"start {_ms(r['command_latency_ms']['start'])}",
        f"  CPU              {cl['cores_busy']:.2f} cores over {cl['wall_s']:.0f} s; per drone "
        + ", ".join(f"{k} {v:.1f} ms/s" for k, v in cl["per_drone_ms_per_s"].items()),
    ]
    if r.get("interrupted"):
        at = r.get("interrupted_at_s")
        when = "" if at is None else f" at t={at:.1f} s"
        lines.append(
            f"  INTERRUPTED      stopped{when}, before the show's end (Ctrl-C), the fleet sent to "
            "land: the rest of the show was not flown, so the run does not pass; errors scored "
            f"to the interrupt ({r['window_s'][0]:.1f}–{r['window_s'][1]:.1f} s)"
        )
    if r.get("start_refused"):
        lines.append(f"  START REFUSED    {json.dumps(r['start_refused'])}")
    for f in r["faults"]:
        rest = {k: v for k, v in f.items() if k not in ("kind", "effect")}
        lines.append(f"  fault {f['kind']:<10} {f.get('effect', '')} {json.dumps(rest)}")
    fc = r.get("fast_comparison")
    if fc:
        a = fc["airborne_tracking_error_m"]
        lines += [
            f"  vs fast (airborne) wire {_cm(a['wire'])}",
            f"                     fast {_cm(a['fast'])}",
            f"                     Δ rms {fc['airborne_rms_delta_m'] * 100:+.2f} cm; "
            f"fast run {fc['fast']['wall_s']:.2f} s wall ({fc['wall_ratio']}× quicker)",
        ]
    if r["agents"]["errors"]:
        lines.append(f"  AGENT ERRORS     {r['agents']['errors']}")
    return "\n".join(lines)
