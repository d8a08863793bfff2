"""Request and response bodies of the REST API."""

from __future__ import annotations

import time
from datetime import datetime
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema, model_validator

from gcs.acks import Delivery
from gcs.store import ShowRecord

__all__ = [
    "MAX_START_LEAD_S",
    "DeliveryOut",
    "LoadRequest",
    "LoadResult",
    "Preview",
    "Samples",
    "ShowOut",
    "StartRequest",
    "StartResult",
]


class ShowOut(ShowRecord):
    loaded: bool = False

    @classmethod
    def of(cls, rec: ShowRecord, loaded_id: str | None) -> ShowOut:
        """``rec`` as the API lists it: ``loaded`` when it is the fleet's loaded show."""
        return cls(**dict(rec), loaded=rec.id == loaded_id)


class DeliveryOut(BaseModel):
    complete: bool
    acked: list[int]
    refused: dict[str, str]
    missing: list[int] = Field(description="vehicles that did not answer before the deadline")
    cancelled: list[int] = Field(
        [],
        description="vehicles it was no longer sent to before they answered: a hold, land, "
        "rtl or abort for them overtook it (a start, or an earlier hold, land, rtl or abort)",
    )
    attempts: int

    @classmethod
    def of(cls, d: Delivery) -> DeliveryOut:
        return cls(
            complete=d.complete,
            acked=d.acked,
            refused={str(k): v for k, v in d.refused.items()},
            missing=d.missing,
            cancelled=d.cancelled,
            attempts=d.attempts,
        )


class LoadRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    assignment: dict[Annotated[int, Field(ge=1)], Annotated[int, Field(ge=1, le=65535)]] | None = (
        Field(
            None,
            description="slot → sysid; omitted: automatic minimum-distance assignment",
            json_schema_extra={"propertyNames": {"pattern": "^[1-9][0-9]*$"}},
        )
    )


class LoadResult(BaseModel):
    show_id: str
    assignment: dict[str, int]
    delivery: DeliveryOut


MAX_START_LEAD_S = 86400.0
"""How far ahead a start may be set (24 h): a typo in the year must not arm a show that
locks the GCS out of every other show until its far-off end."""


class StartRequest(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={  # exactly one of the two, as _one checks
            "oneOf": [
                {"required": ["at"], "not": {"required": ["in_s"]}},
                {"required": ["in_s"], "not": {"required": ["at"]}},
            ]
        },
    )
    # absent, never null: the schema says so (WithJsonSchema), _one checks it
    at: Annotated[datetime | None, WithJsonSchema({"type": "string", "format": "date-time"})] = (
        Field(None, description="UTC start time (ISO 8601 with offset), at most 24 h ahead")
    )
    in_s: Annotated[
        Annotated[float, Field(gt=0, le=MAX_START_LEAD_S, allow_inf_nan=False)] | None,
        WithJsonSchema({"type": "number", "exclusiveMinimum": 0, "maximum": MAX_START_LEAD_S}),
    ] = Field(None, description="start in s")

    @model_validator(mode="after")
    def _one(self) -> StartRequest:
        if (self.at is None) == (self.in_s is None):
            raise ValueError("give exactly one of 'at' and 'in_s'")
        if self.at is not None:
            if self.at.tzinfo is None:
                raise ValueError("'at' needs a UTC offset, e.g. 2025-06-01T21:00:00Z")
            if self.at.timestamp() > time.time() + MAX_START_LEAD_S:
                raise ValueError(
                    f"'at' is more than 24 h ahead ({self.at.isoformat()}); a start is set "
                    "at most 24 h in advance"
                )
        return self


class StartResult(BaseModel):
    show_id: str
    start_at: float = Field(description="UTC seconds since the epoch")
    delivery: DeliveryOut


class Samples(BaseModel):
    """A show sampled at evenly spaced times."""

    t: list[float] = Field(description="s from the show's start")
    pos: list[list[list[float]]] = Field(
        description="[frame][drone] = [x, y, z] (m, the show frame: x north or along the "
        "origin heading, y to its right, z up)"
    )
    colors: list[list[list[int]]] = Field(description="[frame][drone] = [r, g, b]")


class Preview(Samples):
    """A stored show's samples."""

    show_id: str


class ErrorOut(BaseModel):
    """The body of a 404 (``"not found: …"``) or 409 (``{"message": …, …}``)."""

    detail: Any


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The error replies a route documents in the OpenAPI schema."""
    why = {
        401: "missing or wrong bearer token",
        408: "the body stopped arriving",
        404: "no such show or vehicle",
        409: "the fleet's state does not allow it now (the detail says why)",
        422: "the request or the show breaks a rule (each finding, or the schema's errors)",
    }
    return {c: {"model": ErrorOut, "description": why[c]} for c in codes}
