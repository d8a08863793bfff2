"""The real ArduCopter SITL: :mod:`tests.support.arducopter`."""

from tests.support.arducopter import *  # noqa: F403
