"""The disturbance observer's estimate of drone 0, read in the channel the wind enters,
and its error against the true disturbance."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from shared.frames import polar_from_velocity, velocity_from_polar

__all__ = ["observed_disturbance", "observer_channel", "observer_error"]


def observer_channel(controller: str, plant: str) -> Literal["velocity", "position"] | None:
    """The observer channel the wind enters, for ``controller`` on ``plant``; None when the
    controller runs no observer (``dsc`` has it switched off, ``pd`` has none).

    The multirotor plant feels the wind as a drag acceleration c_d (W − V) in its velocity
    response (m/s²); the paper plant, as in the paper, as the air velocity W added to its
    position kinematics (m/s), its velocity states (v, γ, χ) untouched."""
    if controller not in ("smdo-dsc", "paper"):
        return None
    return "position" if plant == "paper" else "velocity"


def observed_disturbance(
    controller: str, channel: str | None, est: np.ndarray, vel: np.ndarray
) -> np.ndarray:
    """Drone 0's estimate (T, 3) of the disturbance in ``channel``, in the show frame:
    position channel ω̂_x (m/s); velocity channel ω̂_V (m/s²), for ``paper``'s channels
    (v m/s², γ and χ rad/s) turned into the same axes through ∂V/∂(v, γ, χ) at the drone's
    velocity ``vel`` (T, 3): ω̂_v·f + v·ω̂_γ·u + v·cos γ·ω̂_χ·r, f along V, u above it, r to
    its right (the map the smdo-dsc law uses for the paper vehicle's lags)."""
    if channel is None or est.shape[1] < 6:
        return np.zeros((0, 3))
    if channel == "position":
        return est[:, :3].copy()
    if controller != "paper":
        return est[:, 3:6].copy()
    v, gamma, chi = polar_from_velocity(vel)
    one = np.ones_like(v)
    fwd = velocity_from_polar(one, gamma, chi)
    up = velocity_from_polar(one, gamma + 0.5 * math.pi, chi)
    right = velocity_from_polar(one, np.zeros_like(v), chi + 0.5 * math.pi)
    out: np.ndarray = (
        fwd * est[:, 3:4]
        + up * (v * est[:, 4])[:, None]
        + right * (v * np.cos(gamma) * est[:, 5])[:, None]
    )
    return out


def observer_error(observed: np.ndarray, dist: np.ndarray, airborne: np.ndarray) -> float | None:
    """RMS of |estimate − true disturbance| (m/s² or m/s, as the channel) of drone 0 over
    the recorded samples with it in the air (the observers are held or zeroed on the
    ground, where no plant feels the wind); None without an observer or such a sample."""
    if observed.shape[0] == 0 or not airborne.any():
        return None
    e = observed[airborne] - dist[airborne]
    return round(math.sqrt(float((e * e).sum(axis=1).mean())), 4)
