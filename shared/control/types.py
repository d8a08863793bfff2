"""Data passed between the plant, the reference, the neighbours and the controllers.

All arrays are vectorised over drones: (N,) or (N, 3); local frame x = north,
y = east, z = up; metres, m/s, rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.frames import F64, local_to_ned, velocity_from_polar

__all__ = ["Command", "FleetState", "NeighbourInputs", "Reference"]


@dataclass(frozen=True)
class FleetState:
    """Measured state: position (N, 3) m and ground velocity (N, 3) m/s, local frame.

    ``on_ground`` (N,) is the autopilot's landed state where known: observers
    and filters do not integrate while the ground, not the air, holds a drone.
    ``air_vel`` (N, 3) is the vehicle's own velocity state where it differs from
    the ground velocity (the paper's v·(cosγ cosχ, cosγ sinχ, sinγ), with the
    wind as a disturbance of the position kinematics); None for a multirotor,
    whose velocity loop acts on the ground velocity itself.
    """

    pos: F64
    vel: F64
    on_ground: np.ndarray | None = None
    air_vel: F64 | None = None

    @property
    def own_vel(self) -> F64:
        """The velocity the vehicle's own actuator lags act on (N, 3)."""
        return self.vel if self.air_vel is None else self.air_vel

    @property
    def n(self) -> int:
        return int(self.pos.shape[0])


@dataclass(frozen=True)
class Reference:
    """Where each drone should be: desired position, velocity, acceleration (N, 3).

    ``leader_pos`` / ``leader_vel`` (3,) are the virtual leader's (node 0 of the
    graph); ``offset`` / ``offset_vel`` (N, 3) are T·p_body and its derivative.
    """

    pos: F64
    vel: F64
    acc: F64
    leader_pos: F64
    leader_vel: F64
    offset: F64
    offset_vel: F64


@dataclass(frozen=True)
class NeighbourInputs:
    """Neighbour data for the consensus sums, as fixed-degree arrays.

    ``pos``/``vel`` (N, K, 3): the neighbours' measured (or received) states;
    ``ref_pos``/``ref_vel`` (N, K, 3): their desired positions and velocities;
    ``weight`` (N, K): a_ij (0 for padding or a dropped neighbour);
    ``pin`` (N,): b_i, the weight of the link to the virtual leader.
    """

    pos: F64
    vel: F64
    ref_pos: F64
    ref_vel: F64
    weight: F64
    pin: F64

    def offset_sums(self) -> tuple[F64, F64]:
        """Σ_k a_ik (x_k − r_k) and Σ_k a_ik (ẋ_k − ṙ_k), both (N, 3): the consensus sums."""
        e: F64 = np.einsum("nk,nkj->nj", self.weight, self.pos - self.ref_pos)
        f: F64 = np.einsum("nk,nkj->nj", self.weight, self.vel - self.ref_vel)
        return e, f


@dataclass(frozen=True)
class Command:
    """Controller output per drone: speed v_c (m/s), flight-path angle γ_c and course χ_c (rad)."""

    speed: F64
    gamma: F64
    chi: F64

    def velocity(self) -> F64:
        """The local-frame velocity setpoint (N, 3) this command stands for (read-only)."""
        v: F64 | None = self.__dict__.get("_velocity")
        if v is None:
            v = velocity_from_polar(self.speed, self.gamma, self.chi)
            v.flags.writeable = False  # computed once and shared by every caller
            object.__setattr__(self, "_velocity", v)
        return v

    def velocity_ned(self) -> F64:
        """The same setpoint in NED, for SET_POSITION_TARGET_LOCAL_NED."""
        return local_to_ned(self.velocity())

    @staticmethod
    def hold(n: int) -> Command:
        z = np.zeros(n)
        return Command(z, z.copy(), z.copy())
