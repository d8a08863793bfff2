"""Admit an uploaded show through the admission engine (``shared.admission``).

Returns the validated show with its typed findings, so the API does not depend on which
format the upload came in.
"""

from __future__ import annotations

from dataclasses import dataclass

from shared.admission import Finding, admit_bytes
from shared.errors import ShowError
from shared.show import Show

__all__ = ["Admitted", "Finding", "admit", "finding"]


@dataclass(frozen=True)
class Admitted:
    show: Show | None
    findings: list[Finding]
    format: str
    notes: list[str]

    @property
    def errors(self) -> list[Finding]:
        return [f for f in self.findings if f.severity == "error"]

    @property
    def warnings(self) -> list[Finding]:
        return [f for f in self.findings if f.severity != "error"]


def finding(rule: str, message: str, field: str | None = None) -> Finding:
    """One error finding, as the admission report gives them (the API's 422 bodies)."""
    return Finding(severity="error", rule=rule, message=message, field=field)


def _from_show_error(exc: ShowError) -> list[Finding]:
    if not exc.details:
        return [finding("structure", exc.message, exc.where or None)]
    out = []
    for d in exc.details:
        field, _, msg = d.partition(": ")
        out.append(finding("structure", d, field if msg else None))
    return out


def admit(data: bytes, filename: str) -> Admitted:
    """Validate an upload (skyform JSON, Skybrush ``.skyc``, Skybrush CSV ZIP)."""
    try:
        show, report = admit_bytes(data, filename)
    except ShowError as exc:
        return Admitted(None, _from_show_error(exc), "", [])
    findings = list(report.findings)
    if show is None and not any(f.severity == "error" for f in findings):
        findings.append(finding("admission", "show was not admitted"))
    return Admitted(show, findings, str(report.format), list(report.notes))
