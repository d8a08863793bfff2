"""Controllers by name behind one protocol: the rehearsal, the agent and the tests share them."""

from __future__ import annotations

from typing import Protocol

from shared.control.baselines import PDController, PositionController
from shared.control.dsc import FormationController
from shared.control.gains import CommandLimits, Gains
from shared.control.paper_law import PaperController
from shared.control.types import Command, FleetState, NeighbourInputs, Reference
from shared.frames import F64

__all__ = ["CONTROLLERS", "CONTROLLER_ALIASES", "Controller", "make_controller"]

CONTROLLERS = ("smdo-dsc", "dsc", "pd", "position", "paper")

CONTROLLER_ALIASES: dict[str, str] = {"seed": "paper"}
"""Deprecated controller names still accepted, and the name each stands for."""


class Controller(Protocol):
    """Measured state, reference and neighbour data in; (v_c, γ_c, χ_c) out."""

    n: int

    @property
    def estimates(self) -> F64: ...

    def reset(self, state: FleetState) -> None: ...

    def step(
        self, state: FleetState, ref: Reference, nb: NeighbourInputs, dt: float
    ) -> Command: ...


def make_controller(name: str, n: int, gains: Gains, limits: CommandLimits) -> Controller:
    """``smdo-dsc`` (default), ``dsc`` (no observer), ``pd``, ``position`` (the plan streamed
    to the autopilot's position controller) or the design paper's law taken literally
    (``paper``); a name in :data:`CONTROLLER_ALIASES` stands for its current name."""
    name = CONTROLLER_ALIASES.get(name, name)
    if name == "smdo-dsc":
        return FormationController(n, gains, limits, use_observer=True)
    if name == "dsc":
        return FormationController(n, gains, limits, use_observer=False)
    if name == "pd":
        return PDController(n, gains, limits)
    if name == "position":
        return PositionController(n, gains, limits)
    if name == "paper":
        return PaperController(n, gains, limits)
    raise ValueError(f"unknown controller {name!r}: expected one of {', '.join(CONTROLLERS)}")
