"""GCS settings: one frozen object the CLI builds and the app factory reads."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from shared.broker_url import BrokerUrl, parse_mqtt
from shared.credentials import FleetSecrets

__all__ = ["BrokerUrl", "Settings", "parse_mqtt"]


@dataclass(frozen=True)
class Settings:
    db: Path = Path("skyform-gcs.sqlite")
    mqtt: BrokerUrl = field(default_factory=BrokerUrl)
    token: str = ""
    """Bearer token; mutating endpoints always need it."""
    open_reads: bool = False
    """Serve GET endpoints and the telemetry socket without the token."""
    max_upload_bytes: int = 64 * 1024 * 1024
    upload_idle_s: float = 30.0
    """An upload whose body stops arriving for this long is refused (408), so a client
    that went away mid-upload (a dropped link) does not hold its request for ever."""
    cors_origins: tuple[str, ...] = ()
    ack_timeout_s: float = 5.0
    """Deadline for every agent to acknowledge a load or a command."""
    retry_s: float = 1.0
    """Re-send interval for unacknowledged messages."""
    clock_bound_ms: float = 50.0
    """Largest |clock offset| an agent may have at start."""
    stale_s: float = 3.0
    """An agent silent for this long is not ready."""
    telemetry_hz: float = 4.0
    client_id: str = "skyform-gcs"
    broker_listen: tuple[str, int, str | None, str | None] | None = None
    """The embedded broker's field listener: (host, port, certfile, keyfile), TLS where the
    files are given; the GCS itself connects to ``mqtt`` (loopback). None: ``mqtt`` only."""
    fleet: FleetSecrets | None = None
    """Provisioned logins and keys: the embedded broker takes only these logins and holds
    them to the fleet's topic rules, and every command and assignment is sealed for its
    vehicle. None: an open broker and unsealed messages (a bench, a test)."""
    seal_valid_s: float = 30.0
    """How long a sealed command stays valid (its delivery re-seals each re-send)."""
    assign_valid_s: float = 86400.0
    """How long a sealed assignment stays valid (retained: re-sealed on each GCS connect)."""
