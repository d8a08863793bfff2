"""The autopilot back end an :class:`~companion.agent_config.AgentConfig` names, built.

The agent is given its autopilot (``Agent(cfg, link, make_autopilot(cfg))``): tests and
benchmarks pass an in-memory one instead.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from companion.agent_config import AgentConfig
from companion.autopilot import Autopilot, Flavour

__all__ = ["make_autopilot"]


def make_autopilot(
    cfg: AgentConfig,
    *,
    wall: Callable[[], float] = time.time,
    monotonic: Callable[[], float] = time.monotonic,
) -> Autopilot:
    """``cfg.api``'s back end for ``cfg.fc``, expecting ``cfg.autopilot``'s flavour; the
    pymavlink one writes a ``.tlog`` into ``cfg.log_dir`` when one is given."""
    expect = None if cfg.autopilot == "auto" else Flavour(cfg.autopilot)
    if cfg.api == "mavsdk":
        from companion.mavsdk_fc import MavsdkAutopilot

        return MavsdkAutopilot(cfg.fc, cfg.sysid, expect=expect, monotonic=monotonic, wall=wall)
    tlog = None
    if cfg.log_dir is not None:
        from companion.tlog import TlogWriter

        tlog = TlogWriter(cfg.log_dir / f"agent-{cfg.sysid}.tlog")
    from companion.pymavlink_fc import PymavlinkAutopilot

    return PymavlinkAutopilot(
        cfg.fc, cfg.sysid, expect=expect, tlog=tlog, monotonic=monotonic, wall=wall
    )
