"""The real ArduCopter SITL fixture for this folder's tests (``tests/realfc/sitl.py``)."""

from tests.realfc.sitl import arducopter_sitl

__all__ = ["arducopter_sitl"]
