"""Show text → validated :class:`Show`, with errors that name the field.

No file I/O here: paths are read at the edge (:mod:`sim.show_files`).
"""

from __future__ import annotations

import json
from typing import Any

from pydantic import ValidationError

from shared.errors import ShowError
from shared.show.model import MAX_COORDINATE_M, Show

__all__ = ["MAX_SHOW_BYTES", "format_validation_error", "parse_show"]

MAX_SHOW_BYTES = 512 * 1024 * 1024


def _loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            # Discriminated-union tags (e.g. 'knn') are not part of the user's path.
            if part in {"knn", "tree", "complete", "edges"}:
                continue
            out += f".{part}" if out else part
    return out


def _out_of_frame(err: Any) -> bool:
    """Whether ``err`` is a coordinate beyond ±MAX_COORDINATE_M (pydantic's ge/le error)."""
    ctx = err.get("ctx") or {}
    bound = ctx.get("le", ctx.get("ge"))
    return err["type"] in {"less_than_equal", "greater_than_equal"} and (
        isinstance(bound, int | float) and abs(bound) == MAX_COORDINATE_M
    )


def format_validation_error(exc: ValidationError) -> list[str]:
    """One line per problem: ``field.path: message (got value)``."""
    lines = []
    for err in exc.errors(include_url=False):
        where = _loc(tuple(err["loc"]))
        msg = err["msg"].removeprefix("Value error, ")
        if _out_of_frame(err):
            msg = (
                f"coordinate out of range: |value| ≤ {MAX_COORDINATE_M:g} m "
                f"({MAX_COORDINATE_M / 1000:g} km, the most any show position, offset "
                "or altitude may be)"
            )
        got = err.get("input")
        shown = ""
        if err["type"] not in {"missing"} and not isinstance(got, dict | list):
            shown = f" (got {got!r})"
        lines.append(f"{where}: {msg}{shown}" if where else f"{msg}{shown}")
    return lines


class _DuplicateKey(ValueError):
    def __init__(self, key: str) -> None:
        super().__init__(key)
        self.key = key


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object's dict; raises _DuplicateKey for a key given twice.

    Readers disagree on which of two equal keys counts (Python's ``json`` keeps the last,
    others the first or refuse), so a show whose meaning depends on it is refused.
    """
    obj = dict(pairs)
    if len(obj) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise _DuplicateKey(key)
            seen.add(key)
    return obj


def parse_show(data: str | bytes | dict[str, Any], source: str = "<show>") -> Show:
    """Validate a show given as JSON text or an already-decoded object.

    JSON text with a key given twice in one object is refused (``ShowError``).
    """
    if isinstance(data, str | bytes):
        try:
            obj = json.loads(data, object_pairs_hook=_unique_keys)
        except json.JSONDecodeError as exc:
            raise ShowError(
                "not valid JSON", where=f"{source}:{exc.lineno}:{exc.colno}", why=exc.msg
            ) from None
        except _DuplicateKey as exc:
            raise ShowError(
                f"duplicate key {exc.key!r} in a JSON object",
                where=source,
                why="each key may appear once per object: which one counts would be a guess",
            ) from None
        except UnicodeDecodeError as exc:
            raise ShowError("not UTF-8 text", where=source, why=str(exc)) from None
    else:
        obj = data
    if not isinstance(obj, dict):
        raise ShowError("a show must be a JSON object", where=source)
    try:
        return Show.model_validate(obj)
    except ValidationError as exc:
        details = format_validation_error(exc)
        raise ShowError(
            f"invalid show ({len(details)} problem{'s' if len(details) != 1 else ''})",
            where=source,
            details=details,
        ) from None
