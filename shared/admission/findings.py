"""What admission reports: findings (one per rule breach or near-breach) and the verdict.

A finding names its rule id, the drone slots involved (1..N), the show time t
(s from show start), the measured value and the limit it was held against, in
the rule's units (m, m/s, m/s², s). Errors reject the show; warnings are kept
with it. ``t``, ``value`` and ``limit`` are finite or null: JSON has no
infinity, and a value that overflowed (a degenerate show) is null while the
message still says ``inf``.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

__all__ = ["AdmissionConfig", "AdmissionReport", "Finding", "Severity"]

Severity = Literal["error", "warning"]


class Finding(BaseModel):
    """One rule outcome worth telling the operator about."""

    model_config = ConfigDict(frozen=True)

    severity: Severity
    rule: str = Field(description="rule id, e.g. 'kinematics.speed_xy'")
    message: str
    field: str | None = Field(
        default=None, description="show-file field path, for structure findings"
    )
    drones: list[int] = Field(default_factory=list, description="drone slots (1..N)")
    t: float | None = Field(default=None, description="show time of the worst case (s)")
    value: float | None = Field(default=None, description="measured value, in the rule's unit")
    limit: float | None = Field(default=None, description="limit the value was held against")
    count: int = Field(
        default=1, description="how many samples/pairs breached (worst one reported)"
    )

    @field_validator("t", "value", "limit")
    @classmethod
    def _finite_or_null(cls, v: float | None) -> float | None:
        # an inf here made the report unencodable: a 500 from the GCS, `Infinity` from
        # `skyform validate --json`
        return v if v is None or math.isfinite(v) else None


class AdmissionConfig(BaseModel):
    """Knobs of the admission rules that are not in the show file itself."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    sample_dt: Annotated[float, Field(gt=0, le=1.0)] = 0.1
    """Kinematics / separation sampling period (s)."""
    headroom: Annotated[float, Field(gt=0, le=1.0)] = 0.8
    """Warn when a planned speed/acceleration uses more than this fraction of its limit."""
    geofence_margin: Annotated[float, Field(ge=0)] = 2.0
    """Required horizontal distance (m) of every drone inside the geofence edge."""
    ground_height: Annotated[float, Field(gt=0)] = 0.5
    """Below this height (m, z up) a drone counts as on the ground: separation ignores it."""
    home_tolerance: Annotated[float, Field(gt=0)] = 1.0
    """Takeoff/landing: horizontal distance (m) allowed between the end point and the home."""
    ground_tolerance: Annotated[float, Field(gt=0)] = 0.2
    """Takeoff/landing: |z| (m) allowed at t = 0 and at the end for 'on the ground'."""
    ground_spacing: Annotated[float, Field(gt=0)] = 0.8
    """Takeoff/landing: least horizontal distance (m) between two homes, and between two
    drones' touchdown points (operators place drones about 1 m apart on the ground)."""
    battery_endurance: Annotated[float, Field(gt=0)] = 900.0
    """Flight time (s) one battery gives; a longer airborne time rejects the show."""
    battery_reserve: Annotated[float, Field(gt=0, le=1.0)] = 0.8
    """Warn when the airborne time exceeds this fraction of the endurance."""
    max_pairs_reported: Annotated[int, Field(ge=1)] = 10


class AdmissionReport(BaseModel):
    """The verdict: ``admitted`` is true iff there is no error finding."""

    model_config = ConfigDict(frozen=True)

    admitted: bool
    findings: list[Finding]
    name: str | None = None
    drones: int | None = None
    duration: float | None = Field(default=None, description="s")
    source: str = ""
    format: str = Field(
        default="", description="detected input format: json, skyc, csv-zip, csv-dir"
    )
    notes: list[str] = Field(
        default_factory=list, description="import remarks (e.g. light opcodes skipped)"
    )

    @property
    def errors(self) -> list[Finding]:
        return [f for f in self.findings if f.severity == "error"]

    @property
    def warnings(self) -> list[Finding]:
        return [f for f in self.findings if f.severity == "warning"]

    @classmethod
    def from_findings(cls, findings: list[Finding], **kw: object) -> AdmissionReport:
        ok = not any(f.severity == "error" for f in findings)
        return cls.model_validate({"admitted": ok, "findings": findings, **kw})
