"""What makes the SITL's vehicles behave as the real autopilots do, per flavour.

:func:`realistic` turns a :class:`~sim.sitl.vehicle.VehicleConfig` into the one a real
autopilot of its flavour corresponds to; the ideal vehicle (the dataclass defaults) boots
ready to fly a show, streams at once, has its position at once, keeps UTC exactly and takes
off at once. The figures, and where they come from:

ArduCopter (measured on ArduPilot's own SITL build, ``/work/shared/ardupilot``, stock
parameters; ``tests/realfc``):

- boots in STABILIZE, disarmed; sends nothing but HEARTBEAT until a client asks
  (SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM);
- EKF_STATUS_REPORT flags 0xa7 (attitude, velocity, vertical position, constant-position
  mode) until its EKF uses GNSS, 0x33f after; no LOCAL_POSITION_NED before that (~40 s
  after boot; here ``ekf_converge_s``, a few seconds by default, so that tests and
  rehearsals do not wait 40 s);
- SYSTEM_TIME from its GNSS, 0 before a fix, then 181–214 ms behind UTC (modelled 190 ms);
- NAV_TAKEOFF sent right after the arming ack: off the ground 3.7 s later, at 1.4 m 5.4 s
  later; NAV_LAND from 1.5 m: touchdown 3.3 s later, disarmed 3.2 s after touchdown;
- velocity setpoints that stop: after GUID_TIMEOUT it stops and hovers, still in GUIDED (the
  ideal vehicle brakes, then lands after SIM_SP_LAND_T).

PX4 (its documentation and source, not a binary flown here):

- boots in MANUAL and, with no RC (a GCS-only set-up, as a companion's), switches itself to
  Hold (AUTO.LOITER) once it has a position (Commander, PX4-Autopilot pull request 19720);
- streams its default set at once (mavlink_main.cpp, "normal" mode);
- no local position before its estimator converges; ESTIMATOR_STATUS with the same flags;
- SYSTEM_TIME from its own clock (set from GNSS): no lag modelled;
- the motors spool up for COM_SPOOLUP_TIME (1 s default) after arming before it can lift.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from shared.autopilot_modes import Flavour, Mode

if TYPE_CHECKING:
    from sim.sitl.vehicle import VehicleConfig

__all__ = [
    "APM_GNSS_TIME_LAG_S",
    "APM_LAND_DISARM_S",
    "APM_TAKEOFF_DELAY_S",
    "DEFAULT_EKF_CONVERGE_S",
    "PX4_SPOOLUP_S",
    "realistic",
]

DEFAULT_EKF_CONVERGE_S = 5.0
"""Seconds from boot to a position, by default (the real ArduCopter: ~40 s)."""
APM_GNSS_TIME_LAG_S = 0.19
APM_TAKEOFF_DELAY_S = 3.2
"""On the ground after NAV_TAKEOFF [s]: the climb's first 5 cm take 0.5 s more (3.7 s)."""
APM_LAND_DISARM_S = 3.2
PX4_SPOOLUP_S = 1.0


def realistic(
    config: VehicleConfig, ekf_converge_s: float = DEFAULT_EKF_CONVERGE_S
) -> VehicleConfig:
    """``config`` with its flavour's real behaviour (module docstring); the EKF converges
    ``ekf_converge_s`` after boot, and never before the GNSS fix (``gps_delay_s``)."""
    ekf = max(float(ekf_converge_s), config.gps_delay_s)
    if config.flavour is Flavour.ARDUPILOT:
        return dataclasses.replace(
            config,
            boot_mode=Mode.MANUAL,  # STABILIZE
            streams_on_request=True,
            ekf_converge_s=ekf,
            gnss_clock=True,
            gnss_time_lag_s=APM_GNSS_TIME_LAG_S,
            takeoff_delay_s=APM_TAKEOFF_DELAY_S,
            land_disarm_s=APM_LAND_DISARM_S,
            guided_timeout_stops=True,
        )
    return dataclasses.replace(
        config,
        boot_mode=Mode.MANUAL,
        hold_when_positioned=True,
        ekf_converge_s=ekf,
        gnss_clock=True,
        takeoff_delay_s=PX4_SPOOLUP_S,
    )
