"""The test-wide slowdown factor: :mod:`tests.support.timing`."""

from tests.support.timing import SLOWDOWN, eventually, slow

__all__ = ["SLOWDOWN", "eventually", "slow"]
