"""Bad input through the API: 422 with findings naming fields, 413, 401; nothing stored."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable
from typing import Any
from urllib.parse import unquote

import httpx
import pytest

from shared.show.generate import generate
from tests.timing import slow

pytestmark = [pytest.mark.broker, pytest.mark.timeout(60)]


def show(n: int = 3) -> dict[str, Any]:
    return generate("grid", n)


async def test_bad_uploads_rejected_and_not_stored(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    missing = show()
    del missing["duration"]
    wrong_count = show()
    wrong_count["drones"] = 5
    neg = show()
    neg["duration"] = -3
    cases: list[tuple[bytes, str]] = [
        (b"{not json", "upload.json"),
        (json.dumps(missing).encode(), "duration"),
        (json.dumps(wrong_count).encode(), "offsets"),
        (json.dumps(neg).encode(), "duration"),
        (b"[1, 2]", ""),
        ("ü".encode("latin-1"), ""),
    ]
    async with make_gcs(any_broker.port, max_upload_bytes=200_000) as client:
        for body, field in cases:
            r = await client.post("/shows", content=body)
            assert r.status_code == 422, (body[:40], r.text)
            findings = r.json()["detail"]["findings"]
            assert findings
            assert all({"rule", "drones", "t", "value", "limit"} <= set(f) for f in findings)
            text = json.dumps(findings)
            assert field in text, (field, text)
        r = await client.post("/shows", content=b"x" * 200_001)
        assert r.status_code == 413
        files = {"file": ("big.json", b"x" * 300_000, "application/json")}
        assert (await client.post("/shows", files=files)).status_code == 413
        assert (await client.get("/shows")).json() == []
        # multipart upload of a good file works
        good = json.dumps(show()).encode()
        r = await client.post("/shows", files={"file": ("grid.json", good, "application/json")})
        assert r.status_code == 201, r.text
        assert r.json()["filename"] == "grid.json"
        sid = r.json()["id"]
        assert (await client.get(f"/shows/{sid}/file")).content == good
        prev = (await client.get(f"/shows/{sid}/preview", params={"frames": 5})).json()
        assert len(prev["t"]) == 5
        assert len(prev["pos"][0]) == 3
        assert len(prev["colors"][0][0]) == 3
        # bad requests on a stored show
        r = await client.post(f"/shows/{sid}/load", json={"assignment": {"1": 5, "2": 5}})
        assert r.status_code == 422
        assert "assignment" in r.text
        r = await client.post(f"/shows/{sid}/load")  # automatic, but no vehicles
        assert r.status_code == 409
        assert (await client.post(f"/shows/{sid}/start", json={"in_s": 5})).status_code == 409
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 5, "at": "2030-01-01T00:00Z"})
        assert r.status_code == 422
        assert (await client.get("/shows/nope")).status_code == 404
        assert (await client.delete(f"/shows/{sid}")).status_code == 204
        assert (await client.get("/shows")).json() == []


async def test_unauthorised_refused(any_broker: Any, make_gcs: Callable[..., Any]) -> None:
    async with make_gcs(any_broker.port) as client:
        sid = (await client.post("/shows", content=json.dumps(show()).encode())).json()["id"]
        for headers in (
            {"Authorization": ""},
            {"Authorization": "Bearer wrong"},
            {"Authorization": "Basic x"},
        ):
            for method, path in [
                ("GET", "/shows"),
                ("GET", f"/shows/{sid}"),
                ("GET", "/fleet"),
                ("POST", "/shows"),
                ("DELETE", f"/shows/{sid}"),
                ("POST", f"/shows/{sid}/load"),
                ("POST", "/fleet/abort"),
                ("POST", "/fleet/3/land"),
            ]:
                r = await client.request(method, path, headers=headers, content=b"{}")
                assert r.status_code == 401, (method, path, headers)
                assert r.headers["www-authenticate"] == "Bearer"
        assert len((await client.get("/shows")).json()) == 1
        assert (
            "access-control-allow-origin"
            not in (
                await client.options(
                    "/shows", headers={"Origin": "http://x", "Access-Control-Request-Method": "GET"}
                )
            ).headers
        )


async def test_open_reads(any_broker: Any, make_gcs: Callable[..., Any]) -> None:
    async with make_gcs(any_broker.port, open_reads=True) as client:
        anon = {"Authorization": ""}
        assert (await client.get("/shows", headers=anon)).status_code == 200
        assert (await client.get("/fleet", headers=anon)).status_code == 200
        assert (await client.post("/fleet/hold", headers=anon)).status_code == 401
        assert isinstance(client, httpx.AsyncClient)


async def test_show_file_with_any_upload_name(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """The file comes back under a name outside Latin-1 (was a 500): an ASCII ``filename``
    and the whole name as RFC 5987 ``filename*``; CR/LF and quotes never reach the header."""
    data = json.dumps(show()).encode()
    async with make_gcs(any_broker.port) as client:
        r = await client.post("/shows", files={"file": ("шоу.json", data, "application/json")})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        r = await client.get(f"/shows/{sid}/file")
        assert r.status_code == 200
        assert r.content == data
        cd = r.headers["content-disposition"]
        assert f'filename="{sid}-___.json"' in cd
        assert unquote(cd.split("filename*=UTF-8''")[1]) == f"{sid}-шоу.json"

        r = await client.post("/shows", params={"filename": 'a"b\r\nc\\✈.json'}, content=data)
        sid = r.json()["id"]
        r = await client.get(f"/shows/{sid}/file")
        assert r.status_code == 200
        cd = r.headers["content-disposition"]
        assert "\r" not in cd
        assert "\n" not in cd
        assert cd.count('"') == 2
        assert f'filename="{sid}-abc_.json"' in cd
        assert unquote(cd.split("filename*=UTF-8''")[1]) == f"{sid}-abc✈.json"


async def test_load_racing_delete_is_one_or_the_other(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """A load and a delete of one show at once: either the load wins (the delete is 409)
    or the delete does (the load is 404); never a 500, never a plan on a deleted show."""
    data = json.dumps(show()).encode()
    async with make_gcs(any_broker.port, ack_timeout_s=0.3, retry_s=0.1) as client:
        for load_first in (True, False, True, False):
            sid = (await client.post("/shows", content=data)).json()["id"]
            load = client.post(f"/shows/{sid}/load", json={"assignment": {"1": 5, "2": 6, "3": 7}})
            delete = client.delete(f"/shows/{sid}")
            calls = (load, delete) if load_first else (delete, load)
            codes = {r.request.method: r.status_code for r in await asyncio.gather(*calls)}
            shows = {s["id"]: s for s in (await client.get("/shows")).json()}
            if codes["DELETE"] == 204:
                assert codes["POST"] == 404
                assert sid not in shows
            else:
                assert codes == {"POST": 200, "DELETE": 409}
                assert shows[sid]["loaded"]


async def test_non_finite_numbers_in_a_body_are_422(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """``1e400`` and ``NaN`` (Python's JSON reader takes both) in a load or start body: a
    422 naming the field, as for any bad value. FastAPI's own handler echoed the input
    back and could not encode it: a 500, with the traceback in the GCS's log."""
    async with make_gcs(any_broker.port, ack_timeout_s=0.3, retry_s=0.1) as client:
        sid = (await client.post("/shows", content=json.dumps(show()).encode())).json()["id"]
        cases = [
            (f"/shows/{sid}/load", b'{"assignment": {"1": 1e400, "2": 2, "3": 3}}', "1"),
            (f"/shows/{sid}/load", b'{"assignment": {"1": NaN, "2": 2, "3": 3}}', "1"),
            (f"/shows/{sid}/start", b'{"in_s": NaN}', "in_s"),
            (f"/shows/{sid}/start", b'{"in_s": 1e400}', "in_s"),
            (f"/shows/{sid}/start", b'{"in_s": -Infinity}', "in_s"),
        ]
        for path, body, field in cases:
            r = await client.post(path, content=body, headers={"content-type": "application/json"})
            assert r.status_code == 422, (body, r.status_code, r.text)
            errors = r.json()["detail"]
            assert any(e["loc"][-1] == field for e in errors), (body, errors)
            assert all(isinstance(e["input"], str | dict | int) for e in errors), errors
        assert (await client.get("/dashboard/plan")).json()["show_id"] is None


async def test_malformed_multipart_is_422_with_findings(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """A multipart body that does not parse (no boundary, garbage) or has no ``file``
    part: 422 with a finding like every other unreadable upload (was starlette's bare
    400 ``Invalid multipart data.``), and nothing stored."""
    async with make_gcs(any_broker.port) as client:
        for ctype, body, text in [
            ("multipart/form-data", b"garbage", "boundary"),
            ("multipart/form-data; boundary=xyz", b"garbage", "multipart"),
            (
                "multipart/form-data; boundary=xyz",
                b'--xyz\r\nContent-Disposition: form-data; name="other"\r\n\r\n1\r\n--xyz--\r\n',
                "'file'",
            ),
        ]:
            r = await client.post("/shows", content=body, headers={"content-type": ctype})
            assert r.status_code == 422, (ctype, body, r.status_code, r.text)
            findings = r.json()["detail"]["findings"]
            assert findings
            assert findings[0]["rule"] == "structure.unreadable"
            assert text in findings[0]["message"], findings
        assert (await client.get("/shows")).json() == []


async def test_start_of_an_unknown_show_is_404(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """Unknown ids are 404 on every route: a start of one was 409 "not loaded"."""
    async with make_gcs(any_broker.port, ack_timeout_s=0.3, retry_s=0.1) as client:
        r = await client.post("/shows/nope/start", json={"in_s": 20})
        assert r.status_code == 404, r.text
        sid = (await client.post("/shows", content=json.dumps(show()).encode())).json()["id"]
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 20})
        assert r.status_code == 409, r.text  # known, but not loaded
        assert "not loaded" in r.text


async def test_stalled_upload_is_refused_not_held(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """A body that stops arriving (the client's link dropped mid-upload) gets a 408 once
    ``upload_idle_s`` passes with no data; it used to hold the request for ever."""
    stall = asyncio.Event()

    async def body() -> Any:
        yield b'{"format": "skyform-show/1", '
        await stall.wait()  # never set: the rest never comes

    async with make_gcs(any_broker.port, upload_idle_s=0.5) as client:
        async with asyncio.timeout(slow(10)):
            r = await client.post("/shows", content=body())
        assert r.status_code == 408, r.text
        assert "stalled" in r.json()["detail"]
        assert (await client.get("/shows")).json() == []


def _strict_json(text: str) -> Any:
    def refuse(name: str) -> Any:
        raise AssertionError(f"not standard JSON: {name}")

    return json.loads(text, parse_constant=refuse)


async def test_out_of_range_and_mistyped_coordinates_are_422_naming_the_field(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """A coordinate of 1e200 overflowed the kinematics to inf and the 422 could not be
    encoded: a 500. Strings and booleans as coordinates were admitted."""
    cases: list[tuple[Any, str]] = [
        ([1e200, 0, 15], "coordinate out of range"),
        (["1", "2", "15"], "Input should be a valid number"),
        ([True, False, 15], "Input should be a valid number"),
    ]
    async with make_gcs(any_broker.port) as client:
        for pos, text in cases:
            doc = show()
            doc["leader"]["keyframes"][-1]["pos"] = pos
            r = await client.post("/shows", content=json.dumps(doc).encode())
            assert r.status_code == 422, (pos, r.status_code, r.text)
            findings = _strict_json(r.text)["detail"]["findings"]
            where = f"leader.keyframes[{len(doc['leader']['keyframes']) - 1}].pos[0]"
            assert any(f["field"] == where and text in f["message"] for f in findings), findings
        assert (await client.get("/shows")).json() == []


async def test_a_rejection_with_a_non_finite_number_is_still_a_422(tmp_path: Any) -> None:
    """Belt and braces: the findings handler writes inf and NaN as strings, as the request
    validation handler does, instead of failing to encode them (a 500)."""
    from starlette.requests import Request

    from gcs.app import create_app
    from gcs.service import Rejected
    from tests.gcs.conftest import settings_for

    app = create_app(settings_for(1, tmp_path / "gcs.sqlite"))
    handler = app.exception_handlers[Rejected]
    bad = Rejected("show rejected", [{"rule": "r", "value": float("inf"), "t": float("nan")}])
    resp = await handler(Request({"type": "http", "method": "POST", "headers": []}), bad)
    assert resp.status_code == 422
    assert _strict_json(bytes(resp.body))["detail"]["findings"] == [
        {"rule": "r", "value": "inf", "t": "nan"}
    ]


async def test_telemetry_out_of_range_is_not_served_nor_assigned(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """Vehicles reporting pos ±1e308 and battery 1e308 were served by /fleet, and the
    automatic load answered scipy's "cost matrix is infeasible"."""
    import aiomqtt

    from shared.fleet_protocol import Telemetry, Topics

    bad = [
        Telemetry(sysid=1, t=1.0, pos=(1e308, 1e308, 0.0), battery=0.9),
        Telemetry(sysid=2, t=1.0, pos=(-1e308, 1e308, 0.0), battery=0.9),
        Telemetry(sysid=3, t=1.0, pos=(0.0, 3.0, 0.0), battery=1e308),
    ]
    good = Telemetry(sysid=4, t=1.0, pos=(0.0, 0.0, 0.0), battery=0.9)
    async with make_gcs(any_broker.port) as client:
        sid = (await client.post("/shows", content=json.dumps(show()).encode())).json()["id"]
        async with aiomqtt.Client("127.0.0.1", any_broker.port) as c:
            for tel in [*bad, good]:  # one connection: the broker keeps their order
                await c.publish(Topics.vehicle(tel.sysid, "telemetry"), tel.encode(), 1)
            for _ in range(200):  # until the good one, published last, is in
                fleet = (await client.get("/fleet")).json()
                if fleet:
                    break
                await asyncio.sleep(0.05)
        assert [v["sysid"] for v in fleet] == [4]
        r = await client.post(f"/shows/{sid}/load")
        assert r.status_code == 409, r.text
        msg = r.json()["detail"]["message"]
        assert msg == "3 slots but only 1 vehicles report a position", msg


async def test_wrong_methods_deep_bodies_and_huge_counts_are_clear(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """GET /fleet/land was a 422 about a system id, a body nested 50 000 deep a bare 400,
    and ``drones`` over its limit was reported as an out-of-range coordinate."""
    deep = "[" * 50_000 + "]" * 50_000
    huge = show()
    huge["drones"] = 10**30
    async with make_gcs(any_broker.port) as client:
        for kind in ("hold", "land", "rtl", "abort"):
            r = await client.get(f"/fleet/{kind}")
            assert r.status_code == 405, r.text
            assert r.headers["allow"] == "POST"
        assert (await client.get("/fleet/abc")).status_code == 404
        r = await client.options("/shows")  # Allow names every method on the path
        assert (r.status_code, r.headers["allow"]) == (405, "GET, POST")
        for path in ("/shows/x/start", "/shows/x/load"):
            r = await client.post(path, content=deep, headers={"content-type": "application/json"})
            assert r.status_code == 422, r.text
            assert r.json()["detail"][0]["msg"] == "JSON body nested too deep to read"
        r = await client.post("/shows", content=json.dumps(huge))
        assert r.status_code == 422, r.text
        (f,) = r.json()["detail"]["findings"]
        assert f["field"] == "drones"
        assert "less than or equal to 100000" in f["message"]
        assert "coordinate" not in f["message"]
        spec = (await client.get("/openapi.json")).json()["paths"]
        assert {"401", "404", "409", "422"} <= set(
            spec["/api/v1/shows/{show_id}/start"]["post"]["responses"]
        )
        assert {"404", "409"} <= set(spec["/api/v1/shows/{show_id}"]["delete"]["responses"])
        assert "404" in spec["/api/v1/fleet/{sysid}/land"]["post"]["responses"]
