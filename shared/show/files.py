"""Show files on disk (the file edge of every CLI): bytes in, errors that name the path.

:mod:`shared.show` validates text it is given and never touches the file system;
this module is where a path becomes bytes. Every failure is a :class:`ShowError`
naming the path (not found, a directory where a file was expected, unreadable,
larger than :data:`MAX_SHOW_BYTES`), which the CLI prints as one line.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from shared.errors import ConfigError, ShowError, SkyformError
from shared.importers import Imported, import_files, import_show
from shared.show import Show
from shared.show.load import MAX_SHOW_BYTES

__all__ = [
    "MAX_FOLDER_FILES",
    "check_output_file",
    "import_path",
    "load_show",
    "read_show_bytes",
    "read_show_source",
    "write_output",
]

MAX_FOLDER_FILES = 20_000


def read_show_bytes(path: str | Path) -> bytes:
    """The bytes of one show file, refused above :data:`MAX_SHOW_BYTES` before reading."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_SHOW_BYTES:
            raise ShowError(
                "show file too large", where=str(p), why=f"{size} bytes > {MAX_SHOW_BYTES}"
            )
        return p.read_bytes()
    except FileNotFoundError:
        raise ShowError("show file not found", where=str(p)) from None
    except IsADirectoryError:
        raise ShowError("expected a show file, got a directory", where=str(p)) from None
    except PermissionError:
        raise ShowError("show file not readable", where=str(p), why="permission denied") from None


def read_show_source(path: str | Path) -> bytes | dict[str, bytes]:
    """A show file's bytes, or a Skybrush CSV folder as ``{file name: bytes}``."""
    p = Path(path)
    if not p.is_dir():
        return read_show_bytes(p)
    try:
        files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() == ".csv")
    except PermissionError:
        raise ShowError("show folder not readable", where=str(p), why="permission denied") from None
    if len(files) > MAX_FOLDER_FILES:
        raise ShowError("too many CSV files", where=str(p), why=f"> {MAX_FOLDER_FILES}")
    return {f.name: read_show_bytes(f) for f in files}


def import_path(path: str | Path) -> Imported:
    """Read and convert a show in any format skyform reads: skyform JSON, a Skybrush
    ``.skyc``, a Skybrush CSV ZIP or a folder of CSVs (detected from the bytes)."""
    src = read_show_source(path)
    if isinstance(src, dict):
        return import_files(src, str(path))
    return import_show(src, str(path))


def load_show(path: str | Path) -> Show:
    """:func:`import_path`'s validated show; every failure is a :class:`ShowError`."""
    return import_path(path).show


def write_output(where: str, write: Callable[[], object]) -> None:
    """Run ``write`` (which writes the file or folder ``where``); an OS error becomes
    one "cannot write the output" message naming it."""
    try:
        write()
    except OSError as exc:
        raise SkyformError("cannot write the output", where=where, why=str(exc)) from None


def check_output_file(path: str, option: str) -> None:
    """Refuse an output file before the work that makes it (a rehearsal can take
    minutes): a directory, a folder that does not exist, a place that cannot be written.
    Probes by opening the file for append (an existing file keeps its bytes; a new one
    is removed again)."""
    p = Path(path)
    where = f"{option} {path}"
    if p.is_dir():
        raise ConfigError("expected a file, got a directory", where=where)
    existed = p.exists()
    try:
        with p.open("ab"):
            pass
        if not existed:
            p.unlink()
    except OSError as exc:
        raise ConfigError(
            "cannot write the output", where=where, why=exc.strerror or str(exc)
        ) from None
