"""Small shows for the tests (built in code, validated through the real model), and the
five-drone show file the full-stack tests fly."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from shared.show import Show, parse_show

SHORT5 = Path(__file__).resolve().parent / "wire" / "short-5.json"
"""Five drones, 16 s: take-off, a loop, landing."""


def line_show(heading_deg: float = 90.0, n: int = 1, duration: float = 30.0) -> dict[str, Any]:
    """A leader flying a straight level line (default due east, χ = 90°) at altitude."""
    import math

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
