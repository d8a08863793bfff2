"""`skyform agent` bad input: broker URLs (parsed by the same code as the GCS's) and show files."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from shared.broker_url import parse_mqtt
from shared.errors import ConfigError
from skyform.cli import main


@pytest.mark.parametrize("url", ["ftp://host:1", "mqtt://", "mqtt://h:99999", "embedded"])
def test_bad_broker_is_a_clean_error(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["agent", "--sysid", "1", "--fc", "udpout://127.0.0.1:9", "--mqtt", url])
    assert code == 2
    err = capsys.readouterr().err
    assert "--mqtt" in err
    assert "Traceback" not in err


def test_broker_url_parts() -> None:
    b = parse_mqtt("mqtts://op:s%40cret@gcs.local:8884")
    assert (b.host, b.port, b.username, b.password, b.tls, b.embedded) == (
        "gcs.local", 8884, "op", "s@cret", True, False,
    )  # fmt: skip
    assert parse_mqtt("mqtt://10.0.0.2").port == 1883
    with pytest.raises(ConfigError):
        parse_mqtt("http://x")


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"\xff\xfe\x00bad", "not UTF-8 text"),
        (b"{nope", "not valid JSON"),
        (b'{"format": "skyform-show/1"}', "drones: Field required"),
        (None, "cannot read the show"),  # a directory
    ],
)
def test_bad_standalone_show_is_a_clean_error(
    tmp_path, content: bytes | None, expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    show = tmp_path
    if content is not None:
        show = tmp_path / "show.json"
        show.write_bytes(content)
    fc = "udpout://127.0.0.1:9"
    code = main(["agent", "--sysid", "1", "--fc", fc, "--show", str(show), "--slot", "0"])
    assert code == 2
    err = capsys.readouterr().err
    assert expected in err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (["--slot", "0"], "bad --slot at 0 (the show has 1..10)"),
        (["--slot", "11"], "bad --slot at 11"),
        (["--slot", "1", "--log-dir", "/proc/no-such/dir"], "cannot write the log folder"),
        (["--slot", "1", "--max-clock-offset", "nan"], "bad --max-clock-offset"),
        (["--slot", "1", "--start-at", "2020-01-01T00:00:00Z"], "--start-at is in the past"),
        (["--slot", "1", "--home-tolerance", "-1"], "bad --home-tolerance"),
        (["--slot", "1", "--late-start", "-1"], "bad --late-start at -1.0 (seconds, 0..60)"),
        (["--slot", "1", "--late-start", "nan"], "bad --late-start"),
    ],
)
def test_bad_standalone_options_stop_before_flying(
    extra: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    fc = "udpout://127.0.0.1:9"
    code = main(["agent", "--sysid", "1", "--fc", fc, "--show", "shows/default.json", *extra])
    assert code == 2
    err = capsys.readouterr().err
    assert expected in err
    assert "Traceback" not in err


@pytest.mark.parametrize("which", ["bind", "udpin"])
def test_a_taken_port_is_a_clean_error(which: str, capsys: pytest.CaptureFixture[str]) -> None:
    """The neighbour port (--bind) or the autopilot port (--fc udpin://) held by another
    process: one message naming the option, exit 2, no traceback."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        fc, bind = "udpout://127.0.0.1:9", "127.0.0.1:0"
        if which == "bind":
            bind = f"127.0.0.1:{port}"
        else:
            fc = f"udpin://127.0.0.1:{port}"
        args = ["agent", "--sysid", "1", "--fc", fc, "--bind", bind]
        code = main([*args, "--show", "shows/default.json", "--slot", "1"])
    assert code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if which == "bind":
        assert f"cannot bind the neighbour socket at --bind 127.0.0.1:{port}" in err
    else:
        assert f"cannot open the flight-controller link at {fc}" in err


def test_an_fc_host_that_does_not_resolve_is_a_clean_error(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """It was handed to sendto on every datagram and dropped in silence there: the agent
    waited 15 s, refused its start for "no flight-controller link" and exited 1."""
    fc = "udpout://no-such-host.invalid:14540"
    args = ["agent", "--sysid", "1", "--fc", fc, "--bind", "127.0.0.1:0"]
    code = main([*args, "--show", "shows/default.json", "--slot", "1", "--start-at", "+60"])
    assert code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert f"cannot open the flight-controller link at {fc}" in err


async def test_an_fc_host_name_is_resolved_once() -> None:
    """A name in udpout:// is looked up when the link opens, not by each sendto (a
    blocking DNS query per setpoint in the control loop)."""
    from companion.autopilot import parse_fc_url
    from companion.pymavlink_fc import PymavlinkAutopilot

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fc:
        fc.bind(("127.0.0.1", 0))
        fc.settimeout(2.0)
        port = fc.getsockname()[1]
        async with PymavlinkAutopilot(parse_fc_url(f"udpout://localhost:{port}"), 1) as ap:
            assert ap._peer == ("127.0.0.1", port)
            ap.send_velocity((0.0, 0.0, 0.0), 0.0)
            data, _ = fc.recvfrom(512)
        assert data[0] == 0xFD  # a MAVLink 2 frame arrived


def test_peer_hosts_are_resolved_once_at_start_up(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A --peers host name was handed to sendto on every datagram (a blocking DNS query in
    the control loop) and, when it did not resolve, dropped there in silence."""
    from companion.neighbours import load_peers

    good = tmp_path / "peers.json"
    good.write_text(
        '{"peers": [{"slot": 1, "sysid": 1, "host": "localhost", "port": 15501},'
        ' {"slot": 2, "sysid": 2, "host": "127.0.0.2", "port": 15502}]}'
    )
    peers = load_peers(str(good))
    assert [(p.host, p.port) for p in peers.values()] == [
        ("127.0.0.1", 15501),
        ("127.0.0.2", 15502),
    ]
    bad = tmp_path / "bad.json"
    bad.write_text(
        '{"peers": [{"slot": 1, "sysid": 1, "host": "no-such-host.invalid", "port": 1}]}'
    )
    args = ["agent", "--sysid", "2", "--fc", "udpout://127.0.0.1:14540", "--peers", str(bad)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert f"peer host 'no-such-host.invalid' does not resolve at --peers {bad} slot 1" in err
    assert "Traceback" not in err


def test_late_start_reaches_the_agent() -> None:
    """--late-start sets how far into the show a drone may still leave the ground (it was
    fixed at 2 s: a fleet on slow GPS fixes needs more, a tight show less)."""
    from companion.cli import build
    from skyform.cli import build_parser

    base = ["agent", "--sysid", "1", "--fc", "udpout://127.0.0.1:9", "--bind", "127.0.0.1:0"]
    base += ["--mqtt", "mqtt://127.0.0.1:1883", "--insecure-fleet-link"]  # no show needed
    cfg, _ = build(build_parser().parse_args(base))
    assert cfg.late_start_s == 2.0
    cfg, _ = build(build_parser().parse_args([*base, "--late-start", "0.5"]))
    assert cfg.late_start_s == 0.5


def test_a_broker_url_names_its_ca_with_tls_only() -> None:
    assert parse_mqtt("mqtts://h:8883?ca=/etc/skyform/ca.crt").ca_file == "/etc/skyform/ca.crt"
    assert parse_mqtt("mqtts://h:8883").ca_file is None
    for bad in ("mqtt://h?ca=/x", "mqtts://h?ca=", "mqtts://h?cert=/x", "mqtts://h?ca=/a&ca=/b"):
        with pytest.raises(ConfigError, match="--mqtt"):
            parse_mqtt(bad)


def test_an_agent_refuses_an_unauthenticated_fleet_link_unless_told(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Under a GCS without --credentials anyone on the broker could command the drone."""
    argv = ["agent", "--sysid", "1", "--fc", "udpout://127.0.0.1:9", "--mqtt", "mqtt://h:1883"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "no credentials for the fleet link at --mqtt" in err
    assert "skyform gcs provision" in err
    assert "Traceback" not in err
