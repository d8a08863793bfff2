"""The one MAVLink dialect the project speaks: MAVLink 2, ArduPilot's ``ardupilotmega``
(a superset of ``common`` that PX4 also understands).

pymavlink chooses between MAVLink 1 and 2 from the ``MAVLINK20`` environment variable when
it is first imported; every module reaches pymavlink through here, so that choice is made
in this one place, before any pymavlink import, for the product, the tests and every
subprocess they start (children inherit the environment).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["mav", "mavutil"]
