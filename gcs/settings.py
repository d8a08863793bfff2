"""GCS settings: one frozen object the CLI builds and the app factory reads."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlsplit

from shared.errors import ConfigError

__all__ = ["BrokerUrl", "Settings", "parse_mqtt"]


@dataclass(frozen=True)
class BrokerUrl:
    """Where the MQTT broker is (``embedded`` means: start one in this process)."""

    host: str = "127.0.0.1"
    port: int = 1884
    username: str | None = None
    password: str | None = None
    tls: bool = False
    embedded: bool = True


def parse_mqtt(spec: str, embedded_port: int = 1884) -> BrokerUrl:
    """``embedded`` or ``mqtt://user:pass@host:port`` (``mqtts://`` for TLS)."""
    if spec == "embedded":
        return BrokerUrl(port=embedded_port, embedded=True)
    parts = urlsplit(spec)
    if parts.scheme not in {"mqtt", "mqtts"} or not parts.hostname:
        raise ConfigError(
            f"bad broker {spec!r}", where="--mqtt", why="embedded or mqtt://user:pass@host:port"
        )
    try:
        port = parts.port or (8883 if parts.scheme == "mqtts" else 1883)
    except ValueError:
        raise ConfigError(f"bad port in {spec!r}", where="--mqtt", why="1..65535") from None
    return BrokerUrl(
        host=parts.hostname,
        port=port,
        username=unquote(parts.username) if parts.username else None,
        password=unquote(parts.password) if parts.password else None,
        tls=parts.scheme == "mqtts",
        embedded=False,
    )


@dataclass(frozen=True)
class Settings:
    db: Path = Path("skyform-gcs.sqlite")
    mqtt: BrokerUrl = field(default_factory=BrokerUrl)
    token: str = ""
    """Bearer token; mutating endpoints always need it."""
    open_reads: bool = False
    """Serve GET endpoints and the telemetry socket without the token."""
    max_upload_bytes: int = 64 * 1024 * 1024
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
