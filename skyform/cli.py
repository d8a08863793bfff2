"""The ``skyform`` console script: one entry point, one sub-command per job.

Each sub-command lives next to what it drives and registers itself through a
``register(subparsers)`` function; modules are imported lazily so that
``skyform validate`` does not pay for FastAPI or MAVSDK.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from shared.errors import SkyformError

# (command, module providing register(subparsers)) in help order.
COMMANDS: tuple[tuple[str, str], ...] = (
    ("rehearse", "sim.rehearsal.cli"),
    ("validate", "skyform.show_cli"),
    ("schema", "skyform.show_cli"),
    ("import", "skyform.show_cli"),
    ("export", "skyform.show_cli"),
    ("generate", "skyform.generate_cli"),
    ("sim", "sim.sitl.cli"),
    ("agent", "companion.cli"),
    ("gcs", "gcs.cli"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="skyform",
        description="Formation drone light shows: SMDO + DSC control, SITL, agent and GCS.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    seen: set[str] = set()
    for _, module in COMMANDS:
        if module in seen:
            continue
        seen.add(module)
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name and module.startswith(exc.name):
                continue  # that part of Skyform is not built yet
            raise
        mod.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one sub-command; exit 0 on success, 1 on a failed verdict, 2 on bad input."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = int(args.func(args))
    except SkyformError as exc:
        print(f"skyform {args.command}: error: {exc.message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"skyform {args.command}: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
