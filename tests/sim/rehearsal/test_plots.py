"""Rehearsal pictures: which instants are drawn, and the top view on the compass."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from shared.show import parse_show
from shared.show.files import load_show
from sim.rehearsal import RehearsalResult
from sim.rehearsal.plots import plot_rehearsal, show_instants

SHOWS = Path(__file__).resolve().parents[3] / "shows"


def test_instants_are_the_holds_found() -> None:
    """grid-100 holds SKY (57.6–76.2 s) and FORM (98.5–117.1 s) between morphs: both are
    drawn, with the grid at the top of the take-off as the third (it used to draw 0.3, 0.5
    and 0.7 of the show instead, half-morphed at 84 s)."""
    grid = show_instants(load_show(str(SHOWS / "grid-100.json")))
    assert grid == pytest.approx([27.885, 0.5 * (57.629 + 76.219), 0.5 * (98.527 + 117.117)])
    demo = show_instants(load_show(str(SHOWS / "default.json")))
    assert demo == pytest.approx([15.936, 0.5 * (27.888 + 47.808), 0.5 * (63.744 + 87.648)])


def test_instants_without_holds_are_spread() -> None:
    show = load_show(
        str(Path(__file__).resolve().parents[2] / "wire" / "short-5.json")
    )  # one keyframe
    assert show_instants(show) == pytest.approx([4.8, 8.0, 11.2])


def _two_drones(heading: float) -> dict[str, Any]:
    return {
        "format": "skyform-show/1",
        "name": "two",
        "drones": 2,
        "duration": 12.0,
        "origin": {"lat": 47.0, "lon": 8.0, "alt_amsl": 400.0, "heading_deg": heading},
        "leader": {"keyframes": [{"t": 0.0, "pos": [0, 0, 0]}, {"t": 12.0, "pos": [0, 0, 0]}]},
        "formations": {"keyframes": [{"t": 0.0, "offsets": [[0, 0, 0], [10, 0, 0]]}]},
        "limits": {"min_separation": 1.0},
    }


def _red_spread(png: Path) -> tuple[int, int]:
    """Width and height (px) of the red drones in the first top view (top-left panel)."""
    with Image.open(png) as im:
        a = np.asarray(im.convert("RGB")).astype(int)
    h, w, _ = a.shape
    panel = a[: h // 3, : w // 3]  # three rows: the top views fill the first third
    red = (panel[..., 0] > 200) & (panel[..., 1] < 90) & (panel[..., 2] < 90)
    ys, xs = np.nonzero(red)
    assert xs.size > 0
    return int(xs.max() - xs.min()), int(ys.max() - ys.min())


@pytest.mark.parametrize("heading", [0.0, 90.0])
def test_top_view_is_north_up_east_right(tmp_path: Path, heading: float) -> None:
    """Two drones 10 m apart along the show's x axis: north of each other when the show
    faces north, east of each other when its x axis points east (heading 90°): the top
    view used to draw the show frame's x as north whatever the heading."""
    show = parse_show(_two_drones(heading))
    t = np.linspace(0.0, 12.0, 13)
    pos = np.zeros((t.size, 2, 3), dtype=np.float32)
    pos[:, 1, 0] = 10.0  # show frame: drone 2 ten metres along x
    pos[:, :, 2] = 10.0
    res = RehearsalResult(
        report=None,
        times=t,
        positions=pos,
        planned=pos.copy(),
        colors=np.tile(np.array([255, 0, 0], dtype=np.uint8), (t.size, 2, 1)),
        tracking_rms_t=np.full(t.size, 0.01),
        estimates=np.zeros((t.size, 6)),
        disturbance=np.zeros((t.size, 3)),
        air=np.zeros((t.size, 3)),
    )
    wide, tall = _red_spread(plot_rehearsal(show, [("smdo-dsc", res)], tmp_path / "p.png"))
    if heading == 0.0:
        assert tall > 3 * wide  # one above the other: north up
    else:
        assert wide > 3 * tall  # side by side: east right
