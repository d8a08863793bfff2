"""Reading ZIP archives from untrusted uploads without trusting their headers.

Caps the member count, each member's and the total uncompressed size, and the
compression ratio (ZIP bombs); rejects member names that could escape a folder
(absolute paths, ``..``, backslashes, drive letters, control characters).
Sizes are enforced on the bytes actually inflated, not only on the declared
sizes, so a lying header cannot get past them. Every failure is a ShowError.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass

from shared.errors import ShowError

__all__ = ["ZipLimits", "is_zip", "read_zip"]


@dataclass(frozen=True)
class ZipLimits:
    """Caps for one archive (bytes, counts, ratio)."""

    max_members: int = 20_000
    max_member_bytes: int = 512 * 1024 * 1024
    max_total_bytes: int = 1024 * 1024 * 1024
    max_ratio: float = 200.0
    ratio_floor_bytes: int = 1024 * 1024
    """Members smaller than this are not held to the ratio (tiny files compress well)."""


def is_zip(data: bytes) -> bool:
    return data[:4] == b"PK\x03\x04" or data[:4] == b"PK\x05\x06"


def _check_name(name: str, source: str) -> None:
    bad = (
        name.startswith(("/", "\\"))
        or "\\" in name
        or (len(name) > 1 and name[1] == ":")
        or any(part == ".." for part in name.split("/"))
        or any(not ch.isprintable() for ch in name)
    )
    if bad:
        raise ShowError(
            "unsafe member name in archive",
            where=f"{source}: {name!r}",
            why="absolute paths, '..', backslashes and control characters are refused",
        )


def read_zip(
    data: bytes, source: str, wanted: set[str] | None = None, limits: ZipLimits | None = None
) -> dict[str, bytes]:
    """Inflate the archive's files (or only ``wanted`` names) into memory, with caps."""
    lim = limits or ZipLimits()
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise ShowError("not a readable ZIP archive", where=source, why=str(exc)) from None
    with zf:
        infos = zf.infolist()
        if len(infos) > lim.max_members:
            raise ShowError(
                "too many files in archive",
                where=source,
                why=f"{len(infos)} > {lim.max_members}",
            )
        declared = 0
        for info in infos:
            _check_name(info.filename, source)
            declared += info.file_size
            if info.file_size > lim.max_member_bytes:
                raise ShowError(
                    "archive member too large",
                    where=f"{source}: {info.filename}",
                    why=f"declares {info.file_size} bytes > {lim.max_member_bytes}",
                )
        if declared > lim.max_total_bytes:
            raise ShowError(
                "archive too large when unpacked",
                where=source,
                why=f"declares {declared} bytes > {lim.max_total_bytes}",
            )
        out: dict[str, bytes] = {}
        total = 0
        for info in infos:
            if info.is_dir() or (wanted is not None and info.filename not in wanted):
                continue
            where = f"{source}: {info.filename}"
            cap = min(lim.max_member_bytes, lim.max_total_bytes - total)
            buf = bytearray()
            try:
                with zf.open(info) as fh:
                    while chunk := fh.read(1 << 20):
                        buf += chunk
                        if len(buf) > cap:
                            raise ShowError(
                                "archive member inflates past the size cap",
                                where=where,
                                why=f"> {cap} bytes (declared {info.file_size})",
                            )
                        if len(buf) > lim.ratio_floor_bytes and len(buf) > lim.max_ratio * max(
                            info.compress_size, 1
                        ):
                            raise ShowError(
                                "archive member compressed suspiciously well (ZIP bomb?)",
                                where=where,
                                why=f"ratio > {lim.max_ratio:g} ({info.compress_size} bytes "
                                "compressed)",
                            )
            except ShowError:
                raise
            except (
                zipfile.BadZipFile,
                NotImplementedError,
                RuntimeError,
                OSError,
                EOFError,
                ValueError,
            ) as exc:
                raise ShowError("archive member unreadable", where=where, why=str(exc)) from None
            total += len(buf)
            out[info.filename] = bytes(buf)
        return out
