"""``skyform validate``, ``skyform import``, ``skyform export`` and ``skyform schema``.

``validate`` runs the admission engine (:mod:`shared.admission`) on a skyform
JSON show, a Skybrush ``.skyc``, or a Skybrush CSV ZIP / folder: exit 0 valid
(warnings allowed), 1 invalid, 2 unreadable.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from shared.admission import AdmissionConfig, AdmissionReport, admit_bytes, admit_files
from shared.errors import ConfigError, ShowError
from shared.importers import export_csv, import_files, import_show
from shared.show.files import read_show_source, write_output
from shared.show.model import Show
from shared.text import counted

__all__ = ["register"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    v = sub.add_parser(
        "validate",
        help="admit a show: structure, kinematics, separation, geofence, energy",
        description="Accepts .json, .skyc, or a Skybrush CSV ZIP/folder. "
        "Exit 0 valid, 1 invalid (every finding listed), 2 unreadable.",
    )
    v.add_argument("show", help="show file: skyform-show/1 JSON, .skyc, CSV ZIP or CSV folder")
    v.add_argument("--json", action="store_true", help="print the report (every finding) as JSON")
    v.add_argument("--battery", type=float, default=None, help="battery endurance (s), default 900")
    v.set_defaults(func=run_validate)
    i = sub.add_parser("import", help="convert a .skyc or Skybrush CSV show to skyform JSON")
    i.add_argument("src", help="a Skybrush .skyc, a ZIP of per-drone CSVs or a folder of them")
    i.add_argument("--out", required=True, help="skyform-show/1 JSON file to write")
    i.set_defaults(func=run_import)
    e = sub.add_parser("export", help="write one Skybrush CSV per drone")
    e.add_argument("show", help="show file to export (any format `validate` reads)")
    e.add_argument("--out", required=True, help="folder to write drone_0001.csv … into")
    e.add_argument("--frame", choices=("nwu", "ned"), default="nwu")
    e.add_argument("--dt", type=float, default=0.1, help="sample period (s)")
    e.set_defaults(func=run_export)
    s = sub.add_parser("schema", help="print the show format's JSON Schema")
    s.set_defaults(func=run_schema)


def _print(rep: AdmissionReport, as_json: bool, path: str) -> None:
    if as_json:
        # pydantic's JSON writer gives null for a float that is not finite, where
        # json.dumps would write Infinity, which is not JSON
        out = json.loads(rep.model_dump_json())
        out["valid"] = rep.admitted
        print(json.dumps(out))
        return
    for f in rep.findings:
        where = f" [{f.field}]" if f.field else ""
        print(f"{f.severity}: {f.rule}{where}: {f.message}", file=sys.stderr)
    for n in rep.notes:
        print(f"note: {n}", file=sys.stderr)
    if rep.admitted:
        print(
            f"{path}: valid — {rep.name!r}, {counted(rep.drones or 0, 'drone')},"
            f" {rep.duration or 0:.1f} s"
            f" ({counted(len(rep.warnings), 'warning')})"
        )
    else:
        print(
            f"{path}: rejected — {counted(len(rep.errors), 'error')},"
            f" {counted(len(rep.warnings), 'warning')}"
        )


def run_validate(args: argparse.Namespace) -> int:
    if args.battery is not None and not (math.isfinite(args.battery) and args.battery > 0):
        raise ConfigError("bad battery endurance", where="--battery", why="seconds, > 0")
    cfg = (
        AdmissionConfig()
        if args.battery is None
        else AdmissionConfig(battery_endurance=args.battery)
    )
    try:
        raw = read_show_source(args.show)
    except ShowError as exc:
        if args.json:
            print(
                json.dumps(
                    {"valid": False, "admitted": False, "error": exc.message, "findings": []}
                )
            )
        else:
            print(f"skyform validate: error: {exc.message}", file=sys.stderr)
        return 2
    show, rep = (
        admit_files(raw, args.show, cfg)
        if isinstance(raw, dict)
        else admit_bytes(raw, args.show, cfg)
    )
    _print(rep, args.json, args.show)
    if rep.admitted:
        return 0
    return 2 if show is None and any(f.rule == "structure.unreadable" for f in rep.findings) else 1


def run_import(args: argparse.Namespace) -> int:
    raw = read_show_source(args.src)
    imp = import_files(raw, args.src) if isinstance(raw, dict) else import_show(raw, args.src)
    text = imp.show.model_dump_json(exclude_none=True)
    write_output(args.out, lambda: Path(args.out).write_text(text))
    for n in imp.notes:
        print(f"note: {n}", file=sys.stderr)
    print(
        f"{args.src} ({imp.format}) → {args.out}: {counted(imp.show.drones, 'drone')}, "
        f"{imp.show.duration:.1f} s, {len(imp.show.formations.keyframes)} keyframes"
    )
    return 0


def run_export(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.dt) and 0.001 <= args.dt <= 60.0):
        raise ConfigError("bad sample period", where="--dt", why="0.001..60 s")
    raw = read_show_source(args.show)
    imp = import_files(raw, args.show) if isinstance(raw, dict) else import_show(raw, args.show)
    out = Path(args.out)
    files = export_csv(imp.show, args.frame, args.dt)

    def write_all() -> None:
        out.mkdir(parents=True, exist_ok=True)
        for name, data in files.items():
            (out / name).write_bytes(data)

    write_output(str(out), write_all)
    print(f"{args.show} → {out}/: {len(files)} CSV files ({args.frame.upper()}, {args.dt} s)")
    return 0


def run_schema(args: argparse.Namespace) -> int:
    text = json.dumps(Show.model_json_schema(), indent=2) + "\n"

    def write() -> None:
        sys.stdout.write(text)
        sys.stdout.flush()  # a full disk or a closed pipe shows here, not at exit

    write_output("stdout", write)
    return 0
