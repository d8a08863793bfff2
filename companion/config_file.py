"""``skyform agent --config FILE``: the agent's options in a TOML file.

Each key is an option's name without its dashes (``fc``, ``start-at`` or ``start_at``,
``set-limits``), at the top level of the file; its value has the TOML type the option
takes (a string, an integer, a float or a boolean for a switch). An option given on the
command line overrides the file. A key the agent does not know, a value of the wrong type
or one outside its choices is a :class:`~shared.errors.ConfigError` naming the key and the
file; the values are then checked as the command line's are.

>>> cfg = "sysid = 3\\nfc = 'serial:/dev/ttyAMA0:921600'\\nset-limits = true\\n"
>>> sorted(parse_config(cfg, "agent.toml", OPTIONS_EXAMPLE).items())
[('fc', 'serial:/dev/ttyAMA0:921600'), ('set_limits', True), ('sysid', 3)]
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shared.errors import ConfigError

__all__ = ["Option", "load_config", "parse_config"]


@dataclass(frozen=True)
class Option:
    """One option a config file may set: its ``dest``, the Python type its value has
    (``bool`` for a switch, ``Path`` for a file) and its choices, if any."""

    dest: str
    kind: type
    choices: tuple[str, ...] | None = None


OPTIONS_EXAMPLE = {
    o.dest: o for o in (Option("sysid", int), Option("fc", str), Option("set_limits", bool))
}

_TOML_TYPE = {bool: "a boolean (true/false)", int: "an integer", float: "a number", str: "a string"}


def _value(opt: Option, key: str, raw: Any, where: str) -> Any:
    kind = opt.kind
    ok: bool
    if kind is bool:
        ok = isinstance(raw, bool)
    elif kind is int:
        ok = isinstance(raw, int) and not isinstance(raw, bool)
    elif kind is float:
        ok = isinstance(raw, int | float) and not isinstance(raw, bool)
        raw = float(raw) if ok else raw
        ok = ok and math.isfinite(raw)
    else:
        ok = isinstance(raw, str)
    if not ok:
        want = _TOML_TYPE.get(kind, "a string")
        raise ConfigError(f"bad value for {key!r}", where=where, why=f"expected {want}")
    if opt.choices is not None and raw not in opt.choices:
        raise ConfigError(
            f"bad value {raw!r} for {key!r}", where=where, why=f"one of {', '.join(opt.choices)}"
        )
    return Path(raw) if kind is Path else raw


def parse_config(text: str, source: str, options: dict[str, Option]) -> dict[str, Any]:
    """The option values a TOML ``text`` (from ``source``, for the messages) sets, by dest."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("not valid TOML", where=source, why=str(exc)) from None
    out: dict[str, Any] = {}
    for key, raw in doc.items():
        dest = key.replace("-", "_")
        opt = options.get(dest)
        if opt is None:
            kind = "a table" if isinstance(raw, dict) else "a key"
            known = ", ".join(sorted(o.replace("_", "-") for o in options))
            raise ConfigError(
                f"unknown key {key!r}", where=source, why=f"{kind} the agent has no option for; "
                f"known: {known}",
            )  # fmt: skip
        if dest in out:
            raise ConfigError(f"key {key!r} given twice", where=source, why="as - and as _")
        out[dest] = _value(opt, key, raw, source)
    return out


def load_config(path: Path, options: dict[str, Option]) -> dict[str, Any]:
    """:func:`parse_config` of the file at ``path`` (UTF-8); ConfigError when unreadable."""
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigError(
            "cannot read the config file", where=str(path), why=exc.strerror or str(exc)
        ) from None
    except UnicodeDecodeError as exc:
        raise ConfigError("config file is not UTF-8", where=str(path), why=str(exc)) from None
    return parse_config(text, str(path), options)
