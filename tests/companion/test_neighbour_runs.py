"""Neighbour packets bound to one run of a show, and the neighbour link's quality."""

from __future__ import annotations

import asyncio

import numpy as np

from companion.neighbours import NeighbourLink, NeighbourTable, Peer
from shared.neighbour_packet import NeighbourPacket, encode
from tests.support.timing import slow

KEY = b"skyform:showtext"  # the standalone default: the same every run of the show
SID = 1234
START = 1765000000.0  # this run's start, UTC [s]


class Mono:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _link(mono: Mono | None = None) -> tuple[NeighbourLink, NeighbourTable]:
    table = NeighbourTable(slots=[2], weights=np.array([1.0]), pin=1.0)
    link = NeighbourLink(table, KEY, SID, mono or Mono())
    link.set_peers({2: Peer(2, 2, "127.0.0.1", 1)})
    return link, table


def _pkt(seq: int, t: float, pos: tuple[float, float, float], start: float = START) -> bytes:
    return encode(NeighbourPacket(2, SID, seq, t, pos, (0.0, 0.0, 0.0), start=start), KEY)


def test_a_packet_of_an_earlier_run_does_not_take_over_a_neighbour() -> None:
    """An authentic packet captured in an earlier run (show time 20 s, seq 1000) was
    taken for a restarted sequence: it reset the window, held the table and every
    genuine packet after it was refused as replayed."""
    link, table = _link()
    link.bind_run(START)
    for i in range(5):
        link.on_datagram(_pkt(250 + i, 5.0 + 0.02 * i, (1.0, 0.0, 5.0)))
    earlier = _pkt(1000, 20.0, (9.0, 9.0, 9.0), start=START - 600.0)
    link.on_datagram(earlier)
    assert table.entries[2].pkt.pos == (1.0, 0.0, 5.0)
    assert table.rejected == {"another run": 1}
    for i in range(5, 30):
        link.on_datagram(_pkt(250 + i, 5.0 + 0.02 * i, (1.0, 0.0, 5.0)))
    assert link.accepted == 30
    assert table.entries[2].pkt.t == 5.0 + 0.02 * 29
    assert table.rejected == {"another run": 1}


def test_a_neighbour_restarted_in_the_same_run_is_heard_again() -> None:
    """Its agent restarted mid-show (--late-start) with the run's start: sequence from 1."""
    link, table = _link()
    link.bind_run(START)
    for k in range(1, 501):
        link.on_datagram(_pkt(k, 0.02 * k, (float(k), 0.0, 0.0)))
    link.on_datagram(_pkt(1, 12.0, (7.0, 7.0, 7.0), start=START + 0.3))
    assert link.accepted == 501
    assert table.entries[2].pkt.pos == (7.0, 7.0, 7.0)
    link.on_datagram(_pkt(2, 12.02, (8.0, 8.0, 8.0)))
    assert link.accepted == 502
    assert table.rejected == {}


def test_a_new_run_forgets_the_last() -> None:
    """Bound to a new start, what the last run took (its later show times) is gone."""
    link, table = _link()
    link.bind_run(START - 600.0)
    link.on_datagram(_pkt(900, 18.0, (9.0, 9.0, 9.0), start=START - 600.0))
    link.bind_run(START)
    link.on_datagram(_pkt(1, 0.5, (1.0, 2.0, 3.0)))
    assert link.accepted == 2
    assert table.entries[2].pkt.pos == (1.0, 2.0, 3.0)


def test_link_quality_counts_what_the_neighbours_sent() -> None:
    mono = Mono()
    link, table = _link(mono)
    link.bind_run(START)
    assert link.link_quality(mono()) is None  # nothing heard yet
    for k in range(1, 201):  # 25 Hz for 8 s, every fourth packet lost
        mono.t += 0.04
        if k % 4:
            link.on_datagram(_pkt(k, 0.04 * k, (0.0, 0.0, 5.0)))
    q = link.link_quality(mono())
    assert q is not None
    assert abs(q - 0.75) < 0.02
    mono.t += table.drop_s  # silent since: nothing of what it sends arrives
    assert link.link_quality(mono()) == 0.0


async def test_sent_packets_carry_the_run_start() -> None:
    """Over loopback sockets: a receiver of the same run takes them, one of another
    run refuses them."""
    links = []
    for _sysid in (1, 2, 3):
        table = NeighbourTable(slots=[1], weights=np.array([1.0]), pin=1.0)
        nl = NeighbourLink(table, KEY, SID)
        await nl.open("127.0.0.1", 0)
        links.append(nl)
    sender, same, other = links
    try:
        peers = {1: Peer(1, 1, "127.0.0.1", sender.port)}
        same.set_peers(peers)
        other.set_peers(peers)
        sender.table.slots = [2, 3]
        sender.set_peers(
            {2: Peer(2, 2, "127.0.0.1", same.port), 3: Peer(3, 3, "127.0.0.1", other.port)}
        )
        sender.bind_run(START)
        same.bind_run(START + 0.2)  # its own --start-at +S, computed a moment later
        other.bind_run(START + 30.0)
        for k in range(10):
            sender.send_state(1, 0.02 * k, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), 6)
        async with asyncio.timeout(slow(5.0)):
            while same.accepted + sum(other.table.rejected.values()) < 20:  # noqa: ASYNC110
                await asyncio.sleep(0.01)
        assert same.accepted == 10
        assert other.accepted == 0
        assert other.table.rejected == {"another run": 10}
    finally:
        for nl in links:
            nl.close()
