"""A show loaded for one slot: its compiled plan, neighbour table, law and limits.

:func:`load_slot` builds it from a ``LoadShow`` command (pure: no socket, no clock).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.autopilot import Telemetry
from companion.lights import LightCue
from companion.neighbours import NeighbourTable
from companion.safety import Fence, fence_polygon
from shared.control.design import noisy_velocity_gains
from shared.control.factory import Controller, make_controller
from shared.control.gains import CommandLimits, Gains
from shared.control.types import Reference
from shared.errors import ConfigError
from shared.sensors import SensorSpec
from shared.show.evaluate import CompiledShow, compile_show
from shared.show.load import parse_show
from shared.show.reference import ReferenceBlocks, floor_reference
from shared.topology import build_graph

__all__ = ["LoadedShow", "load_slot"]


@dataclass
class LoadedShow:
    cs: CompiledShow
    slot: int
    key: bytes
    show_id: int
    table: NeighbourTable
    controller: Controller
    limits: CommandLimits
    home: np.ndarray  # (3,) planned ground home of this slot, local frame [m]
    start_utc: float | None = None  # t = 0, UTC [s] on the show's clock (None: not started)
    refs: ReferenceBlocks | None = None
    lights: LightCue | None = None
    fence: Fence | None = None  # the geofence, local [m]

    def __post_init__(self) -> None:
        self.home_t = (float(self.home[0]), float(self.home[1]), float(self.home[2]))
        self.n_nbr = len(self.table.slots)
        self.nbr_rows = range(1, self.n_nbr + 1)  # their rows in the reference (see load_slot)

    def own_state(self, tel: Telemetry) -> tuple[np.ndarray, np.ndarray] | None:
        """Own position (home + NED → local) and velocity, local frame (3,) [m, m/s]."""
        if tel.pos_ned is None or tel.vel_ned is None:
            return None
        axes = self.cs.axes  # the autopilot's NED is north-aligned, the show's x may not be
        x, y, z = axes.from_ned(tel.pos_ned)
        h = self.home_t
        pos = np.array((h[0] + x, h[1] + y, h[2] + z))
        return pos, np.array(axes.from_ned(tel.vel_ned), dtype=np.float64)

    def reference(self, ts: float, floor: float, blend_m: float, accel: float) -> Reference:
        """This drone's reference (row 0) and its neighbours' (rows 1..K, table order) at
        show time ``ts`` [s], held above the air floor (:func:`floor_reference`)."""
        cs = self.cs
        t = min(max(ts, 0.0), cs.duration)
        if self.refs is not None:
            ref = self.refs.at(t)
        else:  # same row order as the blocks: this drone, then its neighbours
            full = cs.reference(t)
            idx = [self.slot - 1] + [s - 1 for s in self.table.slots]
            ref = Reference(
                full.pos[idx], full.vel[idx], full.acc[idx], full.leader_pos,
                full.leader_vel, full.offset[idx], full.offset_vel[idx],
            )  # fmt: skip
        return floor_reference(ref, floor, blend_m, accel)


def load_slot(
    show_json: str,
    slot: int,
    key: bytes,
    show_id: int,
    *,
    controller: str,
    rate: float,
    reference_block: int,
    sensor: SensorSpec | None,
) -> LoadedShow:
    """The show text flown as ``slot`` (1-based) by law ``controller`` at ``rate`` [Hz].

    ``sensor``: the position telemetry's noise when an estimator fuses it (its velocity
    is then as noisy as the rehearsal's), None when taken as it comes."""
    show = parse_show(show_json, source="load show")
    if not 1 <= slot <= show.drones:
        raise ConfigError("bad slot", where=str(slot), why=f"the show has 1..{show.drones}")
    cs = compile_show(show)
    graph = build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    row = slot - 1
    w = graph.weight[row]
    keep = w > 0
    slots = [int(j) + 1 for j in graph.nbr[row][keep]]
    table = NeighbourTable(slots, np.asarray(w[keep], dtype=np.float64), float(graph.pin[row]))
    limits = CommandLimits.from_show(show.limits)
    gains = Gains().with_overrides(show.controller)
    if sensor is not None:  # a noisy measured velocity, as the rehearsal's
        gains = noisy_velocity_gains(gains, sensor.vel_white)
    home = np.array(cs.homes[row], dtype=np.float64)
    home[2] = 0.0
    # Only this drone and its neighbours are evaluated each tick: row 0 is ours,
    # rows 1..K the neighbours in table order.
    mine = cs.rows([row] + [s - 1 for s in slots])
    return LoadedShow(
        cs, slot, key, show_id, table,
        make_controller(controller, 1, gains, limits), limits, home,
        refs=ReferenceBlocks(mine, 1.0 / rate, reference_block),
        lights=LightCue(mine, row=0),
        fence=fence_polygon(show),
    )  # fmt: skip
