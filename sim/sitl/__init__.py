"""The built-in SITL: simulated vehicles that speak real MAVLink 2 (``skyform sim``)."""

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
