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
START = 1765000000.25  # the run's start, UTC [s]
PKT = NeighbourPacket(
    3,
    0xDEADBEEF,
    7,
    1.5,
    (1.0, 2.0, 3.0),
    (0.5, -0.5, 0.25),
    StateFlags.AIRBORNE | StateFlags.IN_SHOW,
    START,
)
# Version 2: magic, version 2, sysid 3, flags 6, show id, seq 7, run start (float64
# 1765000000.25 = 000010d0f04cda41), show time 1.5, position, velocity, then the tag.
KNOWN = bytes.fromhex(
    "534b4e0203000600efbeadde07000000000010d0f04cda41000000000000f83f0000803f00000040"
    "000040400000003f000000bf0000803e78e2768b832f46e0"
)
# The same state without a run start, as version 1 sent it (56 bytes): refused.
KNOWN_V1 = bytes.fromhex(
    "534b4e0103000600efbeadde07000000000000000000f83f0000803f00000040000040400000003f"
    "000000bf0000803e3f6134ce05b53303"
)


def test_known_answer() -> None:
    assert PACKET_SIZE == 64
    assert encode(PKT, KEY) == KNOWN
    assert decode(KNOWN, KEY, 0xDEADBEEF) == PKT
    assert decode(KNOWN, KEY, 0xDEADBEEF, START) == PKT


def test_the_tag_covers_the_run_start() -> None:
    import hashlib
    import hmac
    import struct

    body = b"SKN\x02" + struct.pack(
        "<HHIIdd6f", 3, 6, 0xDEADBEEF, 7, START, 1.5, 1.0, 2.0, 3.0, 0.5, -0.5, 0.25
    )
    assert body + hmac.new(KEY, body, hashlib.sha256).digest()[:8] == KNOWN
    moved = bytearray(KNOWN)
    moved[16] ^= 1  # another run start under the old tag
    assert decode(bytes(moved), KEY, 0xDEADBEEF) is Rejected.TAG


def test_a_packet_of_another_run_is_refused() -> None:
    """The key and show id are the same each time a show is flown: only the run start
    tells a packet captured in an earlier run from this run's."""
    assert decode(KNOWN, KEY, 0xDEADBEEF, START + 0.9) == PKT  # one run, starts computed apart
    assert decode(KNOWN, KEY, 0xDEADBEEF, START + 1.5) is Rejected.RUN
    assert decode(KNOWN, KEY, 0xDEADBEEF, START - 600.0) is Rejected.RUN


def test_version_1_is_refused() -> None:
    assert decode(KNOWN_V1, KEY, 0xDEADBEEF) is Rejected.SIZE
    assert decode(KNOWN_V1 + bytes(8), KEY, 0xDEADBEEF) is Rejected.VERSION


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
    p = NeighbourPacket(sysid, sid, seq, t, pos, pos, StateFlags.ARMED, 1.7e9 + t)
    assert decode(encode(p, KEY), KEY, sid, 1.7e9 + t) == p


@given(st.binary(min_size=PACKET_SIZE, max_size=PACKET_SIZE))
def test_random_full_size_packets_rejected(data: bytes) -> None:
    assert isinstance(decode(data, KEY, 0xDEADBEEF), Rejected)
