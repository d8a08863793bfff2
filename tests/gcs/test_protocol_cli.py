"""Known-answer tests for the fleet protocol, settings parsing and the CLI's errors."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gcs.cli import register, settings_from_args
from gcs.settings import parse_mqtt
from shared.errors import ConfigError
from shared.fleet_protocol import QOS, Ack, Command, Topics, parse_vehicle_topic


def test_topics_and_payloads() -> None:
    assert Topics.vehicle(7, "cmd") == "skyform/v1/vehicle/7/cmd"
    assert Topics.show("ab12") == "skyform/v1/show/ab12"
    assert Topics.all_vehicles("telemetry") == "skyform/v1/vehicle/+/telemetry"
    assert parse_vehicle_topic("skyform/v1/vehicle/7/ack") == (7, "ack")
    assert parse_vehicle_topic("skyform/v2/vehicle/7/ack") is None
    assert parse_vehicle_topic("skyform/v1/vehicle/x/ack") is None
    assert Command(id="land-1.7", kind="land", at_utc=None).encode() == (
        b'{"v":1,"id":"land-1.7","kind":"land","show_id":null,"at_utc":null,'
        b'"issued_utc":null,"expires_utc":null}'
    )
    # a command from a GCS that predates the expiry fields decodes, and never expires
    old = Command.model_validate_json(b'{"v":1,"id":"land-1.7","kind":"land"}')
    assert old.expires_utc is None
    assert not old.expired(now_utc=1e12, clock_bound_s=0.0)
    c = Command(id="x", kind="abort", issued_utc=100.0, expires_utc=105.0)
    assert not c.expired(now_utc=106.0, clock_bound_s=2.0)
    assert c.expired(now_utc=107.5, clock_bound_s=2.0)
    assert Ack.model_validate_json(b'{"v":1,"id":"a","sysid":3}') == Ack(id="a", sysid=3)
    assert QOS["telemetry"] == 0
    assert QOS["cmd"] == QOS["ack"] == QOS["assign"] == 1


@given(st.text(max_size=60))
def test_topic_parser_total(topic: str) -> None:
    out = parse_vehicle_topic(topic)
    assert out is None or isinstance(out[0], int)


def test_parse_mqtt() -> None:
    u = parse_mqtt("mqtt://op:s%40cret@broker.local:1999")
    assert (u.host, u.port, u.username, u.password, u.embedded) == (
        "broker.local",
        1999,
        "op",
        "s@cret",
        False,
    )
    assert parse_mqtt("mqtts://h").port == 8883
    assert parse_mqtt("embedded", 2000).port == 2000
    for bad in ("http://x", "mqtt://", "mqtt://h:99999", "nonsense"):
        with pytest.raises(ConfigError):
            parse_mqtt(bad)


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    register(p.add_subparsers())
    return p.parse_args(["gcs", "--insecure-fleet-link", *argv])


def test_cli_settings(tmp_path: pytest.TempPathFactory) -> None:
    s = settings_from_args(_args("--token", "abcdefgh1", "--mqtt", "mqtt://h:1", "--open-reads"))
    assert s.token == "abcdefgh1"
    assert s.open_reads
    assert not s.mqtt.embedded
    with pytest.raises(ConfigError, match="token too short"):
        settings_from_args(_args("--token", "x"))
    with pytest.raises(ConfigError, match="token file"):
        settings_from_args(_args("--token-file", "/nonexistent/token"))
    with pytest.raises(ConfigError, match="cannot carry"):
        settings_from_args(_args("--token", "geheimnis-ü-2026"))
    with pytest.raises(ConfigError, match="cannot carry"):
        settings_from_args(_args("--token", "two words here"))
    bad = Path(str(tmp_path)) / "token"
    bad.write_bytes(b"\xff\xfe\x00s\x00e\x00c")  # UTF-16, as some editors save
    with pytest.raises(ConfigError, match="token file is not text"):
        settings_from_args(_args("--token-file", str(bad)))
    with pytest.raises(ConfigError, match="out of range"):
        settings_from_args(_args("--port", "0", "--token", "abcdefgh1"))
    short = Path(str(tmp_path)) / "short-token"
    short.write_text("abc1234\n")  # 7 characters: held to the rule --token is held to
    with pytest.raises(ConfigError, match=f"token too short at {short}"):
        settings_from_args(_args("--token-file", str(short)))
    short.write_text("abcd12345\n")
    assert settings_from_args(_args("--token-file", str(short))).token == "abcd12345"


def test_one_port_for_http_and_the_embedded_broker_is_refused_before_binding(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Was uvicorn's Errno 98 amid amqtt's start-up noise, exit 3."""
    import socket

    from skyform.cli import main

    with socket.socket() as s:  # a port free now (nothing is meant to bind it)
        s.bind(("127.0.0.1", 0))
        port = str(s.getsockname()[1])
    db = tmp_path / "gcs.sqlite"
    argv = ["gcs", "--insecure-fleet-link", "--port", port, "--mqtt-port", port, "--db", str(db)]
    argv += ["--mqtt", "embedded"]
    assert main([*argv, "--token", "abcdefgh1"]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [
        f"skyform gcs: error: port {port} is given twice at --port and --mqtt-port "
        "(the HTTP server and the embedded broker each need a port of their own)"
    ]
    assert not db.exists()  # refused before anything was opened or bound
    # an external broker on that port number is another host's business
    ext = settings_from_args(
        _args("--port", port, "--mqtt", f"mqtt://h:{port}", "--token", "x" * 8)
    )
    assert ext.mqtt.port == int(port)


def test_cli_refuses_what_it_cannot_serve_before_serving(
    tmp_path, capsys: pytest.CaptureFixture[str]
) -> None:
    import socket

    from skyform.cli import main

    not_a_db = tmp_path / "notes.sqlite"
    not_a_db.write_bytes(b"an operator's notes, not a database\n" * 10)
    before = not_a_db.read_bytes()
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        ok_db = ["--db", str(tmp_path / "ok.sqlite")]
        cases = [
            (["--port", str(port), *ok_db], "cannot listen at --host 127.0.0.1 --port"),
            (["--host", "192.0.2.1", *ok_db], "cannot listen"),  # TEST-NET: not ours to bind
            (["--db", str(not_a_db)], "file is not a database"),
            (["--db", str(tmp_path / "no" / "dir" / "x.sqlite")], "cannot open the GCS database"),
        ]
        for argv, expected in cases:
            assert main(["gcs", "--token", "abcdefgh1", "--insecure-fleet-link", *argv]) == 2
            err = capsys.readouterr().err
            assert expected in err
            assert "Traceback" not in err
    assert not_a_db.read_bytes() == before  # refused, and left as it was


def test_the_gcs_refuses_an_open_fleet_link_unless_told(
    tmp_path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Without provisioned credentials the broker takes anyone and commands go unsealed:
    anyone on the field network could command the fleet. The GCS says so and how to
    provision, before opening anything, unless the operator opts in for a bench."""
    from skyform.cli import main

    db = tmp_path / "gcs.sqlite"
    assert main(["gcs", "--token", "abcdefgh1", "--db", str(db)]) == 2
    err = capsys.readouterr().err
    assert "no provisioned fleet at --fleet" in err
    assert "skyform gcs provision" in err
    assert "Traceback" not in err
    assert not db.exists()
    s = settings_from_args(_args("--token", "abcdefgh1"))  # --insecure-fleet-link
    assert s.fleet is None
