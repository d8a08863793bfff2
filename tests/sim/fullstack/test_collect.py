"""The full-stack report's command latencies and neighbour-link loss (no processes:
the per-agent figures the workers report, as collect() reads them)."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from companion.neighbours import NeighbourLink, NeighbourTable, Peer
from sim.fullstack.agent_worker import WireAgent
from sim.fullstack.collect import _latency, neighbour_packets
from tests.support.shows import SHORT_5


def _agent(sysid: int, **kw: Any) -> dict[str, Any]:
    a = {"sysid": sysid, "commands": [], "nbr_sent": 0, "nbr_accepted": 0, "nbr_stale": 0}
    return a | {"loss_seen": 0, "loss_dropped": 0} | kw


def test_load_latency_counts_each_agents_first_load_only() -> None:
    """A GCS restarted mid-show delivers the LoadShow again (19.6 s later): that one
    answers no POST of the run and was the 19.6 s p95 of ``load``."""
    t0 = time.time()
    agents = [
        _agent(1, commands=[["LoadShow", "a", t0 + 0.020], ["StartAt", "b", t0 + 9.0],
                            ["LoadShow", "c", t0 + 19.6]]),
        _agent(2, commands=[["LoadShow", "a", t0 + 0.030], ["LoadShow", "c", t0 + 19.61]]),
        _agent(3, commands=[]),  # never got one: no figure, not a zero
    ]  # fmt: skip
    load = _latency(agents, "LoadShow", t0)
    assert load is not None
    assert load["max"] == 30.0
    assert load["p50"] == 25.0
    assert _latency(agents, "StartAt", t0 + 8.99) == {"p50": 10.0, "p95": 10.0, "max": 10.0}


def test_neighbour_loss_leaves_out_what_was_sent_to_a_killed_agent() -> None:
    # three agents, each sending 100 datagrams to each of the other two; agent 3 killed
    # after 40: the two others sent it 60 more each, which no one received
    agents = [
        _agent(1, nbr_sent=200, nbr_accepted=100 + 40, nbr_sent_to_killed=60),
        _agent(2, nbr_sent=200, nbr_accepted=100 + 40, nbr_sent_to_killed=60),
        _agent(3, nbr_sent=80, nbr_accepted=80),
    ]
    nb = neighbour_packets(agents, 0.0)
    assert nb["sent"] == 480
    assert nb["sent_to_killed"] == 120
    assert nb["loss"] == 0.0  # was 120 / 480 = 0.25 "lost"


def test_a_worker_counts_the_broadcasts_after_a_neighbour_was_killed() -> None:
    table = NeighbourTable([2, 3], np.array([1.0, 1.0]), 1.0)
    nl = NeighbourLink(table, b"k" * 32, 1)
    nl.set_peers({s: Peer(s, s, "127.0.0.1", 15500 + s) for s in (1, 2, 3, 4)})
    me = SimpleNamespace(nlink=nl, cfg=SimpleNamespace(sysid=1), seq_at_peer_kill={})
    nl.seq = 40
    WireAgent.peer_killed(me, 3)  # type: ignore[arg-type]
    WireAgent.peer_killed(me, 4)  # type: ignore[arg-type]  # not a neighbour: sent nothing
    WireAgent.peer_killed(me, 1)  # type: ignore[arg-type]  # itself
    nl.seq = 100
    WireAgent.peer_killed(me, 3)  # type: ignore[arg-type]  # told twice: the first counts
    assert me.seq_at_peer_kill == {3: 40}
    assert WireAgent.sent_to_killed(me) == 60  # type: ignore[arg-type]


def test_the_report_prints_neighbour_loss_as_a_percentage() -> None:
    """The loss is a fraction in the JSON; the text said '0.2 lost of 1000 sent' (read as
    a count) and, for a one-drone show, 'n/a lost of 0 sent'."""
    from sim.fullstack.cli import _links

    nb = {"sent": 1000, "loss": 0.2, "injected_loss": 0.2}
    assert _links(nb) == "20.0% lost of 1000 sent (injected 20%)"
    assert (
        _links({**nb, "loss": 0.0, "injected_loss": 0.0}) == "0.0% lost of 1000 sent (injected 0%)"
    )
    assert _links({"sent": 0, "loss": None, "injected_loss": 0.0}) == "none sent (no neighbours)"


def test_a_recording_without_observer_estimates_is_drawn_without_that_row(tmp_path: Path) -> None:
    """A --wire recording has no observer estimates (they are on board the agents): the
    plot draws the views and the tracking error, and no observer row of NaN."""
    from PIL import Image

    from shared.show.files import load_show
    from sim.rehearsal import RehearsalResult
    from sim.rehearsal.plots import plot_rehearsal

    show = load_show(SHORT_5)
    t = np.linspace(0.0, 16.0, 81)
    pos = np.zeros((t.size, 5, 3), dtype=np.float32)
    pos[:, :, 1] = np.arange(5) * 2.0
    flown = RehearsalResult(
        report=None,
        times=t,
        positions=pos,
        planned=pos.copy(),
        colors=np.full((t.size, 5, 3), 255, dtype=np.uint8),
        tracking_rms_t=np.full(t.size, 0.05),
        estimates=np.full((t.size, 6), np.nan),
        disturbance=np.full((t.size, 3), np.nan),
        air=np.full((t.size, 3), np.nan),
    )
    out = plot_rehearsal(show, [("wire", flown)], tmp_path / "w.png")
    with Image.open(out) as im:
        assert im.size == (1260, 960)  # three rows (9.6 in at 100 dpi), not four (12 in)
