"""Skybrush CSV shows: one file per drone, ``Time [msec],x,y,z,Red,Green,Blue``.

The header may carry units the way exporters spell them (``Time_msec,x_m,y_m,z_m``,
``x [m]``, ``time [s]``) or be absent (then the time is in ms, as Skybrush writes
it); without the three colour columns every light is white, as Skybrush reads such
a file. Other columns are refused, not guessed at.

Positions are NWU metres (x north, y west, z up) → local (x, −y, z); colours
0–255. Import resamples every drone onto the union of their time stamps;
export samples a show every ``dt`` s and writes NWU or NED (x north, y east,
z down) on request.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from shared.errors import ShowError
from shared.frames import F64
from shared.importers.tracks import Tracks
from shared.show.evaluate import compile_show
from shared.show.model import Show

__all__ = ["HEADER", "export_csv", "parse_csv_files"]

HEADER = "Time [msec],x,y,z,Red,Green,Blue"
MAX_ROWS = 2_000_000
Frame = Literal["nwu", "ned"]


def _natural(name: str) -> list[object]:
    return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", name)]


_COLS = HEADER.split(",")


@dataclass(frozen=True)
class _Layout:
    """What a file's first line says: header or not, the time unit, 4 or 7 columns."""

    header: bool
    ms_per_unit: float  # 1 for milliseconds, 1000 for seconds
    columns: int  # 4 (t, x, y, z: white lights, as Skybrush reads them) or 7


_UNIT = re.compile(r"^(?P<base>[a-z]+)\s*(?:[\[(](?P<u1>[a-z]*)[\])]|_(?P<u2>[a-z]+))?$")
_TIME_UNITS = {"": 1.0, "ms": 1.0, "msec": 1.0, "s": 1000.0, "sec": 1000.0}
_AXES = (("x",), ("y",), ("z",))
_RGB = (("red", "r"), ("green", "g"), ("blue", "b"))


def _split_name(col: str) -> tuple[str, str] | None:
    m = _UNIT.match(col.strip().strip("\"'").strip().lower())  # some writers quote names
    return None if m is None else (m["base"], m["u1"] or m["u2"] or "")


def _layout(first: str, where: str) -> _Layout:
    """Read the first non-blank line: a header (names with optional units, e.g.
    ``Time [msec],x,y,z,Red,Green,Blue`` or Skybrush's ``Time_msec,x_m,y_m,z_m,…``)
    or, with no header, the first row (milliseconds, as Skybrush writes them)."""
    cols = [c.strip() for c in first.split(",")]
    try:
        [float(c) for c in cols]
    except ValueError:
        pass
    else:
        if len(cols) in (4, 7):
            return _Layout(False, 1.0, len(cols))
        raise ShowError(
            f"CSV row has {len(cols)} columns, expected 4 or 7",
            where=f"{where}:1",
            why=f"got {first.strip()[:80]!r}; the columns are {HEADER!r} (colours optional)",
        )
    want = f"{HEADER!r} (or with units, e.g. 'Time_msec,x_m,y_m,z_m,Red,Green,Blue')"
    if len(cols) not in (4, 7):
        raise ShowError(
            f"unexpected CSV header: {len(cols)} columns, expected 4 or 7",
            where=f"{where}:1",
            why=f"got {first.strip()[:80]!r}, expected {want}",
        )
    names = [_split_name(c) for c in cols]
    t = names[0]
    if t is None or t[0] not in ("time", "t") or t[1] not in _TIME_UNITS:
        raise ShowError(
            "unexpected CSV header: the first column must be the time in ms or s",
            where=f"{where}:1",
            why=f"got {cols[0][:40]!r}, expected {want}",
        )
    for k, (nm, ok) in enumerate(zip(names[1:], (*_AXES, *_RGB), strict=False), start=1):
        if nm is None or nm[0] not in ok or (k <= 3 and nm[1] not in ("", "m")):
            unit = " in metres" if k <= 3 else ""
            raise ShowError(
                f"unexpected CSV header: column {k + 1} must be {_COLS[k]!r}{unit}",
                where=f"{where}:1",
                why=f"got {cols[k][:40]!r}, expected {want}",
            )
    return _Layout(True, _TIME_UNITS[t[1]], len(cols))


def _fast_rows(text: str, lay: _Layout) -> F64 | None:
    """The common case (what exporters write): header, then one row per '\\n' line.

    One ``loadtxt`` over the whole body; None (use :func:`_rows`, which gives the
    line-numbered errors) when anything is unusual: blank lines, other line ends,
    a bad value, too many rows.
    """
    if lay.header:
        nl = text.find("\n")
        if nl <= 0:
            return None
        body = text[nl + 1 :].removesuffix("\n")
    else:
        body = text.removesuffix("\n")
    n_rows = body.count("\n") + 1 if body else 0
    if not 1 <= n_rows <= MAX_ROWS:
        return None
    try:
        arr: F64 = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2)
    except ValueError:
        return None
    return arr if arr.shape == (n_rows, lay.columns) else None


def _rows(lines: list[str], lay: _Layout, text: str, where: str) -> F64:
    """Any UTF-8 CSV: blank lines skipped, every line ending; errors name the problem."""
    body = lines[1:] if lay.header else lines
    if not body:
        raise ShowError("CSV file has a header but no rows", where=where)
    if len(body) > MAX_ROWS:
        raise ShowError("CSV file has too many rows", where=where, why=f"> {MAX_ROWS}")
    try:
        arr: F64 = np.loadtxt(io.StringIO("\n".join(body)), delimiter=",", ndmin=2)
    except ValueError as exc:
        _check_columns(text, lay, where)
        raise ShowError(
            f"CSV rows must hold {lay.columns} numbers", where=where, why=str(exc)[:200]
        ) from None
    if arr.shape[1] != lay.columns:
        _check_columns(text, lay, where)
    return arr


def _check_columns(text: str, lay: _Layout, where: str) -> None:
    """Raise naming the first line (1-based, blank lines counted) of the wrong width, or
    failing that the first cell that is not a number (numpy's own message counts rows
    from 0 after the header, columns from 1, and names neither the line nor the column)."""
    first = True
    for i, ln in enumerate(text.splitlines()):
        if not ln.strip():
            continue
        if first and lay.header:
            first = False
            continue
        first = False
        if (n := ln.count(",") + 1) != lay.columns:
            raise ShowError(
                f"CSV row has {n} columns, expected {lay.columns}",
                where=f"{where}:{i + 1}",
                why=f"got {ln.strip()[:80]!r}; the columns are {','.join(_COLS[: lay.columns])!r}",
            )
        for k, cell in enumerate(ln.split(",")):
            try:
                float(cell)
            except ValueError:
                raise ShowError(
                    "CSV value is not a number",
                    where=f"{where}:{i + 1}",
                    why=f"column {_COLS[k]!r} = {cell.strip()[:40]!r}",
                ) from None


def _parse_one(name: str, raw: bytes, where: str) -> tuple[F64, F64, F64]:
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ShowError("CSV file is not UTF-8 text", where=where, why=str(exc)) from None
    nl = text.find("\n")
    head = text[:nl] if nl >= 0 else text
    arr = None
    if head.strip():
        lay = _layout(head, where)
        arr = _fast_rows(text, lay)
    if arr is None:
        lines = [ln for ln in text.splitlines() if ln.strip()]
        if not lines:
            raise ShowError("CSV file is empty", where=where, why=f"expected the header {HEADER!r}")
        lay = _layout(lines[0], where)
        arr = _rows(lines, lay, text, where)
    skip = 2 if lay.header else 1  # file line of data row 0 (blank lines aside)
    bad = ~np.isfinite(arr)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ShowError(
            "CSV value is not a finite number",
            where=f"{where}:{r + skip}",
            why=f"column {_COLS[c]!r} = {arr[r, c]}",
        )
    if len(arr) < 2:
        raise ShowError(
            "CSV file has a single row",
            where=where,
            why="a trajectory needs at least two rows, at increasing times: one sample "
            "is a show of no duration",
        )
    t = arr[:, 0] * (lay.ms_per_unit / 1000.0)
    d = np.diff(t)
    if (d <= 0).any():
        r = int(np.argmax(d <= 0))
        unit = "ms" if lay.ms_per_unit == 1.0 else "s"
        raise ShowError(
            "CSV times must increase",
            where=f"{where}:{r + skip + 1}",
            why=f"{arr[r + 1, 0]:g} {unit} after {arr[r, 0]:g} {unit}",
        )
    if lay.columns == 4:
        return t, arr[:, 1:4], np.full((len(t), 3), 255.0)
    rgb = arr[:, 4:7]
    if ((rgb < 0) | (rgb > 255)).any():
        r = int(np.argwhere((rgb < 0) | (rgb > 255))[0][0])
        raise ShowError(
            "CSV colour out of 0..255", where=f"{where}:{r + skip}", why=f"got {rgb[r].tolist()}"
        )
    return t, arr[:, 1:4], rgb


def _time_major(per_drone: Sequence[NDArray[Any]]) -> F64:
    """N arrays (K, 3) → float (K, N, 3), copied in time blocks (cache-friendly transpose)."""
    k = per_drone[0].shape[0]
    out: F64 = np.empty((k, len(per_drone), 3))
    for k0 in range(0, k, 64):
        out[k0 : k0 + 64] = np.stack([p[k0 : k0 + 64] for p in per_drone], axis=1)
    return out


def parse_csv_files(files: dict[str, bytes], source: str) -> Tracks:
    """One CSV per drone (slot order = natural sort of the file names) → tracks."""
    names = sorted(
        (
            n
            for n in files
            if n.lower().endswith(".csv") and not n.rsplit("/", 1)[-1].startswith(".")
        ),
        key=_natural,
    )
    if not names:
        raise ShowError(
            "no CSV files found", where=source, why="expected one '<drone>.csv' per drone"
        )
    # Per drone: its times (shared with the first drone's where equal), positions and
    # colours rounded to uint8 (what the light keyframes hold): the 7-column parse is
    # dropped file by file, so memory stays near the text plus the position arrays.
    times: list[F64] = []
    pts: list[F64] = []
    cols: list[NDArray[np.uint8]] = []
    same = True
    for n in names:
        t, p, c = _parse_one(n, files[n], f"{source}: {n}")
        if times and same and len(t) == len(times[0]) and np.array_equal(t, times[0]):
            t = times[0]
        elif times:
            same = False
        times.append(t)
        pts.append(np.ascontiguousarray(p))
        cols.append(np.rint(c).astype(np.uint8))
    ts = times[0] if same else np.unique(np.concatenate(times))
    if same:  # one time base (what exporters write): no resampling
        pos, rgb = _time_major(pts), _time_major(cols)
    else:
        pos = np.empty((len(ts), len(names), 3))
        rgb = np.empty((len(ts), len(names), 3))
        for i, (t, p, c8) in enumerate(zip(times, pts, cols, strict=True)):
            for k in range(3):
                pos[:, i, k] = np.interp(ts, t, p[:, k])
                rgb[:, i, k] = np.interp(ts, t, c8[:, k])
    del pts, cols
    pos[..., 1] = -pos[..., 1]  # NWU → local (east = −west)
    name = source.rstrip("/").rsplit("/", 1)[-1]
    tr = Tracks(ts=ts, pos=pos, colors=rgb, name=_printable(name) or "imported CSV show")
    if not math.isclose(float(ts[0]), 0.0, abs_tol=1e-9):
        tr.notes.append(f"first CSV time stamp {ts[0]:.3f} s is taken as show time 0")
    return tr


def _printable(s: str) -> str:
    return "".join(ch for ch in s if ch.isprintable()).strip()[:200]


def format_rows(cols: list[tuple[NDArray[np.int64], int]]) -> tuple[bytes, NDArray[np.int64]]:
    """CSV text of fixed-point columns ``(integers v, decimals d)`` (each (R,)), one row a line.

    Vectorised ``%.{d}f`` of ``v / 10**d``: a sign, the integer digits (at least
    one), then ``.`` and exactly ``d`` digits. Returns the bytes and the end
    offset of every row, so one call formats many files' rows at once and the
    caller slices them apart.
    """
    rows = len(cols[0][0])
    widths = []
    for v, dec in cols:
        top = int(np.abs(v).max()) if rows else 0
        widths.append(max(len(str(top)), dec + 1))
    total = sum(w + 1 + (1 if dec else 0) + 1 for w, (_, dec) in zip(widths, cols, strict=True))
    ch = np.empty((rows, total), dtype=np.uint8)
    kp = np.ones((rows, total), dtype=bool)
    j = 0
    for k, ((v, dec), w) in enumerate(zip(cols, widths, strict=True)):
        neg = v < 0
        a = np.abs(v)
        ch[:, j] = ord("-")
        kp[:, j] = neg
        j += 1
        # digits from the least significant: column of digit i (0 = units of 10**-dec)
        col_of = [j + w - 1 - i + (1 if dec and i < dec else 0) for i in range(w)]
        nd = np.ones(rows, dtype=np.int8)  # digits of |v|, at least one
        for i in range(w):
            q = a // 10
            ch[:, col_of[i]] = (a - q * 10).astype(np.uint8) + ord("0")
            if i >= dec + 1:  # integer digits beyond the first: kept while |v| has them
                kp[:, col_of[i]] = nd > i
            a = q
            if i + 1 < w:
                nd += a > 0
        if dec:
            ch[:, j + w - dec] = ord(".")
        j += w + (1 if dec else 0)
        ch[:, j] = ord("\n") if k == len(cols) - 1 else ord(",")
        j += 1
    ends: NDArray[np.int64] = np.cumsum(kp.sum(axis=1, dtype=np.int64))
    return ch[kp].tobytes(), ends


_EXPORT_CHUNK = 200
"""Samples per evaluation chunk: memory stays (chunk, N, 3), not the whole show."""

_EXPORT_BLOCK_ROWS = 400_000
"""Rows formatted per vectorised call (a few drones' files at once)."""


def export_csv(show: Show, frame: Frame = "nwu", dt: float = 0.1) -> dict[str, bytes]:
    """Per-drone CSV files (``drone_0001.csv`` …) sampled every dt s in NWU or NED.

    Positions are written with 4 decimals (0.1 mm), times in integer ms,
    colours as integers, exactly like ``%d,%.4f,%.4f,%.4f,%d,%d,%d``.
    """
    if frame not in ("nwu", "ned"):
        raise ShowError(f"unknown frame {frame!r}", where="--frame", why="nwu or ned")
    cs = compile_show(show)
    ts = np.arange(0.0, cs.duration + 1e-9, dt)
    if ts[-1] < cs.duration - 1e-9:
        ts = np.append(ts, cs.duration)
    n_t, n = len(ts), cs.n
    # fixed point, drone-major (N, T, 3): 0.1 mm int64 positions, uint8 colours
    q = np.empty((n, n_t, 3), dtype=np.int64)
    col = np.empty((n, n_t, 3), dtype=np.uint8)
    flip = 1 if frame == "nwu" else 2  # NWU: y west = −east; NED: z down = −up
    for k0 in range(0, n_t, _EXPORT_CHUNK):
        tc = ts[k0 : k0 + _EXPORT_CHUNK]
        pos = cs.sample(tc).pos
        pos[..., flip] = -pos[..., flip]
        q[:, k0 : k0 + len(tc)] = np.rint(pos * 1e4).astype(np.int64).transpose(1, 0, 2)
        col[:, k0 : k0 + len(tc)] = cs.colors(tc).transpose(1, 0, 2)
    ms = np.rint(ts * 1000).astype(np.int64)
    head = (HEADER + "\n").encode()
    out: dict[str, bytes] = {}
    per = max(1, _EXPORT_BLOCK_ROWS // n_t)
    for i0 in range(0, n, per):
        i1 = min(i0 + per, n)
        qb, cb = q[i0:i1].reshape(-1, 3), col[i0:i1].reshape(-1, 3).astype(np.int64)
        cols = [(np.tile(ms, i1 - i0), 0)]
        cols += [(qb[:, c], 4) for c in range(3)]
        cols += [(cb[:, c], 0) for c in range(3)]
        text, ends = format_rows(cols)
        starts = np.concatenate(([0], ends[n_t - 1 :: n_t]))
        for j in range(i1 - i0):
            out[f"drone_{i0 + j + 1:04d}.csv"] = head + text[starts[j] : starts[j + 1]]
    return out
