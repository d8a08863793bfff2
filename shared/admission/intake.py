"""``admit_bytes``: format detection, import and admission that never raise on bad input."""

from __future__ import annotations

import re
from collections.abc import Callable

from shared.admission.engine import admit
from shared.admission.findings import AdmissionConfig, AdmissionReport, Finding
from shared.errors import ShowError
from shared.importers import Imported, import_files, import_show
from shared.show.model import Show

__all__ = ["admit_bytes", "admit_files", "report_from_error"]

_FIELD = re.compile(r"^([A-Za-z_][\w.\[\]]*): ")

# Failures a malformed upload can still provoke deep inside numpy/pydantic; each is
# reported as a finding so the GCS never sees a traceback from someone's file.
_BAD_INPUT = (
    ValueError,
    TypeError,
    KeyError,
    IndexError,
    OverflowError,
    MemoryError,
    RecursionError,
    ZeroDivisionError,
)


def report_from_error(exc: ShowError, source: str) -> AdmissionReport:
    """A rejecting report: one structure finding per problem the error lists."""
    findings: list[Finding] = []
    for d in exc.details:
        m = _FIELD.match(d)
        findings.append(
            Finding(severity="error", rule="structure", message=d, field=m.group(1) if m else None)
        )
    if not findings:
        findings.append(Finding(severity="error", rule="structure.unreadable", message=exc.message))
    return AdmissionReport.from_findings(findings, source=source)


def _run(
    imp: Imported, cfg: AdmissionConfig | None, source: str
) -> tuple[Show | None, AdmissionReport]:
    rep = admit(imp.show, cfg, source=source, fmt=imp.format)
    if imp.notes:
        rep = rep.model_copy(update={"notes": [*rep.notes, *imp.notes]})
    return imp.show, rep


def admit_bytes(
    data: bytes, filename: str, config: AdmissionConfig | None = None
) -> tuple[Show | None, AdmissionReport]:
    """Detect the format (skyform JSON, .skyc, CSV ZIP), import and admit.

    Never raises on bad input: unreadable or invalid files give ``(None, report)``
    with error findings; ``report.admitted`` tells whether the show may fly.
    """
    return _import_and_run(lambda: import_show(data, filename), config, filename)


def _import_and_run(
    load: Callable[[], Imported], config: AdmissionConfig | None, source: str
) -> tuple[Show | None, AdmissionReport]:
    """Import with ``load``; an import failure becomes a report, never an exception."""
    try:
        imp = load()
    except ShowError as exc:
        return None, report_from_error(exc, source)
    except _BAD_INPUT as exc:
        err = ShowError(
            "could not import the show", where=source, why=f"{type(exc).__name__}: {exc}"
        )
        return None, report_from_error(err, source)
    return _run(imp, config, source)


def admit_files(
    files: dict[str, bytes], source: str, config: AdmissionConfig | None = None
) -> tuple[Show | None, AdmissionReport]:
    """Like :func:`admit_bytes` for a folder of Skybrush CSV files (name → bytes)."""
    return _import_and_run(lambda: import_files(files, source), config, source)
