"""Neighbour exchange: the peer table, the UDP endpoint and the neighbour table.

Packets are :mod:`shared.neighbour_packet` datagrams sent unicast to every peer at the
control rate. The table keeps the newest state per neighbour slot; a neighbour
silent for ``dead_reckon_s`` is extrapolated along its last velocity, one silent for
``drop_s`` gets weight 0 (the controller renormalises over who is left and falls
back to leader tracking when no one is).
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shared.control.types import NeighbourInputs, Reference
from shared.errors import ConfigError
from shared.frames import F64
from shared.neighbour_packet import (
    NeighbourPacket,
    Rejected,
    ReplayWindow,
    decode,
    encode_state,
)
from shared.net.udp import UdpSocket, resolve_ipv4

__all__ = ["AUTO_BASE_PORT", "NeighbourLink", "NeighbourTable", "Peer", "auto_peers", "load_peers"]

AUTO_BASE_PORT = 15500  # --peers auto: slot k's agent listens on AUTO_BASE_PORT + sysid


log = logging.getLogger("skyform.agent")

REORDER_S = 0.2  # s of show time a packet may arrive behind its sender's newest
QUALITY_WINDOW_S = 5.0  # s: the link quality counts the packets of this last stretch


@dataclass(frozen=True)
class Peer:
    slot: int
    sysid: int
    host: str
    port: int


def load_peers(path: str) -> dict[int, Peer]:
    """``{"peers": [{"slot": 1, "sysid": 1, "host": "10.0.0.11", "port": 15501}, …]}``."""
    try:
        obj = json.loads(Path(path).read_text())
        rows = obj["peers"]
        peers = {
            int(r["slot"]): Peer(int(r["slot"]), int(r["sysid"]), str(r["host"]), int(r["port"]))
            for r in rows
        }
    except FileNotFoundError:
        raise ConfigError("peer file not found", where=f"--peers {path}") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(
            "malformed peer file",
            where=f"--peers {path}",
            why=f'{exc!s}; expected {{"peers": [{{"slot", "sysid", "host", "port"}}, …]}}',
        ) from None
    for p in peers.values():
        if not (1 <= p.sysid <= 255 and 1 <= p.port <= 65535 and p.slot >= 1):
            raise ConfigError("bad peer entry", where=f"--peers {path} slot {p.slot}")
    return {s: _resolved(p, path) for s, p in peers.items()}


def _resolved(p: Peer, path: str) -> Peer:
    """``p`` with its host as the IPv4 address, looked up once at start-up (before the
    event loop runs) rather than by every neighbour datagram's ``sendto``."""
    try:
        host, _ = resolve_ipv4(p.host, p.port)
    except OSError as exc:
        raise ConfigError(
            f"peer host {p.host!r} does not resolve",
            where=f"--peers {path} slot {p.slot}",
            why=str(exc),
        ) from None
    return Peer(p.slot, p.sysid, host, p.port)


def auto_peers(
    slots: list[int], own_slot: int, own_sysid: int, host: str = "127.0.0.1"
) -> dict[int, Peer]:
    """Slot j flies on sysid j + (own sysid − own slot) and listens on AUTO_BASE_PORT + sysid."""
    off = own_sysid - own_slot
    return {j: Peer(j, j + off, host, AUTO_BASE_PORT + j + off) for j in slots}


@dataclass
class _Entry:
    pkt: NeighbourPacket
    recv: float  # monotonic s


@dataclass
class NeighbourTable:
    """The neighbours of one drone (graph row): slots, weights, the latest packets."""

    slots: list[int]  # neighbour slots (1..N), padding removed
    weights: F64  # (K,) a_ij for those slots
    pin: float
    dead_reckon_s: float = 0.2
    drop_s: float = 1.0
    entries: dict[int, _Entry] = field(default_factory=dict)
    rejected: Counter[str] = field(default_factory=Counter)
    stale: int = 0

    def __post_init__(self) -> None:
        self._by_sysid: dict[int, int] = {}
        self._weights = [float(x) for x in self.weights]

    def bind_sysids(self, peers: dict[int, Peer]) -> None:
        self._by_sysid = {p.sysid: p.slot for p in peers.values() if p.slot in self.slots}

    def is_neighbour(self, sysid: int) -> bool:
        return sysid in self._by_sysid

    def update(self, pkt: NeighbourPacket, now: float) -> bool:
        slot = self._by_sysid.get(pkt.sysid)
        if slot is None:
            self.rejected["not a neighbour"] += 1
            return False
        old = self.entries.get(slot)
        if old is not None and pkt.t <= old.pkt.t:
            self.stale += 1  # out of order: keep the newer state
            return False
        self.entries[slot] = _Entry(pkt, now)
        return True

    def alive(self, now: float) -> list[bool]:
        return [
            (e := self.entries.get(s)) is not None and now - e.recv < self.drop_s
            for s in self.slots
        ]

    def inputs(
        self,
        ref: Reference,
        now: float,
        rows: Sequence[int] | None = None,
        at: float | None = None,
    ) -> NeighbourInputs:
        """(1, K) neighbour inputs; dropped neighbours weigh 0.

        ``ref`` is the whole fleet's reference, or a subset of it: then ``rows[i]``
        is the row of ``slots[i]`` in it. ``at`` (show time of ``ref``): each
        neighbour's state is carried along its velocity from its own packet time to
        ``at`` (at most ``dead_reckon_s``), so own and neighbour states compare at one
        instant; without it a packet counts as now until ``dead_reckon_s`` old.
        """
        n = len(self.slots)
        k = max(1, n)
        # Built as Python floats (a handful of neighbours), turned into arrays once.
        pv = [0.0] * (6 * k)
        w = [0.0] * k
        weights = self._weights
        dr = self.dead_reckon_s
        for i, s in enumerate(self.slots):
            e = self.entries.get(s)
            if e is None:
                continue
            age = now - e.recv
            if age >= self.drop_s:
                continue
            pkt = e.pkt
            (px, py, pz), (vx, vy, vz) = pkt.pos, pkt.vel
            lead = 0.0
            if at is not None:
                lead = min(max(at - pkt.t, 0.0), dr)
                lead = lead if age <= dr else max(lead, age)
            elif age > dr:
                lead = age
            if lead:
                px, py, pz = px + vx * lead, py + vy * lead, pz + vz * lead
            pv[6 * i : 6 * i + 6] = (px, py, pz, vx, vy, vz)
            w[i] = weights[i]
        both = np.array(pv).reshape(1, k, 2, 3)
        rp = np.zeros((1, k, 3))
        rv = np.zeros((1, k, 3))
        if n:
            idx = [s - 1 for s in self.slots] if rows is None else rows
            if isinstance(idx, range) and idx.step == 1:
                sel: slice | list[int] = slice(idx.start, idx.stop)
            else:
                sel = list(idx)
            rp[0, :n] = ref.pos[sel]
            rv[0, :n] = ref.vel[sel]
        return NeighbourInputs(
            pos=both[:, :, 0],
            vel=both[:, :, 1],
            ref_pos=rp,
            ref_vel=rv,
            weight=np.array(w).reshape(1, k),
            pin=np.array([self.pin]),
        )


class NeighbourLink:
    """The UDP endpoint: send our state to the peers, feed the table with what arrives.

    Bound to a run (:meth:`bind_run`, the show's start UTC) it sends that start in every
    packet and refuses packets of another run; unbound (before a start) it takes any.
    """

    def __init__(
        self,
        table: NeighbourTable,
        key: bytes,
        show_id: int,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self.table = table
        self.key = key
        self.show_id = show_id
        self.window = ReplayWindow(64)
        self._newest_t: dict[int, float] = {}  # per sender sysid: newest show time accepted
        self.start_utc: float | None = None  # the run's start [UTC s]; None: not bound
        # Per neighbour sysid: (monotonic arrival [s], sequence) of its fresh packets
        # over the last QUALITY_WINDOW_S, for link_quality().
        self._heard: dict[int, deque[tuple[float, int]]] = {}
        self.peers: dict[int, Peer] = {}
        self._mono = monotonic
        self._tr: UdpSocket | None = None
        # What a received datagram goes to (a test or fault injector may wrap it).
        self.handler: Callable[[bytes], None] = self.on_datagram
        self.seq = 0
        self.sent = 0
        self.accepted = 0
        self.paused = False  # tests: a "killed" agent stops sending
        self._dests: list[tuple[str, int]] = []  # the neighbours' addresses, slot order

    async def open(self, host: str, port: int) -> None:
        self._tr = UdpSocket.bind(host, port, self._received)

    def adopt(self, other: NeighbourLink) -> None:
        """Take over ``other``'s bound socket (its port stays the one peers know)."""
        self.close()
        self._tr, other._tr = other._tr, None
        if self._tr is not None:
            self._tr.on_data = self._received

    def _received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.handler(data)

    @property
    def port(self) -> int:
        assert self._tr is not None
        return int(self._tr.get_extra_info("sockname")[1])

    def close(self) -> None:
        if self._tr is not None:
            self._tr.close()
            self._tr = None

    def bind_run(self, start_utc: float) -> None:
        """Exchange packets of the run that starts at ``start_utc`` (UTC [s]) only. What
        was taken before (another run's windows, show times) is forgotten."""
        if self.start_utc == start_utc:
            return
        self.start_utc = start_utc
        self.window = ReplayWindow(self.window.size)
        self._newest_t.clear()
        self._heard.clear()
        self.table.entries.clear()  # states of another run's show time

    def link_quality(self, now: float, window_s: float = QUALITY_WINDOW_S) -> float | None:
        """The fraction (0..1) of the packets the neighbours sent this drone over the last
        ``window_s`` [s] that arrived, counted from each sender's sequence numbers (so
        whatever rate it sends at); a neighbour heard in this run but silent for the
        table's ``drop_s`` counts 0. The mean over the neighbours heard; None before any
        (on the ground, a show without neighbours)."""
        if not self._heard:
            return None
        total = 0.0
        for q in self._heard.values():
            while q and q[0][0] < now - window_s:
                q.popleft()
            if not q or now - q[-1][0] >= self.table.drop_s:
                continue  # silent: nothing of what it sent arrived
            seqs = [k for _, k in q]
            total += min(1.0, len(q) / (max(seqs) - min(seqs) + 1))
        return total / len(self._heard)

    def on_datagram(self, data: bytes) -> None:
        r = decode(data, self.key, self.show_id, self.start_utc)
        if isinstance(r, Rejected):
            self.table.rejected[r.value] += 1
            return
        newest = self._newest_t.get(r.sysid)
        # Older than this sender's newest by more than a network reordering: a replay,
        # whatever its sequence (so replays cannot move the window either).
        stale = newest is not None and r.t < newest - REORDER_S
        if stale or not self.window.check(r.sysid, r.seq):
            # Authentic, behind the window, but newer than anything this sender sent: its
            # agent restarted (sequence from 1 again); take it and start its window anew.
            if stale or newest is None or r.t <= newest:
                self.table.rejected[Rejected.REPLAY.value] += 1
                return
            log.info("neighbour %d restarted its sequence (%d): window reset", r.sysid, r.seq)
            self.window.forget(r.sysid)
            self.window.check(r.sysid, r.seq)
        if newest is None or r.t > newest:
            self._newest_t[r.sysid] = r.t
        now = self._mono()
        if self.table.is_neighbour(r.sysid):
            q = self._heard.get(r.sysid)
            if q is None:
                q = self._heard[r.sysid] = deque()
            elif q and r.seq < q[-1][1] - self.window.size:
                q.clear()  # its agent restarted (sequence from 1): count from here
            q.append((now, r.seq))
        if self.table.update(r, now):
            self.accepted += 1

    def set_peers(self, peers: dict[int, Peer]) -> None:
        self.peers = peers
        self.table.bind_sysids(peers)
        self._dests = [
            (p.host, p.port) for s in self.table.slots if (p := peers.get(s)) is not None
        ]

    def send(self, pkt_fields: NeighbourPacket) -> None:
        """Our state to every neighbour (``show_id`` and ``seq`` are the link's)."""
        p = pkt_fields
        self.send_state(p.sysid, p.t, p.pos, p.vel, p.flags)

    def send_state(
        self,
        sysid: int,
        t: float,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        flags: int,
    ) -> None:
        """:meth:`send` without building a packet object first (the control loop's)."""
        if self._tr is None or self.paused:
            return
        self.seq += 1
        buf = encode_state(
            sysid, self.show_id, self.seq, t, pos, vel, flags, self.key, self.start_utc or 0.0
        )
        sendto = self._tr.sendto
        for dest in self._dests:
            sendto(buf, dest)
        self.sent += len(self._dests)
