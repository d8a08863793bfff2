"""``skyform gcs provision``: write a fleet's credentials (see ``shared.credentials``)."""

from __future__ import annotations

import argparse
import os
import secrets
import sys
from pathlib import Path

from shared.credentials import FleetSecrets, parse_fleet, provision
from shared.errors import ConfigError, Refusal

__all__ = ["load_fleet", "write_fleet"]


def write_fleet(n: int, out: Path) -> list[Path]:
    """Provision vehicles 1..``n`` into ``out`` (created 0700; every file 0600). An
    existing file is never overwritten: re-provisioning is a new folder."""
    files = provision(n, secrets.token_bytes)
    taken = [p for p in files if (out / p).exists()]
    if taken:
        raise Refusal(
            "credentials already there",
            where=str(out / taken[0]),
            why="provision into a new folder",
        )
    written = []
    try:
        for rel, text in files.items():
            path = out / rel
            path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            written.append(path)
    except OSError as exc:
        raise Refusal("cannot write credentials", where=str(out), why=str(exc)) from None
    return written


def load_fleet(path: Path) -> FleetSecrets:
    """A provisioned fleet: ``path`` is the folder ``provision`` wrote, or its gcs.json."""
    f = path / "gcs.json" if path.is_dir() else path
    try:
        text = f.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(
            "cannot read the fleet's credentials", where=str(f), why=exc.strerror or ""
        ) from None
    return parse_fleet(text, str(f))


def run(args: argparse.Namespace) -> int:
    paths = write_fleet(args.vehicles, args.out)
    print(
        f"skyform gcs provision: {args.vehicles} vehicles in {args.out} ({len(paths)} files, 0600):"
        f" run the GCS with --fleet {args.out}, copy vehicle-N.json to vehicle N only"
        " (skyform agent --credentials vehicle-N.json)",
        file=sys.stderr,
    )
    return 0
