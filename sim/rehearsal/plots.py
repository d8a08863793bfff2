"""Rehearsal pictures (matplotlib, headless Agg backend).

* :func:`plot_rehearsal`: top views (north up, east right) and audience side
  views (east right, up up, looking north) of the flown swarm coloured by its
  LEDs at a few show instants (the middles of the formation holds), tracking
  RMS error over time per controller, and drone 1's observer estimate against
  the true disturbance in the channel the wind enters (the multirotor's
  velocity channel, c_d (W − V) plus the autopilot velocity integral in m/s²; the
  paper plant's position channel, W in m/s).
* :func:`animate_rehearsal`: the show as the audience sees it (side view, east
  right), GIF via Pillow, or MP4 when the path ends in ``.mp4`` and ffmpeg is present.

Recorded positions are in the show's frame (x along ``origin.heading_deg``); both
turn them onto the compass (x north, y east) first, so a show with a heading is
drawn as it lies on the field.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation
from matplotlib.artist import Artist
from matplotlib.axes import Axes

from shared.frames import ShowAxes
from shared.show.model import Show
from sim.rehearsal import RehearsalResult

__all__ = ["animate_rehearsal", "plot_rehearsal", "show_instants"]

_BG = "#05070d"


def show_instants(show: Show, count: int = 3) -> list[float]:
    """``count`` instants (s) to draw, in order: the middles of the formation holds
    between two morphs (spread evenly when there are more); if fewer, the shape of a
    hold that starts or ends the show where it is held in the air (the end of a
    take-off hold, the start of a landing one), then instants spread over the middle
    of the show."""
    kf = show.formations.keyframes
    d = show.duration
    inner: list[float] = []
    edge: list[float] = []
    for a, b in itertools.pairwise(kf):
        if a.offsets != b.offsets or b.t <= a.t:
            continue
        if a.t > 0 and b.t < d:
            inner.append(0.5 * (a.t + b.t))
        elif a.t <= 0 < b.t < d:
            edge.append(float(b.t))  # the take-off hold: its shape at the top of the climb
        elif 0 < a.t < d <= b.t:
            edge.append(float(a.t))  # the landing hold: its shape before the descent
    if len(inner) >= count:
        idx = np.linspace(0, len(inner) - 1, count).round().astype(int)
        return [inner[i] for i in idx]
    picked = inner + edge[: count - len(inner)]
    for t in np.linspace(0.3 * d, 0.7 * d, count):  # no holds to show: spread
        if len(picked) >= count:
            break
        if all(abs(t - p) > 0.05 * d for p in picked):
            picked.append(float(t))
    return sorted(picked)


def _axes(show: Show) -> ShowAxes:
    """The show frame's axes: x ``origin.heading_deg`` clockwise from north (0 without)."""
    return ShowAxes(show.origin.heading_deg if show.origin is not None else 0.0)


def _frame(res: RehearsalResult, t: float) -> int:
    return int(np.clip(np.searchsorted(res.times, t), 0, res.times.size - 1))


def _scatter(ax: Axes, x: np.ndarray, y: np.ndarray, rgb: np.ndarray, s: float) -> None:
    ax.set_facecolor(_BG)
    ax.scatter(x, y, c=np.clip(rgb / 255.0, 0.15, 1.0), s=s, edgecolors="none")
    ax.set_aspect("equal", adjustable="datalim")
    ax.tick_params(labelsize=7)


def plot_rehearsal(
    show: Show, runs: Sequence[tuple[str, RehearsalResult]], path: str | Path
) -> Path:
    """Write the rehearsal figure to ``path`` (PNG); ``runs[0]`` is drawn in the views.

    The observer row draws the estimate of the ``smdo-dsc`` run, else of the first run
    that recorded one (a ``--wire`` run's estimates are on board the agents, not in its
    recording; ``dsc`` and ``pd`` run no observer), and is left out when no run has one."""
    name0, res = runs[0]
    instants = show_instants(show)
    n = res.positions.shape[1]
    dot = float(np.clip(2000.0 / max(n, 1), 2.0, 40.0))
    axes = _axes(show)
    observed = [(nm, r) for nm, r in runs if r.observed.size and np.isfinite(r.observed).any()]
    obs = next((x for x in observed if x[0] == "smdo-dsc"), observed[0] if observed else None)
    rows = 4 if obs is not None else 3
    fig = plt.figure(figsize=(4.2 * len(instants), 12 if obs is not None else 9.6), dpi=100)
    gs = fig.add_gridspec(rows, len(instants), height_ratios=[1, 1, 0.8, 0.8][:rows])
    for c, t in enumerate(instants):
        k = _frame(res, t)
        p, rgb = axes.to_north(res.positions[k]), res.colors[k].astype(float)
        ax = fig.add_subplot(gs[0, c])
        _scatter(ax, p[:, 1], p[:, 0], rgb, dot)
        ax.set_title(f"top view t={res.times[k]:.0f} s ({name0})", fontsize=9)
        ax.set_xlabel("east (m)", fontsize=8)
        ax.set_ylabel("north (m)", fontsize=8)
        ax = fig.add_subplot(gs[1, c])
        _scatter(ax, p[:, 1], p[:, 2], rgb, dot)
        ax.set_title(f"audience view t={res.times[k]:.0f} s", fontsize=9)
        ax.set_xlabel("east (m)", fontsize=8)
        ax.set_ylabel("up (m)", fontsize=8)
    ax = fig.add_subplot(gs[2, :])
    for name, r in runs:
        ax.semilogy(r.times, np.maximum(r.tracking_rms_t, 1e-4), label=name, lw=1.2)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("fleet RMS tracking error (m)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    if obs is not None:
        obs_name, smdo = obs
        ax = fig.add_subplot(gs[3, :])
        # the observer's frame is the show's: turned onto the compass like the positions
        true, est = axes.to_north(smdo.disturbance), axes.to_north(smdo.observed)
        for i, (lab, col) in enumerate(zip("NEU", ("C0", "C1", "C2"), strict=True)):
            ax.plot(smdo.times, true[:, i], color=col, lw=1.0, label=f"true {lab}")
            ax.plot(smdo.times, est[:, i], color=col, lw=1.0, ls="--", label=f"SMDO ω̂ {lab}")
        ax.set_xlabel("t (s)")
        pos_ch = smdo.observer_channel == "position"
        ax.set_ylabel("W (m/s)" if pos_ch else "c_d (W − V) + integral (m/s²)")
        ax.set_title(
            f"drone 1: {'position' if pos_ch else 'velocity'}-channel disturbance and the "
            f"observer of the {obs_name} run",
            fontsize=9,
        )
        ax.legend(fontsize=7, ncol=6)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{show.name}: {n} drones", fontsize=11)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out)
    plt.close(fig)
    return out


def animate_rehearsal(
    show: Show, res: RehearsalResult, path: str | Path, fps: int = 10, max_frames: int = 150
) -> Path:
    """Render the flown show from the audience (side view, east right, up) to GIF/MP4."""
    out = Path(path)
    step = max(1, int(np.ceil(res.times.size / max_frames)))
    frames = np.arange(0, res.times.size, step)
    # only the frames drawn, turned onto the compass (x north, y east): not the whole record
    p = _axes(show).to_north(res.positions[frames])
    n = p.shape[1]
    fig, ax = plt.subplots(figsize=(6, 4), dpi=80)
    fig.patch.set_facecolor(_BG)
    ax.set_facecolor(_BG)
    ax.set_xlim(float(p[..., 1].min()) - 2, float(p[..., 1].max()) + 2)
    ax.set_ylim(-1, float(p[..., 2].max()) + 3)
    ax.set_aspect("equal")
    ax.axis("off")
    sc = ax.scatter(p[0, :, 1], p[0, :, 2], s=float(np.clip(1500.0 / n, 2, 30)), edgecolors="none")
    txt = ax.text(0.02, 0.95, "", color="w", transform=ax.transAxes, fontsize=8)

    def draw(m: int) -> list[Artist]:
        k = int(frames[m])
        sc.set_offsets(np.column_stack((p[m, :, 1], p[m, :, 2])))
        sc.set_facecolor(np.clip(res.colors[k] / 255.0, 0.1, 1.0))
        txt.set_text(f"{show.name}  t={res.times[k]:.0f} s")
        return [sc, txt]

    anim = animation.FuncAnimation(fig, draw, frames=range(frames.size), blit=False)
    if out.suffix == ".mp4" and animation.writers.is_available("ffmpeg"):
        anim.save(out, writer=animation.FFMpegWriter(fps=fps))
    else:
        anim.save(out, writer=animation.PillowWriter(fps=fps))
    plt.close(fig)
    return out
