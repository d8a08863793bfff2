"""Request and response bodies of the REST API."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gcs.acks import Delivery

__all__ = [
    "DeliveryOut",
    "LoadRequest",
    "LoadResult",
    "Preview",
    "ShowOut",
    "StartRequest",
    "StartResult",
]


class ShowOut(BaseModel):
    id: str
    name: str
    drones: int
    duration: float
    created: float
    filename: str
    sha256: str
    format: str = ""
    warnings: list[dict[str, Any]] = []
    notes: list[str] = []
    loaded: bool = False


class DeliveryOut(BaseModel):
    complete: bool
    acked: list[int]
    refused: dict[str, str]
    missing: list[int] = Field(description="vehicles that did not answer before the deadline")
    attempts: int

    @classmethod
    def of(cls, d: Delivery) -> DeliveryOut:
        return cls(
            complete=d.complete,
            acked=d.acked,
            refused={str(k): v for k, v in d.refused.items()},
            missing=d.missing,
            attempts=d.attempts,
        )


class LoadRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    assignment: dict[Annotated[int, Field(ge=1)], Annotated[int, Field(ge=1, le=65535)]] | None = (
        Field(None, description="slot → sysid; omitted: automatic minimum-distance assignment")
    )


class LoadResult(BaseModel):
    show_id: str
    assignment: dict[str, int]
    delivery: DeliveryOut


class StartRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    at: datetime | None = Field(None, description="UTC start time (ISO 8601 with offset)")
    in_s: Annotated[float, Field(gt=0, le=86400)] | None = Field(None, description="start in s")

    @model_validator(mode="after")
    def _one(self) -> StartRequest:
        if (self.at is None) == (self.in_s is None):
            raise ValueError("give exactly one of 'at' and 'in_s'")
        if self.at is not None and self.at.tzinfo is None:
            raise ValueError("'at' needs a UTC offset, e.g. 2025-06-01T21:00:00Z")
        return self


class StartResult(BaseModel):
    show_id: str
    start_at: float = Field(description="UTC seconds since the epoch")
    delivery: DeliveryOut


class Preview(BaseModel):
    show_id: str
    t: list[float]
    pos: list[list[list[float]]] = Field(
        description="[frame][drone] = [x, y, z] (m, the show frame: x north or along the "
        "origin heading, y to its right, z up)"
    )
    colors: list[list[list[int]]] = Field(description="[frame][drone] = [r, g, b]")
