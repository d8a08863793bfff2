"""The autopilot back end an :class:`~companion.agent_config.AgentConfig` names, built.

The agent is given its autopilot, and the ``.tlog`` it writes to close at the end:

>>> tlog = open_tlog(cfg)
>>> agent = Agent(cfg, link, make_autopilot(cfg, tlog=tlog), tlog=tlog)

Tests and benchmarks pass an in-memory autopilot instead.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from companion.agent_config import AgentConfig
from companion.autopilot import Autopilot, Flavour
from companion.tlog import TlogWriter

__all__ = ["make_autopilot", "open_tlog"]


def open_tlog(cfg: AgentConfig) -> TlogWriter | None:
    """The ``.tlog`` the pymavlink back end writes into ``cfg.log_dir`` (None: no log
    folder, or the MAVSDK back end, which sees no MAVLink bytes)."""
    if cfg.log_dir is None or cfg.api == "mavsdk":
        return None
    return TlogWriter(cfg.log_dir / f"agent-{cfg.sysid}.tlog")


def make_autopilot(
    cfg: AgentConfig,
    *,
    tlog: TlogWriter | None = None,
    wall: Callable[[], float] = time.time,
    monotonic: Callable[[], float] = time.monotonic,
) -> Autopilot:
    """``cfg.api``'s back end for ``cfg.fc``, expecting ``cfg.autopilot``'s flavour; the
    pymavlink one writes every packet to ``tlog`` (:func:`open_tlog`) when given one."""
    expect = None if cfg.autopilot == "auto" else Flavour(cfg.autopilot)
    if cfg.api == "mavsdk":
        from companion.mavsdk_fc import MavsdkAutopilot

        return MavsdkAutopilot(cfg.fc, cfg.sysid, expect=expect, monotonic=monotonic, wall=wall)
    from companion.pymavlink_fc import PymavlinkAutopilot

    return PymavlinkAutopilot(
        cfg.fc, cfg.sysid, expect=expect, tlog=tlog, monotonic=monotonic, wall=wall
    )
