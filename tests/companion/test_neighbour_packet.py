"""Known-answer and property tests of the neighbour packet codec and the replay window."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from shared.neighbour_packet import (
    PACKET_SIZE,
    NeighbourPacket,
    Rejected,
    ReplayWindow,
    StateFlags,
    decode,
    encode,
)

KEY = b"k" * 32
PKT = NeighbourPacket(
    3,
    0xDEADBEEF,
    7,
    1.5,
    (1.0, 2.0, 3.0),
    (0.5, -0.5, 0.25),
    StateFlags.AIRBORNE | StateFlags.IN_SHOW,
)
KNOWN = bytes.fromhex(
    "534b4e0103000600efbeadde07000000000000000000f83f0000803f00000040000040400000003f"
    "000000bf0000803e3f6134ce05b53303"
)


def test_known_answer() -> None:
    assert PACKET_SIZE == 56
    assert encode(PKT, KEY) == KNOWN
    assert decode(KNOWN, KEY, 0xDEADBEEF) == PKT


def test_forged_and_foreign_rejected() -> None:
    forged = bytearray(KNOWN)
    forged[26] ^= 1  # move the position
    assert decode(bytes(forged), KEY, 0xDEADBEEF) is Rejected.TAG
    assert decode(KNOWN, b"other key", 0xDEADBEEF) is Rejected.TAG
    assert decode(KNOWN, KEY, 1) is Rejected.SHOW
    assert decode(KNOWN[:-1], KEY, 0xDEADBEEF) is Rejected.SIZE
    assert decode(b"XYZ" + KNOWN[3:], KEY, 0xDEADBEEF) is Rejected.MAGIC
    nan = NeighbourPacket(3, 5, 1, float("nan"), (0, 0, 0), (0, 0, 0))
    assert decode(encode(nan, KEY), KEY, 5) is Rejected.VALUE


def test_replay_window() -> None:
    w = ReplayWindow(8)
    assert w.check(1, 10)
    assert not w.check(1, 10)  # replay
    assert w.check(1, 12)
    assert w.check(1, 11)  # late but inside the window, once
    assert not w.check(1, 11)
    assert not w.check(1, 4)  # older than the window
    assert w.check(2, 1)  # senders are independent
    assert w.check(1, 1000)
    assert not w.check(1, 12)


@given(st.binary(max_size=200))
def test_decode_random_bytes_never_raises(data: bytes) -> None:
    assert isinstance(decode(data, KEY, 0xDEADBEEF), Rejected)


@given(
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFFFFFF),
    st.integers(0, 0xFFFFFFFF),
    st.floats(-1e6, 1e6),
    st.tuples(*[st.floats(-1e4, 1e4, width=32)] * 3),
)
def test_round_trip(
    sysid: int, sid: int, seq: int, t: float, pos: tuple[float, float, float]
) -> None:
    p = NeighbourPacket(sysid, sid, seq, t, pos, pos, StateFlags.ARMED)
    assert decode(encode(p, KEY), KEY, sid) == p


@given(st.binary(min_size=PACKET_SIZE, max_size=PACKET_SIZE))
def test_random_full_size_packets_rejected(data: bytes) -> None:
    assert isinstance(decode(data, KEY, 0xDEADBEEF), Rejected)
