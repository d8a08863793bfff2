"""The fleet link with provisioned credentials, on both real brokers (the embedded amqtt
and Mosquitto running the provisioned configuration): who may connect, publish and read,
and an agent that takes only commands sealed for it, even from a broker administrator."""

from __future__ import annotations

import argparse
import asyncio
import functools
import json
import shutil
import subprocess
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import aiomqtt
import pytest

from companion.ground_link import Hold, Land, LoadShow, Rtl, StartAt
from companion.mqtt_link import MqttLink
from gcs.provision import load_fleet, write_fleet
from shared.broker_url import BrokerUrl, parse_mqtt
from shared.command_auth import Sealer, seal
from shared.credentials import FleetSecrets, VehicleCredentials, parse_vehicle
from shared.errors import ConfigError
from shared.fleet_protocol import Command, Topics
from tests.support.agents import agents_at_homes, running_agents
from tests.support.brokers import KINDS, MOSQUITTO, Embedded, Mosquitto, running
from tests.support.gcs import gcs_client, settings_for, wait_fleet
from tests.support.shows import grid_bytes
from tests.support.timing import slow

N = 4

pytestmark = [pytest.mark.network, pytest.mark.broker, pytest.mark.timeout(60)]

Fleet = tuple[Any, FleetSecrets, dict[int, VehicleCredentials]]


@pytest.fixture(params=KINDS)
async def fleet(request: pytest.FixtureRequest, tmp_path: Path) -> AsyncIterator[Fleet]:
    """Two provisioned vehicles and a broker that knows them."""
    d = tmp_path / "fleet"
    write_fleet(4, d)
    secrets = load_fleet(d)
    creds = {s: parse_vehicle((d / f"vehicle-{s}.json").read_text(), "v") for s in range(1, 5)}
    b: Embedded | Mosquitto = (
        Embedded(users=secrets.password_hashes())
        if request.param == "amqtt"
        else Mosquitto(tmp_path, fleet_dir=d)
    )
    async with running(b):
        yield b, secrets, creds


def _client(port: int, ident: str, user: str | None = None, pw: str | None = None) -> Any:
    return aiomqtt.Client("127.0.0.1", port, identifier=ident, username=user, password=pw)


async def _until(c: aiomqtt.Client, marker: str) -> list[str]:
    """What ``c`` receives up to and including the payload ``marker``."""
    got: list[str] = []
    async with asyncio.timeout(slow(10)):
        async for m in c.messages:
            got.append(f"{m.topic}={bytes(m.payload).decode()}")  # type: ignore[arg-type]
            if bytes(m.payload) == marker.encode():  # type: ignore[arg-type]
                return got
    return got


async def test_only_provisioned_logins_connect(fleet: Fleet) -> None:
    b, _, creds = fleet
    for user, pw in ((None, None), ("vehicle-1", creds[2].password), ("admin", "x" * 20)):
        with pytest.raises(aiomqtt.MqttCodeError):
            async with _client(b.port, "intruder", user, pw):
                pass
    async with _client(b.port, "v1", creds[1].username, creds[1].password):
        pass


async def test_a_vehicle_publishes_and_reads_only_its_own(fleet: Fleet) -> None:
    b, secrets, creds = fleet
    p = "skyform/v1"
    gcs = _client(b.port, "gcs-test", secrets.gcs.username, secrets.gcs.password)
    v1 = _client(b.port, "v1", creds[1].username, creds[1].password)
    v2 = _client(b.port, "v2", creds[2].username, creds[2].password)
    async with gcs, v1, v2:
        await gcs.subscribe(f"{p}/#", qos=1)
        for t in (f"{p}/vehicle/2/cmd", f"{p}/vehicle/+/cmd", f"{p}/vehicle/1/cmd"):
            await v1.subscribe(t, qos=1)  # refused filters are refused or deliver nothing
        await v2.subscribe(f"{p}/vehicle/2/cmd", qos=1)
        # vehicle 1: another's telemetry, a command, a show, the GCS's presence; then its own
        for t in (
            "vehicle/2/telemetry",
            "vehicle/1/cmd",
            "vehicle/2/cmd",
            "show/x",
            "gcs/presence",
        ):
            await v1.publish(f"{p}/{t}", b"forged", qos=1)
        await v1.publish(f"{p}/vehicle/1/telemetry", b"own", qos=1)
        assert await _until(gcs, "own") == [f"{p}/vehicle/1/telemetry=own"]
        await gcs.publish(f"{p}/vehicle/2/cmd", b"for-2", qos=1)
        await gcs.publish(f"{p}/vehicle/1/cmd", b"for-1", qos=1)
        assert await _until(v1, "for-1") == [f"{p}/vehicle/1/cmd=for-1"]
        assert await _until(v2, "for-2") == [f"{p}/vehicle/2/cmd=for-2"]


def _cmd(kind: str, n: int) -> bytes:
    now = time.time()
    return Command(id=f"{kind}-{n}", kind=kind, issued_utc=now, expires_utc=now + 30).encode()  # type: ignore[arg-type]


async def test_the_agent_takes_only_commands_sealed_for_it(fleet: Fleet) -> None:
    """Published straight into the broker with the GCS's own login: a plain command, one
    sealed with another vehicle's key, a replay and an expired one are refused."""
    b, secrets, creds = fleet
    topic = Topics.vehicle(1, "cmd")
    gcs = Sealer(secrets.keys())
    link = MqttLink(
        1, "127.0.0.1", b.port, username=creds[1].username, password=creds[1].password,
        key=creds[1].key_bytes,
    )  # fmt: skip
    async with link, _client(b.port, "admin", secrets.gcs.username, secrets.gcs.password) as adm:
        async with asyncio.timeout(slow(10)):
            while link._client is None:  # noqa: ASYNC110
                await asyncio.sleep(0.02)
        land = gcs.seal(1, topic, _cmd("land", 1), time.time(), 30.0)
        now = time.time()
        for payload in (
            _cmd("abort", 2),  # not sealed
            seal(creds[2].key_bytes, topic, _cmd("abort", 3), int(now * 1e6), now + 30),
            land,
            gcs.seal(1, topic, _cmd("hold", 4), time.time(), 30.0),
            land,  # captured and replayed after a newer one
            seal(creds[1].key_bytes, topic, _cmd("abort", 5), int(now * 1e6) + 10**9, now - 60),
            gcs.seal(1, topic, _cmd("rtl", 6), time.time(), 30.0),
        ):
            await adm.publish(topic, payload, qos=1)
        got = []
        async with asyncio.timeout(slow(10)):
            async for cmd in link.commands():
                got.append(cmd)
                if isinstance(cmd, Rtl):
                    break
    assert [type(c) for c in got] == [Land, Hold, Rtl]
    assert link.refused == {"not sealed": 1, "bad seal": 1, "replayed": 1, "expired": 1}
    assert json.loads(land)["sealed"] == 1


async def test_a_provisioned_gcs_seals_what_it_sends_and_wraps_the_neighbour_key(
    fleet: Fleet, tmp_path: Path
) -> None:
    """Upload, load, start and land through the real GCS app and agents' links, each with
    its own login; the retained assignments on the broker carry no neighbour key in clear."""
    b, secrets, creds = fleet
    data = grid_bytes(N)
    agents = agents_at_homes(data, first_sysid=1)
    for a in agents:
        a.creds = creds[a.sysid]
    url = BrokerUrl(
        port=b.port, embedded=False, username=secrets.gcs.username, password=secrets.gcs.password
    )
    settings = settings_for(b.port, tmp_path / "gcs.sqlite", mqtt=url, fleet=secrets)
    async with gcs_client(settings) as client, running_agents(agents, b.port):
        r = await client.post("/shows", content=data, headers={"content-type": "application/json"})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        await wait_fleet(client, N, lambda v: v["online"] and v["pos"] is not None)
        r = await client.post(f"/shows/{sid}/load")
        assert r.json()["delivery"]["complete"], r.text
        await wait_fleet(client, N, lambda v: v["state"] == "loaded" and v["show_id"] == sid)
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 30})
        assert r.json()["delivery"]["complete"], r.text
        r = await client.post("/fleet/land")
        assert r.json()["acked"] == [1, 2, 3, 4], r.text
        loads = [a.received[0] for a in agents]
        assert all(isinstance(c, LoadShow) for c in loads)
        clear = {c.neighbour_key for c in loads if isinstance(c, LoadShow)}
        assert len(clear) == 1  # one key, unwrapped alike by every vehicle
        assert [type(c) for c in agents[0].received] == [LoadShow, StartAt, Land]
        assert all(a.link is not None and a.link.refused == {} for a in agents)
        sniff = _client(b.port, "sniff", secrets.gcs.username, secrets.gcs.password)
        async with sniff:
            await sniff.subscribe(Topics.all_vehicles("assign"), qos=1)
            held = []
            async with asyncio.timeout(slow(10)):
                async for m in sniff.messages:
                    held.append(json.loads(bytes(m.payload)))  # type: ignore[arg-type]
                    if len(held) == N:
                        break
    (key,) = clear
    for env in held:
        assert env["sealed"] == 1
        a = json.loads(env["body"])
        assert a["key_wrapped"] is True
        assert bytes.fromhex(a["neighbour_key"]) != key


def _certificates(d: Path) -> tuple[Path, Path, Path]:
    """A CA and a server certificate for 127.0.0.1 it signed (openssl): ca, cert, key."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    run = functools.partial(
        subprocess.run, cwd=d, check=True, capture_output=True, timeout=slow(30)
    )
    run(["openssl", "req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.crt", "-days", "1",
         "-subj", "/CN=skyform test CA"])  # fmt: skip
    run(["openssl", "req", *ec, "-keyout", "server.key", "-out", "server.csr",
         "-subj", "/CN=127.0.0.1"])  # fmt: skip
    (d / "san.ext").write_text("subjectAltName=IP:127.0.0.1\n")
    run(["openssl", "x509", "-req", "-in", "server.csr", "-CA", "ca.crt", "-CAkey", "ca.key",
         "-CAcreateserial", "-out", "server.crt", "-days", "1", "-extfile", "san.ext"])  # fmt: skip
    return d / "ca.crt", d / "server.crt", d / "server.key"


async def _hold_arrives_over_tls(
    port: int, ca: Path, cred: VehicleCredentials, secrets: FleetSecrets, gcs: aiomqtt.Client
) -> None:
    """On the TLS listener at ``port``: a plain client with the vehicle's login gets
    nowhere; the vehicle's link (mqtts, the fleet's CA) receives the sealed hold the
    GCS's client ``gcs`` publishes."""
    plain = aiomqtt.Client(
        "127.0.0.1", port, identifier="plain", username=cred.username,
        password=cred.password, timeout=2,
    )  # fmt: skip
    with pytest.raises(aiomqtt.MqttError):
        async with plain:
            pass
    link = MqttLink(
        1, "127.0.0.1", port, username=cred.username, password=cred.password,
        tls=True, ca_file=str(ca), key=cred.key_bytes,
    )  # fmt: skip
    topic = Topics.vehicle(1, "cmd")
    async with link, gcs:
        async with asyncio.timeout(slow(10)):
            while link._client is None:  # noqa: ASYNC110
                await asyncio.sleep(0.02)
        payload = Sealer(secrets.keys()).seal(1, topic, _cmd("hold", 1), time.time(), 30.0)
        await gcs.publish(topic, payload, qos=1)
        async with asyncio.timeout(slow(10)):
            cmd = await anext(link.commands())
    assert isinstance(cmd, Hold)


@pytest.mark.skipif(MOSQUITTO is None or shutil.which("openssl") is None, reason="no mosquitto")
async def test_the_fleet_link_over_tls(tmp_path: Path) -> None:
    """Mosquitto's provisioned configuration with its TLS lines: the agent's link and the
    GCS's login over mqtts:// with the fleet's CA; a plain MQTT client gets nowhere."""
    d = tmp_path / "fleet"
    write_fleet(1, d)
    secrets = load_fleet(d)
    cred = parse_vehicle((d / "vehicle-1.json").read_text(), "v")
    ca, cert, key = _certificates(tmp_path)
    async with running(Mosquitto(tmp_path, fleet_dir=d, tls=(cert, key))) as b:
        url = parse_mqtt(f"mqtts://127.0.0.1:{b.port}?ca={ca}")
        assert (url.tls, url.ca_file) == (True, str(ca))
        adm = aiomqtt.Client(
            url.host, url.port, identifier="gcs-tls", username=secrets.gcs.username,
            password=secrets.gcs.password, tls_params=aiomqtt.TLSParameters(ca_certs=str(ca)),
        )  # fmt: skip
        await _hold_arrives_over_tls(b.port, ca, cred, secrets, adm)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="no openssl to make certificates")
async def test_the_embedded_broker_serves_the_fleet_over_tls(tmp_path: Path) -> None:
    """``skyform gcs --mqtt-host H --mqtt-tls CERT:KEY --fleet DIR``: the embedded broker's
    field listener speaks TLS (an agent reads its commands over mqtts:// with the fleet's
    CA, a plain client gets nowhere) while the GCS reaches it over a loopback port."""
    from gcs.broker import EmbeddedBroker, free_port
    from gcs.cli import register, settings_from_args

    d = tmp_path / "fleet"
    write_fleet(1, d)
    secrets = load_fleet(d)
    cred = parse_vehicle((d / "vehicle-1.json").read_text(), "v")
    ca, cert, key = _certificates(tmp_path)
    port = free_port("127.0.0.1")
    p = argparse.ArgumentParser()
    register(p.add_subparsers())
    args = p.parse_args(
        ["gcs", "--fleet", str(d), "--token", "t" * 12, "--mqtt-host", "127.0.0.1",
         "--mqtt-port", str(port), "--mqtt-tls", f"{cert}:{key}"]
    )  # fmt: skip
    s = settings_from_args(args)
    assert s.broker_listen == ("127.0.0.1", port, str(cert), str(key))
    assert s.mqtt.port != port  # the GCS's own loopback listener
    async with EmbeddedBroker(s.mqtt.host, s.mqtt.port, secrets.password_hashes(), s.broker_listen):
        gcs = aiomqtt.Client(
            s.mqtt.host, s.mqtt.port, identifier="gcs", username=secrets.gcs.username,
            password=secrets.gcs.password,
        )  # fmt: skip
        await _hold_arrives_over_tls(port, ca, cred, secrets, gcs)


def test_tls_options_are_for_the_embedded_broker_and_need_readable_files(tmp_path: Path) -> None:
    from gcs.cli import register, settings_from_args

    p = argparse.ArgumentParser()
    register(p.add_subparsers())
    base = ["gcs", "--insecure-fleet-link", "--token", "t" * 12]
    cases = [
        (["--mqtt", "mqtt://h:1883", "--mqtt-tls", "a:b"], "--mqtt-tls is for the embedded broker"),
        (["--mqtt-tls", "only-one"], "bad --mqtt-tls"),
        (["--mqtt-tls", f"{tmp_path}/no.crt:{tmp_path}/no.key"], "cannot read a TLS file"),
    ]
    for extra, expected in cases:
        with pytest.raises(ConfigError) as e:
            settings_from_args(p.parse_args([*base, *extra]))
        assert expected in str(e.value), extra
