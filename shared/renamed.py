"""Deprecated names on the command line: an old name still accepted for the one it
stands for, with a one-line note on stderr (the CHANGELOG lists them)."""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping

__all__ = ["renamed"]


def renamed(option: str, aliases: Mapping[str, str]) -> Callable[[str], str]:
    """An argparse ``type`` for ``option`` that takes a deprecated name in ``aliases``
    (old → new) for the name it stands for, and says so on stderr."""

    def convert(value: str) -> str:
        new = aliases.get(value)
        if new is None:
            return value
        print(f"note: {option} {value} is deprecated, use {option} {new}", file=sys.stderr)
        return new

    return convert
