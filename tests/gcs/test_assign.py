"""The automatic slot → vehicle assignment: vehicles it cannot place are named."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.assign import auto_assign
from shared.errors import Refusal

HOMES = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])


def test_unusable_positions_are_named_with_why() -> None:
    """Positions of ±1e308 made the cost matrix inf, and scipy's "cost matrix is
    infeasible" came back to the operator, naming no vehicle."""
    vehicles = {
        4: (0.0, 0.5, 0.0),
        7: (-1e308, 1e308, 0.0),
        9: (float("inf"), 0.0, 0.0),
    }
    with pytest.raises(Refusal, match="usable position") as ei:
        auto_assign(HOMES, vehicles)
    msg = str(ei.value)
    assert msg.startswith("2 slots but only 1 of 3 vehicles report a usable position (")
    assert "sysid 7: position (-1e+308, 1e+308) m is 1.41e+308 m from a home" in msg
    assert "sysid 9: position (inf, 0) is not finite" in msg
    assert "sysid 4" not in msg
    assert "infeasible" not in msg


def test_enough_usable_vehicles_fly_and_the_others_are_left_out() -> None:
    vehicles = {4: (0.0, 0.5, 0.0), 5: (3.0, 0.2, 0.0), 7: (1e308, 1e308, 0.0)}
    assert auto_assign(HOMES, vehicles) == {1: 4, 2: 5}
