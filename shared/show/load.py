"""Show text → validated :class:`Show`, with errors that name the field.

No file I/O here: paths are read at the edge (:mod:`shared.show.files`).
"""

from __future__ import annotations

import json
from typing import Any

from pydantic import ValidationError

from shared.errors import ShowError
from shared.show.model import MAX_COORDINATE_M, Show

__all__ = ["MAX_SHOW_BYTES", "format_validation_error", "parse_show"]

MAX_SHOW_BYTES = 512 * 1024 * 1024


_UNION_TAGS = {"knn", "tree", "complete", "edges"}
"""the ``topology`` union's tags, which pydantic puts in an error's path after the field"""

_TYPE_LABELS = {"int", "float", "str", "bool", "none"}


def _branch(part: int | str) -> bool:
    """Whether a path part is pydantic's label for one branch of a union (``list[int]``,
    ``literal['all','nearest']``, ``constrained-int``): never one of the show's field names,
    which are identifiers."""
    return isinstance(part, str) and ("[" in part or "-" in part or part in _TYPE_LABELS)


def _loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    prev: int | str | None = None
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif (prev == "topology" and part in _UNION_TAGS) or _branch(part):
            pass  # not part of the user's path (a tag, or which branch pydantic tried)
        else:
            out += f".{part}" if out else part
        prev = part
    return out


def _out_of_frame(err: Any) -> bool:
    """Whether ``err`` is a coordinate beyond ±MAX_COORDINATE_M (pydantic's ge/le error)."""
    ctx = err.get("ctx") or {}
    bound = ctx.get("le", ctx.get("ge"))
    # a coordinate is a float bounded by floats; a count with the same number as its
    # limit (drones ≤ 100 000) is no coordinate
    return err["type"] in {"less_than_equal", "greater_than_equal"} and (
        isinstance(bound, float) and abs(bound) == MAX_COORDINATE_M
    )


def _relevant(errors: list[Any]) -> list[Any]:
    """Drop a union's branches the value plainly is not: where one branch took the value
    and found problems inside it (``pinned: [0, "x"]`` is a list), the other branches'
    "should be 'all' or 'nearest'" is noise."""
    deep: set[tuple[int | str, ...]] = set()
    for err in errors:
        loc = tuple(err["loc"])
        for i, part in enumerate(loc):
            if _branch(part) and len(loc) > i + 1:
                deep.add(loc[:i])
    out = []
    for err in errors:
        loc = tuple(err["loc"])
        at = next((i for i, part in enumerate(loc) if _branch(part)), None)
        if at is not None and len(loc) == at + 1 and loc[:at] in deep:
            continue
        out.append(err)
    return out


def format_validation_error(exc: ValidationError) -> list[str]:
    """One line per problem: ``field.path: message (got value)``; a value no branch of a
    union takes gets one line naming what each branch wants."""
    problems: list[tuple[str, list[str], str]] = []  # where, messages, "(got …)"
    union_line: dict[tuple[str, str], int] = {}  # a union's (where, got) -> its problem
    for err in _relevant(exc.errors(include_url=False)):
        loc = tuple(err["loc"])
        where = _loc(loc)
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
        if loc and _branch(loc[-1]):
            i = union_line.setdefault((where, shown), len(problems))
            if i < len(problems):
                problems[i][1].append(msg)
                continue
        problems.append((where, [msg], shown))
    return [
        f"{where}: {'; or: '.join(msgs)}{shown}" if where else f"{'; or: '.join(msgs)}{shown}"
        for where, msgs, shown in problems
    ]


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
