"""The built-in SITL: simulated vehicles that speak real MAVLink 2 (``skyform sim``).

A map, from the outside in:

- ``fleet``: :class:`SimFleet`, the asyncio loop that owns the sockets, steps the plant
  and each vehicle, and sends what they answer; ``cli`` its command line; ``link`` the
  UDP endpoints.
- ``inbound``: pymavlink messages decoded into typed values (the vehicle's input).
- ``vehicle``: :class:`Vehicle`, sans-io: typed messages in, replies out. It is built
  from ``state`` (its fields), ``flight`` (the flight-state machine and control step)
  and ``downlink`` (the telemetry it sends).
- ``telemetry``: typed builders of the messages sent; ``streams``: which are due when;
  ``fastframe``: the hot-path messages framed by hand, byte for byte as pymavlink frames them.
- ``setpoints``, ``guidance``: setpoint messages interpreted, and the outer loops that
  turn them into the plant's velocity setpoint; ``battery``, ``params``, ``realism``,
  ``codes``: the pack model, the parameters, the real autopilots' quirks, MAVLink values.
"""

from shared.autopilot_modes import Flavour, Mode
from sim.sitl.fleet import FleetConfig, SimFleet, grid_homes
from sim.sitl.vehicle import Kinematics, Vehicle, VehicleConfig

__all__ = [
    "Flavour",
    "FleetConfig",
    "Kinematics",
    "Mode",
    "SimFleet",
    "Vehicle",
    "VehicleConfig",
    "grid_homes",
]
