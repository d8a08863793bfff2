"""``skyform agent``: one drone's companion agent (standalone or under the GCS)."""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import signal
import time
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

from companion.agent import MAX_START_AHEAD_S, Agent, AgentConfig, show_id_of
from companion.autopilot import parse_fc_url
from companion.backends import make_autopilot, open_tlog
from companion.config_file import Option, load_config
from companion.ground_link import GroundLink, StandaloneLink
from companion.neighbours import Peer, load_peers
from shared.broker_url import parse_mqtt
from shared.control.factory import CONTROLLER_ALIASES, CONTROLLERS
from shared.credentials import VehicleCredentials, parse_vehicle
from shared.errors import ConfigError, Refusal, ShowError
from shared.renamed import renamed
from shared.show.load import parse_show

log = logging.getLogger("skyform.agent")

__all__ = ["apply_config", "check_log_dir", "parse_start", "register", "run"]


def parse_start(spec: str, now: float) -> float:
    """``+SECONDS`` from now, or an ISO-8601 UTC time (``2025-06-01T21:30:00Z``)."""
    s = spec.strip()
    try:
        if s.startswith("+"):
            v = float(s[1:])
            if not math.isfinite(v) or v < 0:
                raise ValueError
            return now + v
        dt = datetime.fromisoformat(s.replace("Z", "+00:00"))
        if dt.tzinfo is None:
            raise ConfigError("--start-at needs a time zone", where=spec, why="append Z for UTC")
        return dt.timestamp()
    except ValueError:
        raise ConfigError(
            "bad --start-at", where=spec, why="expected +SECONDS or an ISO-8601 UTC time"
        ) from None


def _bind(spec: str) -> tuple[str, int]:
    host, _, port = spec.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        p = -1
    if not host or not 0 <= p <= 65535:
        raise ConfigError("bad --bind", where=spec, why="expected HOST:PORT")
    return host, p


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "agent",
        help="run the companion agent of one drone",
        description="Every option can also be set in a TOML file (--config; see docs/companion.md)"
        ": the command line overrides it. --sysid and --fc are required, in one or the other.",
    )
    p.add_argument(
        "--config", type=Path, default=None, metavar="FILE", help="options from a TOML file"
    )
    p.add_argument("--sysid", type=int, default=None, help="MAVLink system id (1..255)")
    p.add_argument(
        "--fc", default=None, help="udpin://, udpout://, tcp://HOST:PORT or serial:DEV:BAUD"
    )
    p.add_argument("--autopilot", choices=("auto", "ardupilot", "px4"), default="auto")
    p.add_argument(
        "--api", choices=("pymavlink", "mavsdk"), default="pymavlink",
        help="MAVLink client: pymavlink (default; writes the .tlog) or MAVSDK-Python 4",
    )  # fmt: skip
    p.add_argument("--mqtt", help="GCS broker URL (mqtt://HOST:PORT); without it: standalone")
    p.add_argument(
        "--credentials",
        type=Path,
        help="this vehicle's vehicle-N.json from `skyform gcs provision`: its broker login, and "
        "the key every command must be sealed with",
    )
    p.add_argument(
        "--insecure-fleet-link",
        action="store_true",
        help="with --mqtt and no --credentials: take unsealed commands from anyone on the"
        " broker; for a bench only",
    )
    p.add_argument("--bind", default=None, help="neighbour UDP HOST:PORT (default per --peers)")
    p.add_argument("--peers", default="auto", help="peer table JSON file, or 'auto'")
    p.add_argument("--show", help="show file (standalone)")
    p.add_argument("--slot", type=int, help="this drone's slot in the show (standalone)")
    p.add_argument("--start-at", help="UTC ISO-8601 or +SECONDS (standalone)")
    p.add_argument("--key", default="", help="neighbour key (hex); default derived from the show")
    p.add_argument("--rate", type=float, default=50.0, help="control rate [Hz]")
    p.add_argument(
        "--controller",
        choices=CONTROLLERS,
        type=renamed("--controller", CONTROLLER_ALIASES),
        default="smdo-dsc",
        help="formation law (position: the plan streamed to the autopilot's position control)",
    )
    p.add_argument(
        "--sensor",
        default="none",
        help="what the autopilot's position telemetry is: a preset (none, ekf, rtk, rtk-10hz,"
        " gps) or a spec (rtk,lat=0.06); other than none, an estimator fuses each sample at"
        " its own time and carries it to the loop time",
    )
    p.add_argument(
        "--gains",
        choices=("autopilot", "ideal"),
        default="autopilot",
        help="autopilot: the law designed from the autopilot's parameters read at pre-flight; "
        "ideal: the gains tuned on a first-order velocity loop",
    )
    p.add_argument("--log-dir", type=Path, default=None)
    p.add_argument("--gcs-lost", choices=("continue", "hold", "land"), default="continue")
    p.add_argument(
        "--max-clock-offset",
        type=float,
        default=0.05,
        help="[s] system clock vs the autopilot's UTC (ArduPilot's GNSS time may lag 0.25 s more)",
    )
    p.add_argument(
        "--ready-timeout",
        type=float,
        default=120.0,
        help="[s] how long the start waits for the autopilot's position (EKF using GNSS)",
    )
    p.add_argument(
        "--set-limits",
        action="store_true",
        help="raise the autopilot's guided limits (WPNAV_*, MPC_*) below the show's to the"
        " show's for the flight, restored after; without it a show whose plan needs more is"
        " refused",
    )
    p.add_argument("--clock", choices=("system", "fc"), default="system")
    p.add_argument(
        "--home-tolerance",
        type=float,
        default=2.0,
        help="[m] how far from its planned home a vehicle may stand to start (RTK: 2; GPS: ~5)",
    )
    p.add_argument(
        "--late-start",
        type=float,
        default=2.0,
        help="[s] how far into the show the drone may still leave the ground (0..60)",
    )
    # An option's default is applied after --config (``apply_config``): argparse leaves out
    # what the command line did not give, so the file can fill it in.
    defaults: dict[str, Any] = {}
    options: dict[str, Option] = {}
    for a in p._actions:
        if a.dest in ("help", "config"):
            continue
        defaults[a.dest] = a.default
        a.default = argparse.SUPPRESS
        kind: type = bool if a.nargs == 0 else (a.type if isinstance(a.type, type) else str)
        choices = tuple(str(c) for c in a.choices) if a.choices is not None else None
        options[a.dest] = Option(a.dest, kind, choices)
    p.set_defaults(func=run, agent_defaults=defaults, agent_options=options)


def apply_config(args: argparse.Namespace) -> argparse.Namespace:
    """Fill in what the command line left out: from ``--config FILE`` where it sets it,
    else the option's default. ConfigError for a bad file, or with --sysid or --fc in
    neither."""
    given = vars(args)
    defaults: dict[str, Any] = given.get("agent_defaults", {})
    options: dict[str, Option] = given.get("agent_options", {})
    path = given.get("config")
    from_file = load_config(path, options) if path is not None else {}
    for dest, default in defaults.items():
        if dest not in given:
            setattr(args, dest, from_file.get(dest, default))
    for dest in ("sysid", "fc"):
        if getattr(args, dest, None) is None:
            flag = "--" + dest
            where = f"{flag} or {dest!r} in --config" if path is None else f"{flag} or {path}"
            raise ConfigError(f"{flag} is required", where=where, why="no default")
    return args


def check_log_dir(path: Path) -> None:
    """Create the log folder now and prove it writable: a log that cannot be opened
    must stop the agent before it flies, not in the middle of its start-up."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".skyform-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(
            "cannot write the log folder", where=f"--log-dir {path}", why=exc.strerror or str(exc)
        ) from None


def build(args: argparse.Namespace) -> tuple[AgentConfig, GroundLink]:
    from companion.neighbours import AUTO_BASE_PORT

    args = apply_config(args)
    fc = parse_fc_url(args.fc)
    if not 1 <= args.sysid <= 255:
        raise ConfigError("bad --sysid", where=str(args.sysid), why="1..255")
    peers: dict[int, Peer] | Literal["auto"] = (
        "auto" if args.peers == "auto" else load_peers(args.peers)
    )
    bind = _bind(args.bind) if args.bind else ("0.0.0.0", AUTO_BASE_PORT + args.sysid)
    if not (math.isfinite(args.max_clock_offset) and args.max_clock_offset > 0.0):
        raise ConfigError(
            "bad --max-clock-offset", where=str(args.max_clock_offset), why="seconds, > 0"
        )
    if not (math.isfinite(args.home_tolerance) and args.home_tolerance > 0.0):
        raise ConfigError("bad --home-tolerance", where=str(args.home_tolerance), why="metres, > 0")
    if not (math.isfinite(args.late_start) and 0.0 <= args.late_start <= 60.0):
        raise ConfigError("bad --late-start", where=str(args.late_start), why="seconds, 0..60")
    if not (math.isfinite(args.ready_timeout) and 0.0 < args.ready_timeout <= 3600.0):
        raise ConfigError("bad --ready-timeout", where=str(args.ready_timeout), why="0..3600 s")
    if args.log_dir is not None:
        check_log_dir(args.log_dir)
    cfg = AgentConfig(
        sysid=args.sysid, fc=fc, api=args.api, autopilot=args.autopilot, bind=bind, peers=peers,
        rate=args.rate, log_dir=args.log_dir, gcs_policy=args.gcs_lost,
        max_clock_offset_s=args.max_clock_offset, clock_source=args.clock,
        home_tolerance_m=args.home_tolerance, late_start_s=args.late_start,
        exit_when_landed=args.mqtt is None, connect_timeout_s=args.ready_timeout,
        autopilot_limits="set" if args.set_limits else "check", controller=args.controller,
        sensor=args.sensor,
        design_law=args.gains == "autopilot",
    )  # fmt: skip
    if args.mqtt:
        try:
            from companion.mqtt_link import MqttLink  # type: ignore[import-not-found,unused-ignore]
        except ModuleNotFoundError:
            raise ConfigError("--mqtt is not available in this build", where=args.mqtt) from None
        if args.mqtt == "embedded":
            raise ConfigError(
                "an agent connects to the GCS's broker", where="--mqtt", why="give mqtt://HOST:PORT"
            )
        broker = parse_mqtt(args.mqtt)
        user, password, key = broker.username, broker.password, None
        if args.credentials is not None:
            cred = _credentials(args.credentials, args.sysid)
            user, password, key = cred.username, cred.password, cred.key_bytes
        elif not args.insecure_fleet_link:
            raise ConfigError(
                "no credentials for the fleet link",
                where="--mqtt",
                why="without them anyone on the broker can command this drone: --credentials"
                " vehicle-N.json from `skyform gcs provision`; --insecure-fleet-link for a bench",
            )
        else:
            log.warning("no --credentials: commands are taken unsealed from anyone on the broker")
        link: GroundLink = MqttLink(
            args.sysid,
            broker.host,
            broker.port,
            username=user,
            password=password,
            tls=broker.tls,
            ca_file=broker.ca_file,
            key=key,
        )
        return cfg, link
    if args.credentials is not None:
        raise ConfigError("--credentials without --mqtt", where=str(args.credentials))
    if not args.show or args.slot is None:
        raise ConfigError(
            "standalone needs --show and --slot", where="skyform agent", why="or --mqtt"
        )
    try:
        raw = Path(args.show).read_bytes()
    except OSError as exc:
        raise ConfigError("cannot read the show", where=args.show, why=exc.strerror or "") from None
    try:  # the show id and key are hashes of this text: every agent must read it alike
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ShowError("not UTF-8 text", where=args.show, why=str(exc)) from None
    show = parse_show(text, source=args.show)  # bad show: ShowError, exit 2
    if not 1 <= args.slot <= show.drones:
        raise ConfigError("bad --slot", where=str(args.slot), why=f"the show has 1..{show.drones}")
    now = time.time()
    start = parse_start(args.start_at, now) if args.start_at else None
    if start is not None and start < now:
        raise ConfigError(
            "--start-at is in the past", where=args.start_at, why=f"{now - start:.4g} s ago"
        )
    if start is not None and start - now > MAX_START_AHEAD_S:
        raise ConfigError(
            "--start-at is too far ahead",
            where=args.start_at,
            why=f"{start - now:.4g} s from now; at most {MAX_START_AHEAD_S:g} s",
        )
    try:
        key = bytes.fromhex(args.key) if args.key else b"skyform:" + text.encode()
    except ValueError:
        raise ConfigError("bad --key", where="--key", why="hex bytes") from None
    return cfg, StandaloneLink.for_show(text, args.slot, start, key, show_id_of(text))


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    cfg, link = build(args)
    tlog = open_tlog(cfg)
    agent = Agent(cfg, link, make_autopilot(cfg, tlog=tlog), tlog=tlog)
    try:
        return asyncio.run(_run(agent))
    except OSError as exc:  # the FC link cannot be opened (serial port, TCP refused, port taken)
        raise _fc_error(args.fc, exc) from None
    except ExceptionGroup as group:  # raised inside the agent's task group
        found = group.subgroup(OSError)
        if found is None:
            raise
        leaf: BaseException = found
        while isinstance(leaf, BaseExceptionGroup):
            leaf = leaf.exceptions[0]
        raise _fc_error(args.fc, leaf) from None


async def _run(agent: Agent) -> int:
    host, port = agent.cfg.bind
    try:
        await agent.open()
    except OSError as exc:  # taken, not ours, or a host name that does not resolve
        raise Refusal(
            "cannot bind the neighbour socket",
            where=f"--bind {host}:{port}",
            why=getattr(exc, "strerror", None) or str(exc),
        ) from None
    # Ctrl-C and SIGTERM (how a service manager stops it) end the run through the agent:
    # a flying vehicle is landed, the logs are flushed and closed; a second one hurries.
    loop = asyncio.get_running_loop()
    signals: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)
    try:
        for sig in signals:
            loop.add_signal_handler(sig, agent.interrupt, sig.name)
    except (ValueError, RuntimeError, NotImplementedError):  # not the main thread
        signals = ()
    try:
        code = await agent.run()
    finally:
        for sig in signals:
            loop.remove_signal_handler(sig)
    if agent.interrupted:
        return 128 + int(signal.Signals[agent.interrupted])
    return code


def _fc_error(url: str, exc: BaseException) -> Refusal:
    why = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return Refusal("cannot open the flight-controller link", where=url, why=why)


def _credentials(path: Path, sysid: int) -> VehicleCredentials:
    """The provisioned credentials at ``path``, for vehicle ``sysid`` and readable by no one
    else."""
    try:
        text = path.read_text(encoding="utf-8")
        mode = path.stat().st_mode
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) else "not UTF-8 text"
        raise ConfigError("cannot read the credentials", where=str(path), why=why or "") from None
    if mode & 0o077:
        raise ConfigError(
            "credentials readable by others",
            where=str(path),
            why=f"mode {mode & 0o777:o}; chmod 600",
        )
    cred = parse_vehicle(text, str(path))
    if cred.sysid != sysid:
        raise ConfigError(
            "credentials of another vehicle",
            where=str(path),
            why=f"vehicle {cred.sysid}, not --sysid {sysid}",
        )
    return cred
