"""Sealed commands (shared.command_auth), the topic rules and password hashes
(shared.fleet_auth), and provisioning (shared.credentials): pure, known answers."""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from shared.command_auth import Opener, Sealer, SealError, seal, unwrap_key, wrap_key
from shared.credentials import parse_fleet, parse_vehicle, provision
from shared.errors import ConfigError
from shared.fleet_auth import hash_password, mosquitto_acl, permitted, verify_password
from tests.support.timing import slow

KEY = bytes(range(32))
T = "skyform/v1/vehicle/3/cmd"
NOW = 1_800_000_000.0
BODY = b'{"v":1,"id":"land-1.3","kind":"land"}'


def test_a_seal_is_hmac_sha256_over_topic_sequence_expiry_and_body() -> None:
    env = json.loads(seal(KEY, T, BODY, 7, NOW + 5.0))
    mac_key = hmac.new(KEY, b"skyform mac", hashlib.sha256).digest()
    msg = b"skyform-seal/1\0" + T.encode() + b"\0" + b"7\0" + b"%d\0" % ((NOW + 5) * 1000) + BODY
    assert env == {
        "sealed": 1,
        "seq": 7,
        "exp_ms": int((NOW + 5.0) * 1000),
        "body": BODY.decode(),
        "mac": hmac.new(mac_key, msg, hashlib.sha256).hexdigest(),
    }
    assert Opener(KEY).open(T, seal(KEY, T, BODY, 7, NOW + 5.0), NOW) == BODY


def _reason(op: Opener, topic: str, payload: bytes, now: float = NOW) -> str:
    with pytest.raises(SealError) as e:
        op.open(topic, payload, now)
    return e.value.reason


def test_forged_replayed_and_expired_are_refused() -> None:
    op = Opener(KEY, clock_bound_s=2.0)
    first = seal(KEY, T, BODY, 10, NOW + 5.0)
    later = seal(KEY, T, BODY, 11, NOW + 5.0)
    assert op.open(T, first, NOW) == BODY
    assert op.open(T, first, NOW) == BODY  # the same again: a duplicate, ack ids dedupe it
    assert op.open(T, later, NOW) == BODY
    assert _reason(op, T, first) == "replayed"
    assert _reason(op, T, BODY) == "not sealed"  # a plain command
    other = seal(bytes(32), T, BODY, 12, NOW + 5.0)  # another vehicle's key
    assert _reason(op, T, other) == "bad seal"
    env = json.loads(seal(KEY, T, BODY, 12, NOW + 5.0))
    env["body"] = env["body"].replace("land", "abort")
    assert _reason(op, T, json.dumps(env).encode()) == "bad seal"
    moved = seal(KEY, "skyform/v1/vehicle/4/cmd", BODY, 12, NOW + 5.0)  # for another topic
    assert _reason(op, T, moved) == "bad seal"
    late = seal(KEY, T, BODY, 13, NOW - 2.5)  # past its expiry plus the 2 s clock bound
    assert _reason(op, T, late) == "expired"
    assert op.open(T, seal(KEY, T, BODY, 14, NOW - 1.5), NOW) == BODY  # within the bound
    assert _reason(op, T, b'{"sealed":1,"seq":"1"}') == "malformed"
    # another topic has a sequence of its own (a retained assignment keeps its older one)
    assert Opener(KEY).open("x", seal(KEY, "x", BODY, 1, NOW + 1), NOW) == BODY


def test_the_gcs_sequence_rises_across_restarts() -> None:
    a = Sealer({3: KEY})
    s1 = json.loads(a.seal(3, T, BODY, NOW, 5.0))["seq"]
    s2 = json.loads(a.seal(3, T, BODY, NOW, 5.0))["seq"]  # same instant: still one more
    restarted = Sealer({3: KEY})
    s3 = json.loads(restarted.seal(3, T, BODY, NOW + 0.01, 5.0))["seq"]
    assert s1 < s2 < s3


def test_a_wrapped_neighbour_key_is_not_the_key() -> None:
    nk = os.urandom(32)
    w = wrap_key(KEY, "load-abc", nk)
    assert w != nk
    assert unwrap_key(KEY, "load-abc", w) == nk
    assert unwrap_key(KEY, "load-abd", w) != nk  # each assignment its own pad
    assert unwrap_key(bytes(32), "load-abc", w) != nk


def test_the_topic_rules() -> None:
    v, p = "vehicle-3", "skyform/v1"
    assert permitted(v, "publish", f"{p}/vehicle/3/telemetry")
    assert permitted(v, "publish", f"{p}/vehicle/3/ack")
    assert not permitted(v, "publish", f"{p}/vehicle/4/telemetry")
    assert not permitted(v, "publish", f"{p}/vehicle/3/cmd")
    assert not permitted(v, "publish", f"{p}/vehicle/3/assign")
    assert not permitted(v, "publish", f"{p}/show/abc")
    assert not permitted(v, "publish", f"{p}/gcs/presence")
    assert permitted(v, "subscribe", f"{p}/vehicle/3/cmd")
    assert permitted(v, "subscribe", f"{p}/show/abc")
    assert permitted(v, "subscribe", f"{p}/show/+")
    for wide in (f"{p}/vehicle/+/cmd", f"{p}/vehicle/4/cmd", f"{p}/#", "#", f"{p}/vehicle/3/#"):
        assert not permitted(v, "subscribe", wide), wide
    assert not permitted(v, "receive", f"{p}/vehicle/4/cmd")
    assert permitted("gcs", "publish", f"{p}/vehicle/4/cmd")
    assert permitted("gcs", "subscribe", f"{p}/vehicle/+/telemetry")
    assert not permitted("gcs", "publish", "elsewhere/x")
    for nobody in (None, "", "vehicle-0", "vehicle-03", "vehicle-256", "admin"):
        assert not permitted(nobody, "subscribe", f"{p}/show/abc"), nobody
    acl = mosquitto_acl(["gcs", "vehicle-3"])
    assert "user vehicle-3\ntopic write skyform/v1/vehicle/3/telemetry\n" in acl
    assert "topic read skyform/v1/vehicle/3/cmd\n" in acl


def test_password_hashes_are_mosquittos() -> None:
    # `mosquitto_passwd -b` of "secret", salt js3aDhKr3IZYD8kx, 101 iterations
    known = (
        "$7$101$js3aDhKr3IZYD8kx$s3d5cyTgyYnO1qDWAXIbN97vAe2GYsddmdQQaFJAmS89AYdknIm3OJlf"
        "lo+Q8VLL5divqb1ThrcIwQ2xKEqUcA=="
    )
    assert verify_password("secret", known)
    assert not verify_password("secreT", known)
    for bad in ("", "$6$x$y", "$7$x$y$z", "$7$101$!!$!!"):
        assert not verify_password("secret", bad)
    h = hash_password("pw", b"\x01" * 12)
    assert h.startswith("$7$1000$AQEBAQEBAQEBAQEB$")
    assert verify_password("pw", h)


def test_provisioned_files_hold_each_vehicle_its_own_only() -> None:
    files = provision(3, os.urandom)
    fleet = parse_fleet(files["gcs.json"], "gcs.json")
    v2 = parse_vehicle(files["vehicle-2.json"], "vehicle-2.json")
    assert (v2.sysid, v2.username) == (2, "vehicle-2")
    assert fleet.keys()[2] == v2.key_bytes
    for s in (1, 3):
        assert fleet.vehicles[s].key not in files["vehicle-2.json"]
    assert verify_password(v2.password, fleet.password_hashes()["vehicle-2"])
    assert v2.password not in files["gcs.json"]
    with pytest.raises(ConfigError, match=r"at vehicle-2.json: sysid"):
        parse_vehicle(files["vehicle-2.json"].replace('"sysid": 2', '"sysid": 0'), "vehicle-2.json")


def test_skyform_gcs_provision_writes_0600_files(tmp_path: Path) -> None:
    out = tmp_path / "fleet"
    env = dict(os.environ)
    cmd = [
        sys.executable,
        "-m",
        "skyform.cli",
        "gcs",
        "provision",
        "--vehicles",
        "2",
        "--out",
        str(out),
    ]
    proc = subprocess.run(
        cmd, env=env, capture_output=True, text=True, timeout=slow(60), check=False
    )
    assert proc.returncode == 0, proc.stderr
    names = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert names == [
        "gcs.json",
        "mosquitto/acl",
        "mosquitto/mosquitto.conf",
        "mosquitto/passwd",
        "vehicle-1.json",
        "vehicle-2.json",
    ]
    for n in names:
        assert stat.S_IMODE((out / n).stat().st_mode) == 0o600, n
    again = subprocess.run(
        cmd, env=env, capture_output=True, text=True, timeout=slow(60), check=False
    )
    assert again.returncode == 2
    assert "credentials already there" in again.stderr
    assert "Traceback" not in again.stderr


def test_the_agent_refuses_credentials_it_should_not_use(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gcs.provision import write_fleet
    from skyform.cli import main

    write_fleet(2, tmp_path / "f")
    v1 = tmp_path / "f" / "vehicle-1.json"
    base = ["agent", "--fc", "udpout://127.0.0.1:9", "--mqtt", "mqtt://127.0.0.1:1"]
    assert main([*base, "--sysid", "2", "--credentials", str(v1)]) == 2
    assert "credentials of another vehicle at " in capsys.readouterr().err
    v1.chmod(0o644)
    assert main([*base, "--sysid", "1", "--credentials", str(v1)]) == 2
    assert "credentials readable by others" in capsys.readouterr().err
    v1.chmod(0o600)
    v1.write_text("{}")
    assert main([*base, "--sysid", "1", "--credentials", str(v1)]) == 2
    err = capsys.readouterr().err
    assert "bad credentials file at " in err
    assert "Traceback" not in err


def test_skyform_gcs_fleet_takes_the_provisioned_login(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gcs.cli import settings_from_args
    from gcs.provision import write_fleet
    from skyform.cli import build_parser, main

    write_fleet(2, tmp_path / "f")
    args = build_parser().parse_args(["gcs", "--token", "t" * 12, "--fleet", str(tmp_path / "f")])
    s = settings_from_args(args)
    assert s.fleet is not None
    assert (s.mqtt.embedded, s.mqtt.username) == (True, "gcs")
    assert s.mqtt.password == s.fleet.gcs.password
    assert sorted(s.fleet.vehicles) == [1, 2]
    assert main(["gcs", "--fleet", str(tmp_path / "nothing")]) == 2
    assert "cannot read the fleet's credentials at " in capsys.readouterr().err
    assert main(["gcs", "provision", "--vehicles", "0", "--out", str(tmp_path / "g")]) == 2
    assert "0 vehicles at --vehicles (1..255)" in capsys.readouterr().err
