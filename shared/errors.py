"""Typed errors for the whole project.

Every error a user can trigger carries *what* went wrong, *where* (a field path,
a file, a drone slot, a time) and *why* (the rule or limit), so that the CLI,
the GCS and the agent can report it without a traceback.
"""

from __future__ import annotations

__all__ = ["ConfigError", "Refusal", "ShowError", "SkyformError", "TopologyError"]


class SkyformError(Exception):
    """Base class of every error Skyform raises on purpose."""

    def __init__(self, what: str, *, where: str = "", why: str = "") -> None:
        self.what = what
        self.where = where
        self.why = why
        super().__init__(self.message)

    @property
    def message(self) -> str:
        parts = [self.what]
        if self.where:
            parts.append(f"at {self.where}")
        if self.why:
            parts.append(f"({self.why})")
        return " ".join(parts)


class ShowError(SkyformError):
    """A show file is unreadable or violates the show model.

    ``details`` lists every problem found, each naming its field path.
    """

    def __init__(
        self, what: str, *, where: str = "", why: str = "", details: list[str] | None = None
    ) -> None:
        self.details = list(details or [])
        super().__init__(what, where=where, why=why)

    @property
    def message(self) -> str:
        base = super().message
        if not self.details:
            return base
        return base + "\n" + "\n".join(f"  - {d}" for d in self.details)


class TopologyError(SkyformError):
    """A communication graph does not connect every drone to the leader."""


class ConfigError(SkyformError):
    """A command-line option or spec string is malformed."""


class Refusal(SkyformError):
    """A well-formed request refused at run time by the state of the world: a start the GCS
    will not give, a clock too far off, an autopilot that is not ready, a port in use.
    Retrying later, or after fixing the named condition, can succeed; rewriting the
    command line cannot (that is a :class:`ConfigError`)."""
