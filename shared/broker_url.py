"""MQTT broker addresses: ``embedded`` or ``mqtt[s]://user:pass@host:port``.

One parser for the GCS (which may start the embedded broker) and the agents
(which connect to whatever the GCS uses). Pure: no sockets.
"""

from __future__ import annotations

from dataclasses import dataclass
from urllib.parse import unquote, urlsplit

from shared.errors import ConfigError

__all__ = ["BrokerUrl", "parse_mqtt"]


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
