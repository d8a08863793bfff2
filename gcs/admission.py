"""Admit an uploaded show: the admission engine when present, else parse + compile + topology.

Returns the validated show with its report as plain JSON-ready dicts, so the API
does not depend on which engine ran.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.errors import ShowError, SkyformError
from shared.show import Show, compile_show, parse_show
from shared.topology import build_graph

__all__ = ["Admitted", "admit", "finding"]


@dataclass(frozen=True)
class Admitted:
    show: Show | None
    findings: list[dict[str, Any]]
    format: str
    notes: list[str]

    @property
    def errors(self) -> list[dict[str, Any]]:
        return [f for f in self.findings if f.get("severity") == "error"]

    @property
    def warnings(self) -> list[dict[str, Any]]:
        return [f for f in self.findings if f.get("severity") != "error"]


def finding(rule: str, message: str, field: str | None = None) -> dict[str, Any]:
    """One error finding in the shape the admission report gives (the API's 422 bodies)."""
    return {
        "severity": "error",
        "rule": rule,
        "message": message,
        "field": field,
        "drones": [],
        "t": None,
        "value": None,
        "limit": None,
    }


def _from_show_error(exc: ShowError) -> list[dict[str, Any]]:
    if not exc.details:
        return [finding("structure", exc.message, exc.where or None)]
    out = []
    for d in exc.details:
        field, _, msg = d.partition(": ")
        out.append(finding("structure", d, field if msg else None))
    return out


def _fallback(data: bytes, filename: str) -> Admitted:
    try:
        show = parse_show(data, filename)
        cs = compile_show(show)
        build_graph(show.topology, cs.homes, np.asarray(cs.leader(0.0).pos))
    except ShowError as exc:
        return Admitted(None, _from_show_error(exc), "json", [])
    except SkyformError as exc:
        return Admitted(None, [finding("topology", exc.message, "topology")], "json", [])
    return Admitted(show, [], "json", [])


def admit(data: bytes, filename: str) -> Admitted:
    """Validate an upload (skyform JSON, .skyc, CSV ZIP when the engine supports them)."""
    try:
        engine = importlib.import_module("shared.admission")
        admit_bytes = engine.admit_bytes
    except (ImportError, AttributeError):
        return _fallback(data, filename)
    try:
        show, report = admit_bytes(data, filename)
    except ShowError as exc:
        return Admitted(None, _from_show_error(exc), "", [])
    findings = [f.model_dump(mode="json") for f in report.findings]
    if show is None and not any(f.get("severity") == "error" for f in findings):
        findings.append(finding("admission", "show was not admitted"))
    return Admitted(show, findings, str(report.format), list(report.notes))
