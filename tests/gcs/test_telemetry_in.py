"""The batch telemetry subscriber: frame splitting, batch decode and its fallbacks, the
cached fleet body, and a live run against a broker."""

from __future__ import annotations

import asyncio
import json
from typing import Any

import aiomqtt
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gcs.api_fleet import refresh_fleet_json
from gcs.fleet import FleetRegistry
from gcs.settings import BrokerUrl
from gcs.telemetry_in import (
    READ_BYTES,
    TelemetryIn,
    connect_packet,
    parse_frames,
)
from shared.fleet_protocol import Telemetry, Topics
from tests.support.mqtt_frames import FakeTransport, publish
from tests.support.timing import slow


def tel(sysid: int, **kw: Any) -> bytes:
    return Telemetry.model_validate(
        {"sysid": sysid, "t": 1.0, "pos": (1.0, 2.0, 3.0), **kw}
    ).encode()


def subscriber() -> tuple[TelemetryIn, FleetRegistry, FakeTransport]:
    reg = FleetRegistry(now=lambda: 100.0)
    t = TelemetryIn(BrokerUrl(), reg, "gcs-tel")
    tr = FakeTransport()
    t.connection_made(tr)
    return t, reg, tr


def test_connect_packet_known_answer() -> None:
    assert connect_packet("c", 10, None, None) == b"\x10\x0d\x00\x04MQTT\x04\x02\x00\x0a\x00\x01c"
    p = connect_packet("c", 10, "u", "p")
    assert p[9] == 0xC2
    assert p.endswith(b"\x00\x01u\x00\x01p")


def test_frames_split_across_reads() -> None:
    big = b"x" * 300  # two-byte remaining length
    stream = publish("a/b", b"1") + publish("a/c", big) + b"\xd0\x00"
    for cut in range(len(stream) + 1):
        buf = bytearray(stream[:cut])
        got, used = parse_frames(buf)
        rest = bytearray(stream[used:])
        more, used2 = parse_frames(rest)
        assert used + used2 == len(stream)
        frames = got + more
        assert [f[0] for f in frames] == [3, 3, 13]
        assert frames[1][2].endswith(big)


@given(st.binary(max_size=64))
def test_frame_parser_never_crashes(data: bytes) -> None:
    try:
        _, used = parse_frames(bytearray(data))
    except ValueError:
        return
    assert 0 <= used <= len(data)


def test_batch_with_bad_and_spoofed_messages() -> None:
    t, reg, tr = subscriber()
    chunk = (
        publish(Topics.vehicle(1, "telemetry"), tel(1))
        + publish(Topics.vehicle(2, "telemetry"), b'{"v":1,"sysid":2,"t":"soon"}')  # bad
        + publish(Topics.vehicle(3, "telemetry"), tel(4))  # sysid does not match its topic
        + publish(Topics.vehicle(5, "telemetry"), tel(5, state="ready"), qos=1)
        + publish(Topics.vehicle(6, "ack"), tel(6))  # not telemetry: ignored
        + publish(Topics.vehicle(7, "telemetry"), b"")  # empty: ignored
    )
    t.data_received(chunk[:17])
    t.data_received(chunk[17:])
    assert reg.sysids() == [1, 5]
    assert t.bad_messages == 1
    assert reg.ingested == 2
    assert tr.written == [b"\x40\x02\x00\x07"]  # PUBACK for the QoS 1 frame
    v = reg.get(5)
    assert v is not None
    assert v.state == "ready"
    assert v.pos == (1.0, 2.0, 3.0)


def test_payloads_cannot_merge_into_one_array_element() -> None:
    # a payload that is two objects shifts the batch: the count check sends it one by one
    t, reg, _ = subscriber()
    two = tel(1)[:-1] + b"}," + tel(2)
    t.data_received(
        publish(Topics.vehicle(1, "telemetry"), two)
        + publish(Topics.vehicle(3, "telemetry"), tel(3))
    )
    assert reg.sysids() == [3]
    assert t.bad_messages == 1


def test_fleet_json_matches_views_and_is_cached() -> None:
    clock = [100.0]
    reg = FleetRegistry(now=lambda: clock[0], json_max_age_s=0.2)
    reg.telemetry_batch([Telemetry.model_validate_json(tel(s)) for s in (2, 1)])
    body = reg.fleet_json()
    assert json.loads(body) == [v.model_dump(mode="json") for v in reg.views()]
    reg.telemetry(Telemetry.model_validate({"sysid": 1, "t": 2.0, "state": "show"}))
    assert reg.fleet_json() is body  # same moment: the cached body
    clock[0] += 0.25
    assert json.loads(reg.fleet_json())[0]["state"] == "show"
    reg.telemetry(Telemetry.model_validate({"sysid": 9, "t": 2.0}))  # a new vehicle appears at once
    assert [v["sysid"] for v in json.loads(reg.fleet_json())] == [1, 2, 9]
    reg.presence(9, False)
    assert json.loads(reg.fleet_json())[2]["online"] is False


def test_socket_reads_are_bounded_and_frames_cross_them() -> None:
    # what the event loop does with a BufferedProtocol: fill get_buffer(), then buffer_updated()
    t, reg, _ = subscriber()
    stream = b"".join(publish(Topics.vehicle(s, "telemetry"), tel(s)) for s in range(1, 301))
    assert len(stream) > 3 * READ_BYTES
    pos = 0
    while pos < len(stream):
        buf = t.get_buffer(-1)
        assert len(buf) == READ_BYTES
        n = min(len(buf), len(stream) - pos, 1000 + pos % 7)  # reads cut frames anywhere
        buf[:n] = stream[pos : pos + n]
        t.buffer_updated(n)
        pos += n
    assert reg.sysids() == list(range(1, 301))
    assert reg.ingested == 300


def test_fleet_json_built_in_slices_is_the_same_body() -> None:
    clock = [100.0]
    reg = FleetRegistry(now=lambda: clock[0], json_max_age_s=0.2)
    reg.telemetry_batch([Telemetry.model_validate_json(tel(s)) for s in range(1, 251)])
    old = reg.fleet_json()
    reg.json_refresher = True
    clock[0] += 0.25
    steps = reg.rebuild_json_steps(chunk=100)
    next(steps)
    assert reg.fleet_json() is old  # a body half built is not served
    assert list(steps) == [None]  # 250 vehicles: three slices, two yields
    assert json.loads(reg.fleet_json()) == [v.model_dump(mode="json") for v in reg.views()]


def test_fleet_json_with_a_refresher_serves_the_body_until_three_ages() -> None:
    clock = [100.0]
    reg = FleetRegistry(now=lambda: clock[0], json_max_age_s=0.2)
    reg.telemetry_batch([Telemetry.model_validate_json(tel(s)) for s in (1, 2)])
    body = reg.fleet_json()
    reg.json_refresher = True
    clock[0] += 0.5
    assert reg.fleet_json() is body  # the refresher is due to rebuild it, not the reader
    assert reg.json_due_in(1.0) == 0.0
    reg.presence(2, False)
    assert json.loads(reg.fleet_json())[1]["online"] is False  # a change still shows at once
    clock[0] += 0.61
    assert reg.fleet_json() is not body
    assert reg.json_due_in(0.1) == 0.2  # read just now, built just now
    clock[0] += 0.5
    assert reg.json_due_in(0.1) is None  # nobody reading: the refresher idles


async def test_refresher_rebuilds_off_the_request_path() -> None:
    clock = [100.0]
    reg = FleetRegistry(now=lambda: clock[0], json_max_age_s=0.05)
    reg.telemetry_batch([Telemetry.model_validate_json(tel(s)) for s in (1, 2)])
    body = reg.fleet_json()
    task = asyncio.create_task(refresh_fleet_json(reg, chunk=1))
    try:
        await asyncio.sleep(0)
        assert reg.json_refresher
        clock[0] += 0.06
        reg.json_read_at = clock[0]
        for _ in range(100):
            await asyncio.sleep(0.01)
            if reg._json is not body:
                break
        assert reg._json is not body
        assert json.loads(reg._json)[0]["age_s"] == pytest.approx(0.06)
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    assert not reg.json_refresher


async def test_live_against_broker(broker: Any) -> None:
    reg = FleetRegistry(now=lambda: 0.0)
    t = TelemetryIn(BrokerUrl(host="127.0.0.1", port=broker.port), reg, "tel-test", keepalive=2)
    task = asyncio.create_task(t.run())
    try:
        await asyncio.wait_for(t.subscribed.wait(), slow(10))
        async with aiomqtt.Client("127.0.0.1", broker.port) as c:
            for s in range(1, 51):
                await c.publish(Topics.vehicle(s, "telemetry"), tel(s), 0)
            await c.publish(Topics.vehicle(60, "telemetry"), tel(60), 1)
            for _ in range(200):
                if len(reg.sysids()) == 51:
                    break
                await asyncio.sleep(0.02)
        assert reg.sysids() == [*range(1, 51), 60]
        await asyncio.sleep(2.5)  # past a keepalive: pings keep the session up
        assert t.subscribed.is_set()
        assert t.connects == 1
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


def test_status_out_of_its_documented_range_is_dropped_counted_and_logged(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A battery of 1e308 (documented 0..1) and a position of 1e308 m were taken and served
    by /fleet; the position then broke the automatic assignment."""
    t, reg, _ = subscriber()
    cases = {
        1: {"battery": 1e308},
        2: {"pos": (1e308, 1e308, 0.0)},
        3: {"link_quality": 1.5},
        4: {"geo": (47.0, 8.0, 1e308)},
        5: {"slot": 0},
        6: {"battery": -0.1},
    }
    chunk = b"".join(
        publish(Topics.vehicle(s, "telemetry"), tel(s, **kw)) for s, kw in cases.items()
    )
    good = publish(Topics.vehicle(9, "telemetry"), tel(9, battery=1.0, link_quality=0.0))
    with caplog.at_level("WARNING", logger="skyform.gcs.telemetry"):
        t.data_received(chunk + good)
        t.data_received(chunk)  # the same again: counted, not logged again
    assert reg.sysids() == [9]
    assert t.bad_messages == 2 * len(cases)
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == len(cases), lines
    assert "telemetry from sysid 1 dropped: battery 1e+308 not in 0..1" in lines
    assert any(line.startswith("telemetry from sysid 2 dropped: pos ") for line in lines)
    caplog.clear()
    with caplog.at_level("WARNING", logger="skyform.gcs.telemetry"):
        t.data_received(publish(Topics.vehicle(1, "telemetry"), tel(1, battery=0.5)))
        t.data_received(publish(Topics.vehicle(1, "telemetry"), tel(1, battery=2.0)))
    assert reg.get(1) is not None  # a good sample is taken, and a later bad one logged anew
    assert [r.getMessage() for r in caplog.records] == [
        "telemetry from sysid 1 dropped: battery 2 not in 0..1"
    ]


def test_out_of_range_reads_the_documented_ranges() -> None:
    ok = Telemetry(sysid=1, t=0.0, pos=(1e5, -1e5, 0.0), battery=0.0, link_quality=1.0, slot=1)
    assert ok.out_of_range() is None
    assert Telemetry(sysid=1, t=0.0, geo=(0.0, 0.0, -1e5)).out_of_range() is None
    assert Telemetry(sysid=1, t=0.0, pos=(0.0, 100_001.0, 0.0)).out_of_range() is not None
