"""Show builders: skyform JSON shows, Skybrush ``.skyc`` archives and CSV ZIPs, each built
from the documented layouts.

Positions are in m in the show frame (x north or along the origin heading, y to its right,
z up) unless a builder says otherwise; times in s from the show's start.
"""

from __future__ import annotations

import base64
import io
import json
import math
import zipfile
from pathlib import Path
from typing import Any

from shared.show import Show, parse_show
from shared.show.generate import generate

__all__ = [
    "DEFAULT_HOMES",
    "DEFAULT_SHOW",
    "SHORT_5",
    "SHOW_RGB",
    "colliding_default",
    "grid",
    "grid_bytes",
    "hover",
    "hover_show",
    "light_program",
    "line_show",
    "make",
    "ring_of",
    "short_show",
    "skyc_bytes",
    "skyc_show",
    "varint",
    "zip_bytes",
]

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SHOW = ROOT / "shows" / "default.json"
SHORT_5 = ROOT / "tests" / "wire" / "short-5.json"
"""five drones: take-off, a loop, landing (16 s)"""

DEFAULT_HOMES = [(-2.5, -3.75), (-2.5, -1.25), (-2.5, 1.25), (-2.5, 3.75), (0.0, -3.75)]
DEFAULT_HOMES += [(0.0, -1.25), (0.0, 1.25), (0.0, 3.75), (2.5, -3.75), (2.5, -1.25)]
"""the default show's homes (x, y), slot 1 first"""

SHOW_RGB = (255, 80, 0)
"""every drone's LED colour in :func:`short_show`"""

# Light opcodes (documented Skybrush/ledctrl layout): op, byte args, varint ticks of 1/50 s.
SET_COLOR, FADE_TO_COLOR, SLEEP, LOOP_BEGIN, LOOP_END, END, JUMP = 4, 8, 2, 12, 13, 0, 0x12


def varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def light_program() -> bytes:
    head = [SET_COLOR, 255, 0, 0, *varint(100), FADE_TO_COLOR, 0, 0, 255, *varint(150)]
    loop = [LOOP_BEGIN, 2, SET_COLOR, 0, 255, 0, *varint(25), LOOP_END]
    return bytes([*head, *loop, JUMP, *varint(0), END])


def skyc_show(n: int = 4, spacing: float = 3.0) -> dict[str, Any]:
    """show.json: n drones take off (cubic Bézier), swing west on a quadratic, land home."""
    drones = []
    for i in range(n):
        x, y = 0.0, i * spacing  # NWU: y grows to the west
        pts = [
            [0.0, [x, y, 0.0], []],
            [8.0, [x, y, 10.0], [[x, y, 0.0], [x, y, 10.0]]],
            [18.0, [x + 6.0, y + 4.0, 12.0], [[x + 6.0, y, 11.0]]],
            [28.0, [x, y, 10.0], [[x, y + 4.0, 11.0]]],
            [36.0, [x, y, 0.0], [[x, y, 10.0], [x, y, 0.0]]],
        ]
        drones.append({
            "type": "generic",
            "settings": {
                "name": f"Drone {i + 1}",
                "home": [x, y, 0.0],
                "trajectory": {"version": 1, "points": pts, "takeoffTime": 0.0},
                "lights": {"version": 1, "data": base64.b64encode(light_program()).decode()},
            },
        })  # fmt: skip
    return {
        "version": 1,
        "settings": {
            "validation": {
                "maxAltitude": 50,
                "maxVelocityXY": 8,
                "maxVelocityZ": 4,
                "minDistance": 1.5,
            },
            "geofence": {
                "version": 1,
                "polygons": [
                    {"isInclusion": True, "points": [[-40, -40], [40, -40], [40, 60], [-40, 60]]}
                ],
            },
        },
        "swarm": {"drones": drones},
        "environment": {"location": {"origin": [8.5456, 47.3977, 488.0], "orientation": 0}},
        "meta": {"title": "skyc test"},
    }


def zip_bytes(files: dict[str, bytes], method: int = zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", method) as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    return buf.getvalue()


def skyc_bytes(obj: dict[str, Any] | None = None) -> bytes:
    return zip_bytes({"show.json": json.dumps(obj or skyc_show()).encode()})


def hover(n: int = 4, **over: Any) -> dict[str, Any]:
    """Take off, hover in a square at 10 m, land: well inside every default limit."""
    a = [[x, y, 0.0] for x in (-3.0, 3.0) for y in (-3.0, 3.0)][:n]
    d: dict[str, Any] = {
        "format": "skyform-show/1",
        "name": "hover",
        "drones": n,
        "duration": 40.0,
        "leader": {"keyframes": [
            {"t": 0, "pos": [0, 0, 0]}, {"t": 12, "pos": [0, 0, 10]},
            {"t": 28, "pos": [0, 0, 10]}, {"t": 40, "pos": [0, 0, 0]}]},
        "formations": {"keyframes": [{"t": 0, "offsets": a}]},
        "geofence": {"polygon": [[-30, -30], [-30, 30], [30, 30], [30, -30]]},
        "topology": {"kind": "complete", "pinned": "all"},
    }  # fmt: skip
    d.update(over)
    return d


def grid(n: int) -> dict[str, Any]:
    """``shared.show.generate``'s grid show of ``n`` drones (as ``skyform generate grid``)."""
    return generate("grid", n)


def grid_bytes(n: int) -> bytes:
    return json.dumps(grid(n)).encode()


def short_show(duration: float = 8.0, drones: int = 3) -> str:
    """A line of drones 3 m apart that climbs from 2.5 m and moves 4 m north over
    ``duration`` s, lit :data:`SHOW_RGB`, in a 100 m square geofence."""
    offsets = [[0.0, 3.0 * (i - (drones - 1) / 2), 0.0] for i in range(drones)]
    return json.dumps(
        {
            "format": "skyform-show/1",
            "name": "agent test",
            "drones": drones,
            "duration": duration,
            "leader": {
                "keyframes": [
                    {"t": 0.0, "pos": [0, 0, 2.5]},
                    {"t": duration * 0.8, "pos": [4, 0, 3.5]},
                    {"t": duration, "pos": [4, 0, 3.5]},
                ]
            },
            "formations": {"keyframes": [{"t": 0.0, "offsets": offsets}]},
            "lights": {"keyframes": [{"t": 0.0, "colors": [list(SHOW_RGB)] * drones}]},
            "geofence": {"polygon": [[-50, -50], [-50, 50], [50, 50], [50, -50]]},
            "topology": {"kind": "complete", "pinned": "all"},
        }
    )


def colliding_default() -> bytes:
    """The default show with drones 1 and 2 on the same spot for a while (a separation
    error)."""
    d = json.loads(DEFAULT_SHOW.read_text())
    for kf in d["formations"]["keyframes"][2:4]:
        kf["offsets"][1] = list(kf["offsets"][0])
    return json.dumps(d).encode()


def ring_of(n: int) -> str:
    """:data:`SHORT_5` cut to its first ``n`` drones."""
    d = json.loads(SHORT_5.read_text())
    d["drones"], d["name"] = n, f"{n} of the ring"
    for kf in d["formations"]["keyframes"]:
        kf["offsets"] = kf["offsets"][:n]
    return json.dumps(d)


def line_show(heading_deg: float = 90.0, n: int = 1, duration: float = 30.0) -> dict[str, Any]:
    """A leader flying a straight level line (default due east, χ = 90°) at altitude."""
    d = 50.0
    e = (d * math.cos(math.radians(heading_deg)), d * math.sin(math.radians(heading_deg)))
    offsets = [[0.0, 3.0 * (i - (n - 1) / 2), 0.0] for i in range(n)]
    return {
        "format": "skyform-show/1",
        "name": "line",
        "drones": n,
        "duration": duration,
        "leader": {
            "interp": "spline",
            "keyframes": [
                {"t": 0, "pos": [0, 0, 20], "heading_deg": heading_deg},
                {"t": 3, "pos": [0, 0, 20], "heading_deg": heading_deg},
                {"t": duration - 3, "pos": [e[0], e[1], 20], "heading_deg": heading_deg},
                {"t": duration, "pos": [e[0], e[1], 20], "heading_deg": heading_deg},
            ],
        },
        "formations": {"keyframes": [{"t": 0, "offsets": offsets}]},
        "topology": {"kind": "knn", "k": 2, "pinned": "nearest"},
    }


def hover_show(n: int = 4, duration: float = 20.0) -> dict[str, Any]:
    """A hovering square that slowly morphs (0.2 m/s) into a wider square."""
    a = [[x, y, 0.0] for x in (-2.0, 2.0) for y in (-2.0, 2.0)][:n]
    b = [[1.5 * x, 1.5 * y, 0.0] for x, y, _ in a]
    return {
        "format": "skyform-show/1",
        "name": "hover",
        "drones": n,
        "duration": duration,
        "leader": {"keyframes": [{"t": 0, "pos": [0, 0, 15]}]},
        "formations": {
            "interp": "smooth",
            "keyframes": [{"t": 0, "offsets": a}, {"t": 5, "offsets": a}, {"t": 15, "offsets": b}],
        },
        "topology": {"kind": "complete", "pinned": "all"},
    }


def make(doc: dict[str, Any]) -> Show:
    return parse_show(doc)
