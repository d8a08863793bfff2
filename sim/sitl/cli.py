"""``skyform sim``: run N simulated vehicles that speak MAVLink 2 (docs/sitl.md)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import errno
import math
import signal
import sys
from pathlib import Path
from typing import Any

import numpy as np

from shared.autopilot_modes import Flavour
from shared.errors import ConfigError, Refusal
from shared.frames import F64
from shared.geodesy import GeoOrigin, parse_origin
from shared.net.udp import resolve_ipv4
from shared.renamed import renamed
from sim.physics.plant import PLANT_ALIASES
from sim.physics.wind import check_seed
from sim.sitl.fleet import MAX_VEHICLES, FleetConfig, SimFleet, check_telemetry_sensor, grid_homes
from sim.sitl.link import Addr
from sim.sitl.params import default_params, param_ranges
from sim.sitl.realism import DEFAULT_EKF_CONVERGE_S

__all__ = ["build_config", "register", "run"]

DEFAULT_ORIGIN = "47.397742,8.545594,488.0"


def register(subparsers: Any) -> None:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "sim",
        help="run simulated vehicles that speak MAVLink (PX4 / ArduCopter flavour)",
        description="Run N simulated multirotors in one process. Vehicle i has system id i+1, "
        "an API link on --base-port+i and a GCS link on --gcs-base-port+i (127.0.0.1); "
        "clients connect by sending to the port (udpout).",
    )
    p.add_argument("--vehicles", "-n", type=int, default=1, help="number of vehicles (1..254)")
    p.add_argument("--base-port", type=int, default=14540, help="API link of vehicle 0")
    p.add_argument("--gcs-base-port", type=int, default=14640, help="GCS link of vehicle 0")
    p.add_argument("--autopilot", choices=[f.value for f in Flavour], default="px4")
    p.add_argument("--origin", default=None, help="LAT,LON[,ALT]: the local frame's origin")
    homes = p.add_mutually_exclusive_group()
    homes.add_argument("--home-grid", type=float, metavar="SPACING", help="grid spacing (m)")
    homes.add_argument("--show", type=Path, help="homes from a show's t = 0 positions")
    p.add_argument("--wind", default=None, help="wind spec (see skyform rehearse --help)")
    p.add_argument("--seed", type=int, default=0, help="seed of the wind realisation")
    p.add_argument(
        "--plant",
        choices=["multirotor", "paper", "autopilot"],
        type=renamed("--plant", PLANT_ALIASES),
        default=None,
        help="autopilot (the default): the identified guided response of --autopilot's "
        "flavour; multirotor (the default with --ideal): a first-order velocity loop",
    )
    p.add_argument(
        "--ideal",
        action="store_true",
        help="vehicles ready for a show at once: GUIDED / AUTO.LOITER at boot, streams "
        "without a request, a position at once, UTC exactly, instant take-off (the default "
        "is the real autopilot's behaviour: docs/sitl.md)",
    )
    p.add_argument(
        "--ekf-time",
        type=float,
        default=DEFAULT_EKF_CONVERGE_S,
        metavar="S",
        help=f"seconds from boot until the EKF has a position (default {DEFAULT_EKF_CONVERGE_S:g}; "
        "the real ArduCopter takes about 40; ignored with --ideal)",
    )
    p.add_argument("--speedup", type=float, default=1.0, help="simulated s per wall s")
    p.add_argument("--rate-scale", type=float, default=1.0, help="scale every stream rate")
    p.add_argument("--gcs-out", metavar="HOST:PORT", help="also push the GCS link there")
    p.add_argument("--signing-key", metavar="HEX", help="MAVLink 2 signing key (64 hex digits)")
    p.add_argument("--gps-delay", type=float, default=0.0, help="seconds without a GPS fix")
    p.add_argument(
        "--sensor",
        default="none",
        help="what LOCAL_POSITION_NED reports: the truth (none) or it through a sensor preset"
        " (ekf, rtk) or spec (rtk,lat=0.06), as skyform rehearse --sensor",
    )
    p.add_argument(
        "--param", action="append", default=[], metavar="NAME=VALUE", help="override a parameter"
    )
    p.add_argument("--duration", type=float, default=None, help="stop after this many wall s")
    p.set_defaults(func=run)


def _addr(spec: str) -> Addr:
    """``HOST:PORT`` with the host resolved once, here, to its IPv4 address: a name handed
    to ``sendto`` would be looked up on every datagram (and dropped there in silence)."""
    host, sep, port = spec.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"bad address {spec!r}", where="--gcs-out", why="expected HOST:PORT")
    try:
        return resolve_ipv4(host, int(port))
    except OSError as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        raise ConfigError(f"cannot resolve {host!r}", where="--gcs-out", why=why) from None


def _check_params(params: dict[str, float], flavour: Flavour) -> None:
    """Each ``--param`` inside the range its autopilot documents (an unknown name is ignored,
    as the vehicles ignore a PARAM_SET of one)."""
    known = default_params(flavour, 1)
    ranges = param_ranges(flavour)
    for name, value in params.items():
        r = ranges.get(name)
        if name in known and r is not None and not r.admits(value):
            kind = "an integer " if r.integer else ""
            raise ConfigError(
                f"bad parameter {name}={value:g}",
                where="--param",
                why=f"{name} takes {kind}{r.lo:g}..{r.hi:g} on {flavour.value}",
            )


def _key(spec: str | None) -> bytes | None:
    if spec is None:
        return None
    try:
        key = bytes.fromhex(spec)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ConfigError("bad signing key", where="--signing-key", why="expected 64 hex digits")
    return key


def _homes(args: argparse.Namespace, n: int) -> tuple[F64, GeoOrigin | None]:
    if args.show is None:
        spacing = 3.0 if args.home_grid is None else float(args.home_grid)
        if not math.isfinite(spacing) or spacing <= 0.0:
            raise ConfigError(f"bad spacing {spacing}", where="--home-grid", why="must be > 0 m")
        return grid_homes(n, spacing), None
    from shared.show import compile_show
    from shared.show.files import load_show

    show = load_show(args.show)
    if show.drones != n:
        raise ConfigError(
            f"{args.show} has {show.drones} drones but --vehicles is {n}",
            where="--vehicles",
            why="the show's t = 0 positions are the homes, one per vehicle",
        )
    cs = compile_show(show)
    # The show's x axis points origin.heading_deg clockwise from north; the SITL's is north.
    pos = cs.axes.to_north(np.asarray(cs.homes, dtype=np.float64).reshape(n, 3))
    pos[:, 2] = 0.0  # homes are on the ground below the t = 0 positions
    origin = None
    if show.origin is not None:
        origin = GeoOrigin(show.origin.lat, show.origin.lon, show.origin.alt_amsl)
    return pos, origin


def _params(specs: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for spec in specs:
        name, sep, value = spec.partition("=")
        try:
            v = float(value)
        except ValueError:
            v = math.nan
        if not sep or not name or not math.isfinite(v):
            raise ConfigError(f"bad parameter {spec!r}", where="--param", why="NAME=NUMBER")
        out[name.strip().upper()] = v
    return out


_KIND_WORDS = {
    "speed_xy": "flies at {v:.2f} m/s horizontally",
    "speed_up": "climbs at {v:.2f} m/s",
    "speed_down": "descends at {v:.2f} m/s",
}


def limit_notes(args: argparse.Namespace) -> list[str]:
    """With ``--show``: one note per guided speed limit of the vehicles' parameters (their
    flavour's defaults and ``--param``) below what the show's plan flies. An agent refuses
    such a show unless the vehicle allows it or the agent runs with ``--set-limits``; the
    note names the ``--param`` that allows it, as an operator sets it on a real autopilot."""
    if args.show is None:
        return []
    import numpy as np

    from shared.control.autopilot import APPLIED_IN_GUIDED, LIMIT_PARAMS
    from shared.show import compile_show
    from shared.show.files import load_show

    flavour = Flavour(args.autopilot)
    kind = "px4" if flavour is Flavour.PX4 else "arducopter"
    params = default_params(flavour, 1) | _params(args.param)
    cs = compile_show(load_show(args.show))
    s = cs.sample(np.arange(0.0, cs.duration, 0.1))
    v = s.vel
    plan = {
        "speed_xy": float(np.hypot(v[..., 0], v[..., 1]).max(initial=0.0)),
        "speed_up": float(v[..., 2].max(initial=0.0)),
        "speed_down": float(-v[..., 2].min(initial=0.0)),
    }
    notes = []
    for name, (what, scale) in LIMIT_PARAMS[kind].items():
        if what not in plan or what not in APPLIED_IN_GUIDED[kind] or name not in params:
            continue
        have, need = params[name] * scale, plan[what]
        if need > have + 1e-9:
            step = 1.0 if scale < 1.0 else 0.01  # whole cm/s (ArduPilot), cm/s in m/s (PX4)
            allow = round(math.ceil(need / scale / step - 1e-9) * step, 2)
            notes.append(
                f"the show {_KIND_WORDS[what].format(v=need)}, above {name} {params[name]:g}: "
                f"an agent refuses it unless the vehicle allows it (--param {name}={allow:g}, "
                "as an operator sets it on the autopilot) or the agent runs with --set-limits"
            )
    return notes


def build_config(args: argparse.Namespace) -> FleetConfig:
    """Validate the command line into a :class:`FleetConfig` (ConfigError on bad input)."""
    n = int(args.vehicles)
    if not 1 <= n <= MAX_VEHICLES:
        raise ConfigError(f"bad vehicle count {n}", where="--vehicles", why="must be 1..254")
    for name, base in (("--base-port", args.base_port), ("--gcs-base-port", args.gcs_base_port)):
        if not base >= 1024 or base + n - 1 > 65535:
            raise ConfigError(
                f"bad port {base}",
                where=name,
                why=f"ports {base}..{base + n - 1} not in 1024..65535",
            )
    api = range(args.base_port, args.base_port + n)
    gcs = range(args.gcs_base_port, args.gcs_base_port + n)
    if set(api) & set(gcs):
        raise ConfigError(
            "port ranges overlap",
            where="--base-port/--gcs-base-port",
            why=f"API {api.start}..{api.stop - 1} and GCS {gcs.start}..{gcs.stop - 1}",
        )
    if not math.isfinite(args.speedup) or not 0.01 <= args.speedup <= 100:
        raise ConfigError(f"bad speedup {args.speedup}", where="--speedup", why="0.01..100")
    if not math.isfinite(args.rate_scale) or not 0.01 <= args.rate_scale <= 10:
        raise ConfigError(f"bad rate scale {args.rate_scale}", where="--rate-scale", why="0.01..10")
    if not math.isfinite(args.gps_delay) or args.gps_delay < 0:
        raise ConfigError(f"bad GPS delay {args.gps_delay}", where="--gps-delay", why=">= 0 s")
    if not math.isfinite(args.ekf_time) or not 0 <= args.ekf_time <= 600:
        raise ConfigError(f"bad EKF time {args.ekf_time}", where="--ekf-time", why="0..600 s")
    params = _params(args.param)
    _check_params(params, Flavour(args.autopilot))
    homes, show_origin = _homes(args, n)
    origin = parse_origin(args.origin) if args.origin else show_origin
    if origin is None:
        origin = parse_origin(DEFAULT_ORIGIN)
    check_telemetry_sensor(args.sensor)
    return FleetConfig(
        n=n,
        flavour=Flavour(args.autopilot),
        base_port=args.base_port,
        gcs_base_port=args.gcs_base_port,
        origin=origin,
        homes=homes,
        plant=args.plant,
        speedup=float(args.speedup),
        rate_scale=float(args.rate_scale),
        wind=args.wind,
        seed=check_seed(args.seed),
        gcs_out=_addr(args.gcs_out) if args.gcs_out else None,
        signing_key=_key(args.signing_key),
        gps_delay_s=float(args.gps_delay),
        params=params,
        sensor=args.sensor,
        ideal=bool(args.ideal),
        ekf_converge_s=float(args.ekf_time),
    )


async def _serve(config: FleetConfig, duration: float | None, notes: list[str]) -> None:
    fleet = SimFleet(config)
    try:
        async with fleet:
            n = config.n
            push = (
                f", pushing GCS to {config.gcs_out[0]}:{config.gcs_out[1]}"
                if config.gcs_out
                else ""
            )
            print(
                f"skyform sim: {n} {config.flavour.value} vehicle(s), sysid 1..{n}, "
                f"API udp {config.host}:{fleet.api_ports[0]}..{fleet.api_ports[-1]}, "
                f"GCS udp {config.host}:{fleet.gcs_ports[0]}..{fleet.gcs_ports[-1]}{push}",
                flush=True,
            )
            how = (
                "ideal (ready at once)"
                if config.ideal
                else f"as the real autopilot (a position {config.ekf_converge_s:g} s after boot)"
            )
            print(f"skyform sim: {how}, plant {config.plant_kind}", flush=True)
            for note in notes:  # after the banner (its first line says where to connect)
                print(f"skyform sim: note: {note}", file=sys.stderr, flush=True)
            if duration is None:
                await fleet.wait()
            else:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(fleet.wait(), duration)
    except OSError as exc:  # only binding raises OSError here; the tick loop's errors are grouped
        why = "in use" if exc.errno == errno.EADDRINUSE else exc.strerror or str(exc)
        raise Refusal(
            "cannot bind the vehicle ports",
            where=f"{config.host}:{config.base_port}/{config.gcs_base_port}",
            why=why,
        ) from None


def run(args: argparse.Namespace) -> int:
    config = build_config(args)
    notes = limit_notes(args)
    if args.duration is not None and (not math.isfinite(args.duration) or args.duration <= 0):
        raise ConfigError(f"bad duration {args.duration}", where="--duration", why="must be > 0 s")
    # Ctrl-C stops it even where its parent started it with SIGINT ignored (a shell does
    # for a background job): the dispatcher turns the KeyboardInterrupt into one line.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    asyncio.run(_serve(config, args.duration, notes))
    print("skyform sim: stopped", file=sys.stderr)
    return 0
