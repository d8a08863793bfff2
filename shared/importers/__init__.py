"""Importers: Skybrush ``.skyc`` and CSV shows → ``skyform-show/1``; CSV export.

``import_show(data, filename)`` detects the format from the bytes (ZIP with a
``show.json`` → .skyc; ZIP of CSVs → Skybrush CSV; otherwise skyform JSON) and
raises :class:`shared.errors.ShowError` with what/where/why on any bad input.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass, field

from shared.errors import ShowError
from shared.importers.csvfmt import HEADER, export_csv, parse_csv_files
from shared.importers.skyc import parse_skyc, read_skyc_json
from shared.importers.tracks import Tracks, thin_keyframes
from shared.importers.zipsafe import ZipLimits, is_zip, read_zip
from shared.show.load import MAX_SHOW_BYTES, parse_show
from shared.show.model import Show

__all__ = [
    "HEADER",
    "Imported",
    "Tracks",
    "ZipLimits",
    "export_csv",
    "import_files",
    "import_show",
    "parse_csv_files",
    "parse_skyc",
    "thin_keyframes",
]


@dataclass
class Imported:
    """A parsed show, the detected format and remarks about the conversion."""

    show: Show
    format: str
    notes: list[str] = field(default_factory=list)


def _from_tracks(tr: Tracks, source: str, fmt: str) -> Imported:
    show = parse_show(tr.to_show(), source=source)
    return Imported(show=show, format=fmt, notes=list(tr.notes))


def import_show(data: bytes, filename: str) -> Imported:
    """Detect the format of ``data`` and convert; raises ShowError naming the problem."""
    if len(data) > MAX_SHOW_BYTES:
        raise ShowError(
            "show file too large", where=filename, why=f"{len(data)} bytes > {MAX_SHOW_BYTES}"
        )
    if not data:
        raise ShowError("show file is empty", where=filename)
    if is_zip(data):
        read_zip(data, filename, wanted=set())  # checks names and declared sizes only
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            members = set(zf.namelist())
        if "show.json" in members:
            tracks, _ = parse_skyc(read_skyc_json(data, filename), filename)
            return _from_tracks(tracks, filename, "skyc")
        files = read_zip(data, filename)
        return _from_tracks(parse_csv_files(files, filename), filename, "csv-zip")
    if filename.lower().endswith(".csv"):
        # One Skybrush CSV is one drone's trajectory: a one-drone show (a fleet's CSVs
        # come as a folder or a ZIP). Read as JSON, it was "not valid JSON at 1:1".
        name = filename.replace("\\", "/").rsplit("/", 1)[-1]
        return _from_tracks(parse_csv_files({name: data}, filename), filename, "csv")
    if filename.lower().endswith(".skyc"):
        raise ShowError(
            "a .skyc must be a ZIP archive",
            where=filename,
            why="the file does not start with a ZIP header",
        )
    return Imported(show=parse_show(data, source=filename), format="json")


def import_files(files: dict[str, bytes], source: str) -> Imported:
    """A folder of Skybrush CSV files, given as name → bytes."""
    return _from_tracks(parse_csv_files(files, source), source, "csv-dir")
