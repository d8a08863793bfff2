"""Data passed between the plant, the reference, the neighbours and the controllers.

All arrays are vectorised over drones: (N,) or (N, 3); local frame x = north,
y = east, z = up; metres, m/s, rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.frames import F64, local_to_ned, velocity_from_polar

__all__ = ["Command", "FleetState", "NeighbourInputs", "Reference", "pin_denominator"]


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

    def consensus_term(self, k1: float | F64) -> F64:
        """(k1 Σ_k a_ik (x_k − r_k) + Σ_k a_ik (ẋ_k − ṙ_k)) / (d_i + b_i), (N, 3), a fresh array.

        d_i = Σ_k a_ik; a drone with neither a live neighbour nor a pin counts b_i = 1
        (its sums are zero, so it tracks its own reference).
        """
        w = self.weight
        q = self.pos - self.ref_pos
        q *= k1
        q += self.vel
        q -= self.ref_vel
        out: F64 = np.einsum("nk,nkj->nj", w / pin_denominator(w, self.pin)[:, None], q)
        return out


def pin_denominator(weight: F64, pin: F64) -> F64:
    """d_i + b_i (N,) of the consensus law, with b_i = 1 for a drone linked to nothing."""
    d = weight.sum(axis=1)
    out: F64 = d + np.where(d + pin > 1e-9, pin, 1.0)
    return out


class Command:
    """Controller output per drone: speed v_c (m/s), flight-path angle γ_c and course χ_c (rad).

    Built from (v, γ, χ), or by the controllers from the velocity setpoint they
    computed and its course (:meth:`from_velocity`); the other form is derived on
    first use and kept. Immutable: the arrays it hands out are read-only.
    """

    __slots__ = ("_accel", "_chi", "_gamma", "_position", "_speed", "_velocity")

    def __init__(self, speed: F64, gamma: F64, chi: F64) -> None:
        self._speed: F64 | None = speed
        self._gamma: F64 | None = gamma
        self._chi: F64 = chi
        self._velocity: F64 | None = None
        self._accel: F64 | None = None
        self._position: F64 | None = None

    @classmethod
    def from_velocity(cls, vel: F64, chi: F64) -> Command:
        """The command whose setpoint is ``vel`` (N, 3), local frame, with course ``chi`` (N,).

        The horizontal part of ``vel`` must point along ``chi`` where it is non-zero;
        the command takes ``vel`` over (the caller must not write to it afterwards).
        """
        c = cls.__new__(cls)
        c._speed = c._gamma = None
        c._chi = chi
        vel.flags.writeable = False
        c._velocity = vel
        c._accel = c._position = None
        return c

    def with_targets(self, accel: F64 | None = None, position: F64 | None = None) -> Command:
        """This command with an acceleration feed-forward (N, 3) m/s² and/or a position
        target (N, 3) m, both local frame, set (the arrays are taken over, read-only).

        An autopilot given the acceleration adds it to what its own velocity loop
        asks (SET_POSITION_TARGET_LOCAL_NED velocity + acceleration), so it need not
        lag a changing setpoint; a position target hands the loop closure over to the
        autopilot's position controller (the ``position`` baseline).
        """
        c = Command.__new__(Command)
        c._speed, c._gamma, c._chi = self._speed, self._gamma, self._chi
        c._velocity, c._accel, c._position = self._velocity, self._accel, self._position
        if accel is not None:
            accel.flags.writeable = False
            c._accel = accel
        if position is not None:
            position.flags.writeable = False
            c._position = position
        return c

    @property
    def accel(self) -> F64 | None:
        """Acceleration feed-forward (N, 3) m/s², local frame; None: the setpoint alone."""
        return self._accel

    @property
    def position(self) -> F64 | None:
        """Position target (N, 3) m, local frame; None: a velocity command."""
        return self._position

    @property
    def speed(self) -> F64:
        if self._speed is None:
            v = self.velocity()
            self._speed = np.sqrt(np.einsum("...i,...i->...", v, v))
        return self._speed

    @property
    def gamma(self) -> F64:
        if self._gamma is None:
            v = self.velocity()
            vxy = np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])
            self._gamma = np.arctan2(v[..., 2], vxy)
        return self._gamma

    @property
    def chi(self) -> F64:
        return self._chi

    def velocity(self) -> F64:
        """The local-frame velocity setpoint (N, 3) this command stands for (read-only)."""
        v = self._velocity
        if v is None:
            # Built from (v, γ, χ): both are set, so these read them back.
            v = velocity_from_polar(self.speed, self.gamma, self._chi)
            v.flags.writeable = False  # computed once and shared by every caller
            self._velocity = v
        return v

    def velocity_ned(self) -> F64:
        """The same setpoint in NED, for SET_POSITION_TARGET_LOCAL_NED."""
        return local_to_ned(self.velocity())

    def __repr__(self) -> str:
        return f"Command(speed={self.speed!r}, gamma={self.gamma!r}, chi={self.chi!r})"

    @staticmethod
    def hold(n: int) -> Command:
        z = np.zeros(n)
        return Command(z, z.copy(), z.copy())
