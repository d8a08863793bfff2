"""Show admission: one engine for ``skyform validate`` and the GCS upload.

``admit(show)`` runs every rule on a parsed show; ``admit_bytes(data, filename)``
detects the format (skyform JSON, Skybrush ``.skyc``, Skybrush CSV ZIP),
imports, and never raises on bad input: problems become error findings.
"""

from shared.admission.engine import admit
from shared.admission.findings import AdmissionConfig, AdmissionReport, Finding, Severity
from shared.admission.intake import admit_bytes, admit_files

__all__ = [
    "AdmissionConfig",
    "AdmissionReport",
    "Finding",
    "Severity",
    "admit",
    "admit_bytes",
    "admit_files",
]
