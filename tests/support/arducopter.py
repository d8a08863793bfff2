"""Start, connect to and stop the real ArduCopter SITL binary, for tests against the real autopilot.

The binary is ``SKYFORM_ARDUCOPTER`` when that variable is set, else
``../shared/ardupilot/arducopter`` beside the repository (ArduPilot's own SITL build; its
README says how it was built). Its defaults file is ``copter.parm`` beside the binary
(``SKYFORM_ARDUCOPTER_PARM`` overrides).

API
---
``arducopter_binary() -> Path | None``
    The binary, or None when it is absent (not a file or not executable).
``skip_reason() -> str | None``
    Why real-autopilot tests cannot run here (for ``pytest.skip``), or None when they can.
``tcp_port(instance) -> int``
    SERIAL0's TCP port of an instance: 5760 + 10·instance.
``instance_is_free(instance) -> bool`` / ``free_instance(candidates) -> int``
    Probe (bind) an instance's three TCP ports on every interface; the first free instance
    of ``candidates`` (raises ``RuntimeError`` when none is).
``start_sitl(run_dir, instance=None, candidates=range(6, 10), home=..., extra_args=()) -> Sitl``
    Start one instance in its own session (process group) with its working files in ``run_dir``;
    with ``instance=None`` the first free one of ``candidates``, retried on the next if the
    chosen one loses a race for its port. Returns once its TCP port accepts connections.
``Sitl``
    ``pid``, ``instance``, ``port``, ``run_dir``, ``url`` ("tcp:127.0.0.1:PORT");
    ``stop()`` kills the whole process group (idempotent); ``alive()``; a context manager.
``connect(sitl_or_url, timeout=30.0) -> mavutil connection``
    A pymavlink connection (system 255) that has seen the autopilot's heartbeat.
``request_stream(master, msg_id, hz)``, ``wait_local_position(master, timeout=90.0)``
    SET_MESSAGE_INTERVAL; block until LOCAL_POSITION_NED arrives (the EKF has a position:
    about 40 s after boot on this build).
``read_params(master, names, timeout=2.0) -> dict[str, float]`` / ``set_param(master, name, value)``
    PARAM_REQUEST_READ / PARAM_SET with the echo checked (names not on the build are left out).
``guided_takeoff(master, alt, timeout=60.0) -> float``
    GUIDED, arm (retried while pre-arm checks still fail), MAV_CMD_NAV_TAKEOFF to ``alt`` m and
    wait until the vehicle holds it; the seconds it took.
``fly_setpoints(master, vel, acc=None, rate_hz=50.0) -> dict``
    Stream SET_POSITION_TARGET_LOCAL_NED velocity (+ acceleration where ``acc`` is given) at
    ``rate_hz``: ``vel``/``acc`` (K, 3) m/s, m/s², local frame x north, y east, z up (turned to
    NED at the wire). Returns the record: ``cmd_wall`` (K,) s (monotonic clock), ``lpn_wall``,
    ``lpn_boot`` (M,) s (arrival time; autopilot time_boot_ms), ``lpn_pos``/``lpn_vel`` (M, 3)
    local frame, as numpy arrays.
``arducopter_sitl`` (pytest fixture)
    Skips with the reason when the binary is absent; yields a started ``Sitl`` on a free instance
    among 6–9 in a temporary run directory and kills its process group in the finalizer, pass or
    fail. Use it from a test module with ``from tests.support.arducopter import arducopter_sitl``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from tests.support.timing import slow

__all__ = [
    "DEFAULT_HOME",
    "Sitl",
    "arducopter_binary",
    "arducopter_sitl",
    "connect",
    "fly_setpoints",
    "free_instance",
    "guided_takeoff",
    "instance_is_free",
    "read_params",
    "request_stream",
    "set_param",
    "skip_reason",
    "start_sitl",
    "tcp_port",
    "wait_local_position",
]

REPO = Path(__file__).resolve().parents[2]
WORKSPACE_BINARY = Path("/work/shared/ardupilot/arducopter")
DEFAULT_BINARY = REPO.parent / "shared" / "ardupilot" / "arducopter"
# shows/default.json's origin (slot 1's pad): lat, lon, alt AMSL (m), heading (deg).
DEFAULT_HOME = "47.39767751,8.54555032,488.00,0"


def arducopter_binary() -> Path | None:
    """The ArduCopter SITL binary, or None when it is absent or not executable."""
    env = os.environ.get("SKYFORM_ARDUCOPTER")
    # Beside the checkout, or where this workplace keeps it for a clone made elsewhere
    # (CI clones the repository outside the workspace).
    for path in [Path(env)] if env else [DEFAULT_BINARY, WORKSPACE_BINARY]:
        if path.is_file() and os.access(path, os.X_OK):
            return path
    return None


def skip_reason() -> str | None:
    """Why a real-ArduCopter test cannot run on this machine, or None when it can."""
    if arducopter_binary() is None:
        env = os.environ.get("SKYFORM_ARDUCOPTER")
        where = f"SKYFORM_ARDUCOPTER={env}" if env else str(DEFAULT_BINARY)
        return f"no ArduCopter SITL binary at {where} (set SKYFORM_ARDUCOPTER to one)"
    return None


def tcp_port(instance: int) -> int:
    """SERIAL0's TCP port of SITL instance ``instance`` (ArduPilot's 5760 + 10·I)."""
    return 5760 + 10 * instance


def _port_free(port: int) -> bool:
    # The SITL binds every interface, so probe the wildcard address, without SO_REUSEADDR
    # so that a port in use (or held by a listener on loopback only) reads as taken.
    for host in ("0.0.0.0", "127.0.0.1"):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                return False
    return True


def instance_is_free(instance: int) -> bool:
    """Whether instance ``instance``'s TCP ports (SERIAL0..2) and its SITL physics port are free."""
    base = tcp_port(instance)
    return all(_port_free(p) for p in (base, base + 2, base + 3))


def free_instance(candidates: Iterable[int] = range(6, 10)) -> int:
    """The first instance of ``candidates`` whose ports are free; RuntimeError when none is."""
    tried = list(candidates)
    for i in tried:
        if instance_is_free(i):
            return i
    raise RuntimeError(
        f"no free ArduCopter SITL instance among {tried} (their TCP ports are taken)"
    )


@dataclass
class Sitl:
    """One running ArduCopter SITL process (leader of its own process group)."""

    proc: subprocess.Popen[bytes]
    instance: int
    run_dir: Path
    _stopped: bool = field(default=False, repr=False)

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def port(self) -> int:
        return tcp_port(self.instance)

    @property
    def url(self) -> str:
        return f"tcp:127.0.0.1:{self.port}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        """Kill the SITL's whole process group and reap it; safe to call twice."""
        if self._stopped:
            return
        self._stopped = True
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGTERM)
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=5)

    def __enter__(self) -> Sitl:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def log_tail(self, chars: int = 2000) -> str:
        """The end of the SITL's console output (for failure messages)."""
        try:
            return (self.run_dir / "sitl.out").read_text(errors="replace")[-chars:]
        except OSError:
            return ""


def _wait_port(sitl: Sitl, timeout: float) -> bool:
    deadline = time.monotonic() + slow(timeout)
    while time.monotonic() < deadline:
        if not sitl.alive():
            return False
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.5)
            if s.connect_ex(("127.0.0.1", sitl.port)) == 0:
                return True
        time.sleep(0.2)
    return False


def start_sitl(
    run_dir: str | os.PathLike[str],
    instance: int | None = None,
    candidates: Iterable[int] = range(6, 10),
    home: str = DEFAULT_HOME,
    extra_args: Sequence[str] = (),
    port_timeout: float = 20.0,
) -> Sitl:
    """Start one ArduCopter SITL instance (see the module docstring); FileNotFoundError when the
    binary is absent, RuntimeError when no instance could start."""
    binary = arducopter_binary()
    if binary is None:
        raise FileNotFoundError(skip_reason())
    parm = Path(os.environ.get("SKYFORM_ARDUCOPTER_PARM", binary.parent / "copter.parm"))
    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    order = [instance] if instance is not None else list(candidates)
    errors: list[str] = []
    for inst in order:
        if instance is None and not instance_is_free(inst):
            continue
        argv = [str(binary), "-S", "--model", "+", "--speedup", "1"]
        if parm.is_file():
            argv += ["--defaults", str(parm)]
        # Whole-second start time, as start-sitl.sh does: the SITL's UTC is start time + uptime.
        argv += [f"-I{inst}", "--home", home, "--sim-address", "127.0.0.1", "--serial0", "tcp:0"]
        if "--start-time" not in extra_args:
            argv += ["--start-time", str(int(time.time()) + 1)]
        argv += list(extra_args)
        inst_dir = run / f"I{inst}"
        inst_dir.mkdir(exist_ok=True)
        with open(inst_dir / "sitl.out", "wb") as out:
            proc = subprocess.Popen(
                argv,
                cwd=inst_dir,
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,  # its own process group: stop() kills all of it
            )
        sitl = Sitl(proc, inst, inst_dir)
        if _wait_port(sitl, port_timeout):
            return sitl
        errors.append(f"instance {inst}: {sitl.log_tail(300).strip() or 'no TCP port'}")
        sitl.stop()
    raise RuntimeError(
        "could not start the ArduCopter SITL: " + ("; ".join(errors) or "no free instance")
    )


def _mavutil() -> Any:
    from shared.mavlink_dialect import mavutil

    return mavutil


def connect(target: Sitl | str, timeout: float = 30.0) -> Any:
    """A pymavlink connection (as system 255) to a SITL or URL, after the autopilot's heartbeat."""
    mavutil = _mavutil()
    url = target.url if isinstance(target, Sitl) else target
    deadline = time.monotonic() + slow(timeout)
    while True:
        try:
            master = mavutil.mavlink_connection(url, source_system=255, source_component=190)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
    hb = master.wait_heartbeat(timeout=max(1.0, deadline - time.monotonic()))
    if hb is None:
        master.close()
        raise TimeoutError(f"no heartbeat from {url} within {timeout:.0f} s")
    return master


def request_stream(master: Any, msg_id: int, hz: float) -> None:
    """Ask for message ``msg_id`` at ``hz`` (MAV_CMD_SET_MESSAGE_INTERVAL, interval in µs)."""
    mavlink = _mavutil().mavlink
    master.mav.command_long_send(
        master.target_system,
        master.target_component,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        0,
        msg_id,
        1e6 / hz,
        0,
        0,
        0,
        0,
        0,
    )


def wait_local_position(master: Any, timeout: float = 90.0) -> Any:
    """Block until a LOCAL_POSITION_NED arrives (the EKF has a position); the message.

    Requests the stream at 50 Hz (again every 5 s: a request sent before the EKF is up is kept,
    but a lost one is not retried by the autopilot). TimeoutError after ``timeout`` s.
    """
    mavlink = _mavutil().mavlink
    deadline = time.monotonic() + slow(timeout)
    next_req = 0.0
    while time.monotonic() < deadline:
        if time.monotonic() >= next_req:
            request_stream(master, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0)
            next_req = time.monotonic() + 5.0
        msg = master.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.5)
        if msg is not None:
            return msg
    raise TimeoutError(f"no LOCAL_POSITION_NED within {timeout:.0f} s (EKF without a position)")


def read_params(master: Any, names: Iterable[str], timeout: float = 2.0) -> dict[str, float]:
    """The autopilot's values of ``names`` (PARAM_REQUEST_READ, each retried once); names the
    build does not have are left out."""
    out: dict[str, float] = {}
    for name in names:
        for _ in range(2):
            master.mav.param_request_read_send(
                master.target_system, master.target_component, name.encode(), -1
            )
            deadline = time.monotonic() + slow(timeout) / 2
            while time.monotonic() < deadline:
                msg = master.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
                if msg is not None and msg.param_id == name:
                    out[name] = float(msg.param_value)
                    break
            if name in out:
                break
    return out


def set_param(master: Any, name: str, value: float, timeout: float = 3.0) -> None:
    """PARAM_SET ``name`` = ``value`` and wait for the echo; RuntimeError when refused."""
    mavlink = _mavutil().mavlink
    for _ in range(3):
        master.mav.param_set_send(
            master.target_system,
            master.target_component,
            name.encode(),
            float(value),
            mavlink.MAV_PARAM_TYPE_REAL32,
        )
        deadline = time.monotonic() + slow(timeout) / 3
        while time.monotonic() < deadline:
            msg = master.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is not None and msg.param_id == name:
                if abs(msg.param_value - value) <= 1e-4 * max(1.0, abs(value)):
                    return
                break
    raise RuntimeError(f"the autopilot did not take {name} = {value}")


def _heartbeat(master: Any) -> None:
    mavlink = _mavutil().mavlink
    master.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def _lpn(master: Any, timeout: float) -> Any:
    return master.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=timeout)


def guided_takeoff(master: Any, alt: float, timeout: float = 60.0) -> float:
    """GUIDED, arm and take off to ``alt`` m above home; the seconds it took (see the module
    docstring). TimeoutError when the vehicle does not get there within ``timeout`` s."""
    mavlink = _mavutil().mavlink
    t0 = time.monotonic()
    deadline = t0 + slow(timeout)
    sys_id, comp = master.target_system, master.target_component
    guided = 4  # ArduCopter's GUIDED custom mode
    armed = False
    next_try = 0.0
    while not armed:
        if time.monotonic() > deadline:
            raise TimeoutError("the autopilot would not switch to GUIDED and arm")
        if time.monotonic() >= next_try:
            _heartbeat(master)
            master.mav.command_long_send(
                sys_id, comp, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, guided, 0, 0, 0, 0, 0
            )
            master.mav.command_long_send(
                sys_id, comp, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
            )
            next_try = time.monotonic() + 1.0
        hb = master.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
        if hb is not None and hb.get_srcSystem() == sys_id and hb.type != mavlink.MAV_TYPE_GCS:
            armed = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            armed = armed and hb.custom_mode == guided
    # The takeoff must follow the arming closely: ArduCopter disarms an idle vehicle after a while.
    master.mav.command_long_send(
        sys_id, comp, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, float(alt)
    )
    next_beat = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        if time.monotonic() >= next_beat:
            _heartbeat(master)
            next_beat += 1.0
        m = _lpn(master, 0.5)
        if m is not None and -m.z > alt - 0.3 and abs(m.vz) < 0.1:
            return time.monotonic() - t0
    raise TimeoutError(f"the vehicle did not reach {alt} m within {timeout:.0f} s")


# SET_POSITION_TARGET_LOCAL_NED type_mask bits: ignore position (1|2|4), acceleration
# (64|128|256), yaw (1024), yaw rate (2048). Yaw and its rate ignored: ArduCopter holds its yaw.
_MASK_VEL = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048
_MASK_VEL_ACC = 1 | 2 | 4 | 1024 | 2048


def fly_setpoints(master: Any, vel: Any, acc: Any = None, rate_hz: float = 50.0) -> dict[str, Any]:
    """Stream velocity (+ acceleration) setpoints and record the response (module docstring)."""
    import numpy as np

    mavlink = _mavutil().mavlink
    vel = np.asarray(vel, dtype=float).reshape(-1, 3)
    acc_arr = None if acc is None else np.asarray(acc, dtype=float).reshape(-1, 3)
    k_total = vel.shape[0]
    cmd_wall = np.empty(k_total)
    lpn_wall: list[float] = []
    lpn_boot: list[float] = []
    lpn_pos: list[tuple[float, float, float]] = []
    lpn_vel: list[tuple[float, float, float]] = []
    period = 1.0 / rate_hz
    t_start = time.monotonic() + period
    next_beat = 0.0
    for k in range(k_total):
        t_k = t_start + k * period
        while True:
            m = master.recv_match(type="LOCAL_POSITION_NED", blocking=False)
            if m is not None:
                lpn_wall.append(time.monotonic())
                lpn_boot.append(m.time_boot_ms * 1e-3)
                lpn_pos.append((m.x, m.y, -m.z))  # NED → x north, y east, z up
                lpn_vel.append((m.vx, m.vy, -m.vz))
                continue
            now = time.monotonic()
            if now >= t_k:
                break
            time.sleep(min(0.002, t_k - now))
        v = vel[k]
        a = (0.0, 0.0, 0.0) if acc_arr is None else acc_arr[k]
        mask = _MASK_VEL if acc_arr is None else _MASK_VEL_ACC
        master.mav.set_position_target_local_ned_send(
            0, master.target_system, master.target_component, mavlink.MAV_FRAME_LOCAL_NED,
            mask, 0, 0, 0, v[0], v[1], -v[2], a[0], a[1], -a[2], 0, 0,
        )  # fmt: skip
        cmd_wall[k] = time.monotonic()
        if cmd_wall[k] >= next_beat:
            _heartbeat(master)
            next_beat = cmd_wall[k] + 1.0
    return {
        "cmd_wall": cmd_wall,
        "lpn_wall": np.asarray(lpn_wall),
        "lpn_boot": np.asarray(lpn_boot),
        "lpn_pos": np.asarray(lpn_pos).reshape(-1, 3),
        "lpn_vel": np.asarray(lpn_vel).reshape(-1, 3),
    }


@pytest.fixture
def arducopter_sitl(tmp_path: Path) -> Iterator[Sitl]:
    """A running ArduCopter SITL on a free instance among 6–9, killed in the finalizer."""
    reason = skip_reason()
    if reason is not None:
        pytest.skip(reason)
    sitl = start_sitl(tmp_path / "sitl", candidates=range(6, 10))
    try:
        yield sitl
    finally:
        sitl.stop()
