"""MQTT broker addresses: ``embedded`` or ``mqtt[s]://user:pass@host:port``.

One parser for the GCS (which may start the embedded broker) and the agents
(which connect to whatever the GCS uses). Pure: no sockets.
"""

from __future__ import annotations

from dataclasses import dataclass
from urllib.parse import parse_qs, unquote, urlsplit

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
    ca_file: str | None = None
    """with TLS: the CA certificate file the broker's certificate is checked against
    (``?ca=PATH``; None: the system's CAs)"""


def parse_mqtt(spec: str, embedded_port: int = 1884) -> BrokerUrl:
    """``embedded`` or ``mqtt://user:pass@host:port`` (``mqtts://`` for TLS, with
    ``?ca=PATH`` for a CA of the fleet's own)."""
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
    query = parse_qs(parts.query, keep_blank_values=True)
    unknown = sorted(set(query) - {"ca"})
    if unknown or len(query.get("ca", [])) > 1:
        raise ConfigError(
            f"bad query in {spec!r}", where="--mqtt", why="only ?ca=PATH (the broker's CA), once"
        )
    ca = query["ca"][0] if "ca" in query else None
    if ca is not None and (parts.scheme != "mqtts" or not ca):
        raise ConfigError(f"bad ?ca= in {spec!r}", where="--mqtt", why="a CA file, with mqtts://")
    return BrokerUrl(
        ca_file=ca,
        host=parts.hostname,
        port=port,
        username=unquote(parts.username) if parts.username else None,
        password=unquote(parts.password) if parts.password else None,
        tls=parts.scheme == "mqtts",
        embedded=False,
    )
