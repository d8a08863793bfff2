"""The GCS ↔ agent protocol over MQTT, sans-io: topic layout, payload models, ack ids.

Everything here is pure: topics are built and parsed as strings, payloads are
pydantic models encoded to and decoded from JSON bytes. The asyncio loops that
move them (``gcs.mqtt`` on the ground, ``companion.mqtt_link`` on a vehicle)
stay thin around it.

Topic layout (protocol version 1, prefix ``skyform/v1``)::

    skyform/v1/show/{show_id}            GCS → all   retained, QoS 1  the show JSON (ShowBlob)
    skyform/v1/vehicle/{sysid}/assign    GCS → one   retained, QoS 1  slot + key (Assignment)
    skyform/v1/vehicle/{sysid}/cmd       GCS → one   QoS 1            start/hold/land… (Command)
    skyform/v1/vehicle/{sysid}/ack       one → GCS   QoS 1            acknowledgement of an id (Ack)
    skyform/v1/vehicle/{sysid}/telemetry one → GCS   QoS 0            state at a few Hz (Telemetry)
    skyform/v1/vehicle/{sysid}/event     one → GCS   QoS 1            rare happenings (Event)
    skyform/v1/vehicle/{sysid}/presence  one → GCS   retained, QoS 1  online flag, will = offline
    skyform/v1/gcs/presence              GCS → all   retained, QoS 1  online flag, will = offline

Why these QoS levels: telemetry is superseded 5 times a second, so a lost
sample costs nothing and QoS 0 keeps the broker's per-message work minimal;
commands, acknowledgements, assignments and events each matter once, so they
use QoS 1 (at least once), and every receiver is idempotent on the ack id so a
duplicate does no harm. QoS 2 is not used: its extra round trip buys nothing
over "QoS 1 plus idempotent ids". Show and assignment messages are retained so
an agent that reboots or reconnects gets its job again without asking; the GCS
also re-publishes them after every (re)connect, which covers a broker that
restarted without persistence. Commands are not retained (a stale ``land``
must never fire on reconnect); the GCS re-sends them until acknowledged or the
deadline passes. Not retained is not enough: the agents' persistent sessions make
the broker queue QoS 1 commands for an agent that is offline and hand them all
over when it reconnects, minutes later maybe. So a command carries when it was
issued and when the GCS stops waiting for it (``issued_utc``, ``expires_utc``),
and an agent answers one that reaches it past ``expires_utc`` plus its clock
bound with ``ok=false, detail="expired"`` and does not run it. Both fields were
added to protocol v1 as optional: a command without them (an older GCS) never
expires, and an older agent ignores them.

With a provisioned fleet every ``cmd`` and ``assign`` payload travels sealed for its
vehicle (``shared.command_auth``: the message inside an envelope with a sequence, an
expiry and an HMAC), an assignment's neighbour key wrapped for that vehicle; the broker's
logins and topic rules are ``shared.fleet_auth``'s.

The GCS's own presence (``gcs/presence``, retained, last will offline) is what an
agent's ground link calls "connected": the broker being up is not enough, since
with an external broker a crashed GCS leaves the broker running.
"""

from __future__ import annotations

import hashlib
import re
import secrets
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from shared.show.model import MAX_COORDINATE_M

__all__ = [
    "PREFIX",
    "PROTOCOL_VERSION",
    "QOS",
    "READY_STATES",
    "START_CANCELLED",
    "Ack",
    "AgentState",
    "Assignment",
    "Command",
    "CommandKind",
    "Event",
    "Presence",
    "ShowBlob",
    "Telemetry",
    "Topics",
    "encode_show_blob",
    "new_ack_id",
    "parse_vehicle_topic",
    "show_blob_parts",
    "show_digest",
]

PROTOCOL_VERSION = 1
PREFIX = f"skyform/v{PROTOCOL_VERSION}"

Kind = Literal["show", "assign", "cmd", "ack", "telemetry", "event", "presence"]
QOS: dict[str, int] = {
    "show": 1,
    "assign": 1,
    "cmd": 1,
    "ack": 1,
    "telemetry": 0,
    "event": 1,
    "presence": 1,
}
"""QoS per message kind (see the module docstring for why)."""

CommandKind = Literal["start", "hold", "land", "rtl", "abort"]
AgentState = Literal[
    "idle",
    "loaded",
    "ready",
    "preflight",
    "armed",
    "takeoff",
    "show",
    "hold",
    "landing",
    "rtl",
    "landed",
]
READY_STATES = frozenset({"loaded", "ready"})
"""Phases in which an agent with its pre-flight checks passed may be told to start."""

START_CANCELLED = "start cancelled"
"""An agent's ack detail for a hold, land, rtl or abort that reached it between a start
and arming: it called the start off and is back to loaded, on the ground."""

SysId = Annotated[int, Field(ge=1, le=65535)]
"""Vehicle id: the MAVLink sysid (1..255) on one network; wider ids for fleets past 255."""

RGB8 = Annotated[int, Field(ge=0, le=255)]
"""One LED colour channel."""

Lat = Annotated[float, Field(ge=-90.0, le=90.0)]
Lon = Annotated[float, Field(ge=-180.0, le=180.0)]


HEX64 = Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]
"""32 bytes as lowercase hex (a SHA-256 digest, a neighbour key)."""


class _Msg(BaseModel):
    # NaN and ±Inf are not numbers an agent or the GCS can act on (a start time of NaN,
    # a position of Inf): a message carrying one is malformed, like any other.
    model_config = ConfigDict(extra="ignore", frozen=True, allow_inf_nan=False)

    v: Literal[1] = 1

    def encode(self) -> bytes:
        return self.model_dump_json().encode()


class ShowBlob(_Msg):
    """A whole admitted show, published once per show for every agent."""

    show_id: str
    sha256: HEX64 = Field(description="hex SHA-256 of the canonical show JSON")
    show: dict[str, Any] = Field(description="the skyform-show/1 document")


class Assignment(_Msg):
    """Which slot of which show a vehicle flies, and the key its neighbour link signs with."""

    id: str = Field(description="ack id")
    sysid: SysId
    show_id: str
    sha256: HEX64
    slot: Annotated[int, Field(ge=1)]
    neighbour_key: HEX64 = Field(description="hex, 32 bytes: signs agent-to-agent packets")
    key_wrapped: bool = Field(
        False,
        description="neighbour_key is wrapped with the vehicle's provisioned key "
        "(shared.command_auth.wrap_key), not in clear",
    )


class Command(_Msg):
    id: str = Field(description="ack id; agents ignore a repeat of an id they already ran")
    kind: CommandKind
    show_id: str | None = None
    at_utc: float | None = Field(None, description="start time, UTC seconds since the epoch")
    issued_utc: float | None = Field(
        None, description="when the GCS issued it (UTC s); absent from older GCSs"
    )
    expires_utc: float | None = Field(
        None,
        description="when the GCS stops re-sending it (UTC s): an agent that gets it later "
        "(plus its clock bound) acks it ok=false 'expired' and does not run it; absent: "
        "never expires (older GCSs)",
    )

    def expired(self, now_utc: float, clock_bound_s: float) -> bool:
        """True when this command arrived too late to run at ``now_utc`` (agent's clock,
        trusted to ``clock_bound_s`` against the GCS's)."""
        return self.expires_utc is not None and now_utc > self.expires_utc + clock_bound_s


class Ack(_Msg):
    id: str
    sysid: SysId
    ok: bool = True
    detail: str = ""


class Telemetry(_Msg):
    sysid: SysId
    t: float = Field(description="agent's UTC time of the sample (s)")
    state: str = Field("idle", description="agent phase: idle, loaded, ready, preflight, armed, …")
    show_id: str | None = None
    slot: int | None = None
    pos: tuple[float, float, float] | None = Field(
        None, description="the loaded show's frame: x along its axis, y right of it, z up (m)"
    )
    battery: float | None = Field(None, description="state of charge 0..1")
    clock_offset_ms: float | None = Field(None, description="agent clock minus reference (ms)")
    clock_lag_allowed_ms: float | None = Field(
        None,
        ge=0.0,
        le=1000.0,
        description="how far the reference (the autopilot's UTC) may lag the agent's clock "
        "beyond the bound, as the agent allows it (ArduPilot's GNSS time: 250 ms); absent: 0",
    )
    link_quality: float | None = Field(None, description="0..1")
    preflight_ok: bool = False
    preflight: str | None = Field(
        None,
        max_length=300,
        description="which pre-flight check fails and why, while preflight_ok is false "
        "(absent from agents that do not report it)",
    )
    led: tuple[RGB8, RGB8, RGB8] | None = Field(
        None,
        description="live LED colour (r, g, b): what the vehicle reports, else what the agent "
        "last commanded; absent from agents that predate it",
    )
    geo: tuple[Lat, Lon, float] | None = Field(
        None,
        description="where the vehicle is on the globe: latitude, longitude [deg], altitude "
        "AMSL [m], from its autopilot; known before any show is loaded, so the GCS assigns "
        "slots from it (pos is in a loaded show's frame only)",
    )
    assign_id: str | None = Field(
        None,
        description="ack id of the assignment the agent last loaded (the GCS starts a show "
        "only on vehicles that acknowledged its current one); absent from older agents",
    )

    def out_of_range(self) -> str | None:
        """Why this sample lies outside the documented ranges, or None when it does not.

        battery and link_quality 0..1, slot ≥ 1, every coordinate of ``pos`` and the
        altitude of ``geo`` within ±MAX_COORDINATE_M (100 km). The GCS drops such a sample
        (a battery of 1e308 served as a state of charge, a position the assignment cannot
        place); the model itself takes them, so an agent never fails to build its own
        report from what its autopilot says.
        """
        # plain comparisons: this runs on every sample (thousands a second)
        b, q, p, g = self.battery, self.link_quality, self.pos, self.geo
        if b is not None and not 0.0 <= b <= 1.0:
            return f"battery {b:g} not in 0..1"
        if q is not None and not 0.0 <= q <= 1.0:
            return f"link_quality {q:g} not in 0..1"
        if self.slot is not None and self.slot < 1:
            return f"slot {self.slot} not ≥ 1"
        m = MAX_COORDINATE_M
        if p is not None and not (-m <= p[0] <= m and -m <= p[1] <= m and -m <= p[2] <= m):
            return f"pos {list(p)} beyond ±{m:g} m"
        if g is not None and not -m <= g[2] <= m:
            return f"geo altitude {g[2]:g} m beyond ±{m:g} m"
        return None


class Event(_Msg):
    sysid: SysId
    t: float
    kind: str
    detail: str = ""


class Presence(_Msg):
    online: bool
    sysid: int | None = None


class Topics:
    """Topic strings of protocol v1 (all static)."""

    gcs_presence = f"{PREFIX}/gcs/presence"

    @staticmethod
    def show(show_id: str) -> str:
        return f"{PREFIX}/show/{show_id}"

    @staticmethod
    def vehicle(sysid: int, kind: Kind) -> str:
        return f"{PREFIX}/vehicle/{sysid}/{kind}"

    @staticmethod
    def all_vehicles(kind: Kind) -> str:
        return f"{PREFIX}/vehicle/+/{kind}"


def parse_vehicle_topic(topic: str) -> tuple[int, str] | None:
    """``skyform/v1/vehicle/7/ack`` → (7, "ack"); None for anything else."""
    parts = topic.split("/")
    if len(parts) != 5 or f"{parts[0]}/{parts[1]}" != PREFIX or parts[2] != "vehicle":
        return None
    try:
        sysid = int(parts[3])
    except ValueError:
        return None
    return sysid, parts[4]


def new_ack_id(kind: str, token: str | None = None) -> str:
    """A fresh acknowledgement id such as ``land-3f9c2a1b0d4e``."""
    return f"{kind}-{token or secrets.token_hex(6)}"


def show_digest(canonical_json: bytes) -> str:
    return hashlib.sha256(canonical_json).hexdigest()


_BLOB_HEAD = re.compile(rb'\{"v":1,"show_id":"([^"\\]{1,200})","sha256":"([0-9a-f]{64})","show":')


def encode_show_blob(show_id: str, sha: str, canonical: bytes) -> bytes:
    """A :class:`ShowBlob` built by hand, so a large show is not decoded and re-encoded."""
    return b'{"v":1,"show_id":"%s","sha256":"%s","show":%s}' % (
        show_id.encode(),
        sha.encode(),
        canonical,
    )


def show_blob_parts(payload: bytes) -> tuple[str, str, bytes] | None:
    """(show id, claimed digest, the canonical show bytes) of a blob as
    :func:`encode_show_blob` writes it; None for anything else. The digest of those
    bytes is what an assignment names."""
    m = _BLOB_HEAD.match(payload)
    if m is None or not payload.endswith(b"}"):
        return None
    return m.group(1).decode(), m.group(2).decode(), payload[m.end() : -1]
