"""The SITL child: ``SimFleet`` with one vehicle per show slot, recording the true states.

Protocol (JSON lines): in ``{"config": {...}}`` →
out ``{"ports": {"ports": [...], "epoch": UTC, "cpu_s": s}}``;
then ``{"status": {...}}`` twice a second; in ``{"stop": {"out": PATH}}`` → the track is
written to PATH (``.npz``: t [s sim], utc, wall [s host UTC], pos (T, N, 3), vel,
armed (T, N)) and out
``{"stopped": {"cpu_s", "ticks", "late_ticks", "dropped_steps"}}``.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import numpy as np

from shared.geodesy import GeoOrigin
from sim.fullstack.stdio import emit, lines
from sim.physics.wind import parse_wind
from sim.sitl import Flavour, FleetConfig, SimFleet
from sim.sitl.fleet import DEFAULT_ORIGIN


class Recorder:
    def __init__(self, fleet: SimFleet, hz: float) -> None:
        self.fleet = fleet
        self.hz = hz
        self.t: list[float] = []
        self.utc: list[float] = []
        self.wall: list[float] = []
        self.pos: list[np.ndarray] = []
        self.vel: list[np.ndarray] = []
        self.armed: list[np.ndarray] = []

    def sample(self) -> None:
        f = self.fleet
        self.t.append(f.sim_time)
        self.utc.append(f.utc())
        # The host's clock as well, the realtime_factor's denominator: utc() follows it
        # only while SimFleet re-anchors its epoch (speed-up 1, no fixed epoch).
        self.wall.append(time.time())
        self.pos.append(f.positions().astype(np.float32))
        self.vel.append(f.velocities().astype(np.float32))
        self.armed.append(np.array([v.armed for v in f.vehicles]))

    async def run(self) -> None:
        period = 1.0 / (self.hz * self.fleet.config.speedup)
        while True:
            self.sample()
            await asyncio.sleep(period)

    def save(self, path: str) -> None:
        t = np.asarray(self.t)
        np.savez(
            path,
            t=t,
            utc=np.asarray(self.utc),
            wall=np.asarray(self.wall),
            pos=np.stack(self.pos),
            vel=np.stack(self.vel),
            armed=np.stack(self.armed),
        )


def status(fleet: SimFleet) -> dict[str, Any]:
    pos = fleet.positions()
    return {
        "t": fleet.sim_time,
        "armed": [v.armed for v in fleet.vehicles],
        "z": [round(float(z), 2) for z in pos[:, 2]],
        "mode": [v.mode_name() for v in fleet.vehicles],
    }


async def main() -> None:
    inbox = lines()
    first = await anext(inbox)
    c = first["config"]
    homes = np.asarray(c["homes"], dtype=np.float64)
    n = homes.shape[0]
    bounds = c.get("bounds")
    wind = parse_wind(
        c.get("wind", "none"),
        n,
        int(c.get("seed", 0)),
        bounds=(tuple(bounds[0]), tuple(bounds[1])) if bounds else None,
    )
    origin = c.get("origin")
    cfg = FleetConfig(
        n=n,
        origin=GeoOrigin(*map(float, origin)) if origin else DEFAULT_ORIGIN,
        flavour=Flavour(c.get("flavour", "px4")),
        base_port=0,
        gcs_base_port=0,
        homes=homes,
        # The real autopilot's start-up (boot mode, streams on request, EKF convergence,
        # GNSS clock, spool-up) on the fast rehearsal's plant, so the two compare.
        plant="multirotor",
        speedup=float(c.get("speedup", 1.0)),
        tick_hz=float(c.get("tick_hz", 25.0)),
        seed=int(c.get("seed", 0)),
        sensor=str(c.get("sensor", "none")),
        gcs_link=False,
        params={k: float(v) for k, v in c.get("params", {}).items()},
        unix_epoch=None,  # anchored when the tick loop starts (SimFleet.utc)
    )
    async with SimFleet(cfg, wind=wind) as fleet:
        rec = Recorder(fleet, float(c.get("record_hz", 25.0)))

        async def report() -> None:
            while True:
                emit({"status": status(fleet)})
                await asyncio.sleep(0.5)

        while fleet.stats.ticks == 0:  # noqa: ASYNC110  # the clock starts with the loop
            await asyncio.sleep(0.01)
        tasks = [asyncio.create_task(rec.run()), asyncio.create_task(report())]
        emit(
            {
                "ports": {
                    "ports": fleet.api_ports,
                    "epoch": fleet.epoch,
                    "cpu_s": time.process_time(),
                }
            }
        )
        out = None
        try:
            async for msg in inbox:
                if "stop" in msg:
                    out = msg["stop"].get("out")
                    break
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        rec.sample()
        if out:
            rec.save(out)
        st = fleet.stats
        emit(
            {
                "stopped": {
                    "cpu_s": time.process_time(),
                    "ticks": st.ticks,
                    "late_ticks": st.late_ticks,
                    "dropped_steps": st.dropped_steps,
                }
            }
        )


if __name__ == "__main__":
    try:
        asyncio.run(main())
    except StopAsyncIteration:
        pass  # the orchestrator closed our stdin before configuring us
    except Exception as exc:  # report, never a silent death
        emit({"error": f"sitl worker: {exc!r}"})
        raise
