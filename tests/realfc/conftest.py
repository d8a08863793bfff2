"""The real ArduCopter SITL fixture for this folder's tests (``tests/support/arducopter.py``)."""

from tests.support.arducopter import arducopter_sitl

__all__ = ["arducopter_sitl"]
