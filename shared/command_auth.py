"""End-to-end authenticity of what the GCS sends one vehicle (sans-io, no clock read).

Every command and assignment the GCS publishes to a vehicle is sealed with that
vehicle's provisioned key (32 bytes, shared by the GCS and that vehicle only):
HMAC-SHA256 over the topic, a sequence number, an expiry and the message itself. The
agent opens it before acting, so neither the broker nor anyone holding broker
credentials (a vehicle's, or an administrator's) can command a vehicle: a forged seal
is refused, so is a sequence number at or below the last one taken on that topic (a
replay; the very last message again is a duplicate, which the protocol's ack ids make
harmless) and a seal past its expiry (plus the agent's clock bound).

Wire form, JSON::

    {"sealed": 1, "seq": S, "exp_ms": E, "body": "<the message JSON>", "mac": "<hex>"}

``mac = HMAC-SHA256(mac_key, "skyform-seal/1\\0" topic "\\0" S "\\0" E "\\0" body)`` with
``mac_key = HMAC-SHA256(vehicle_key, "skyform mac")``. The GCS draws S as microseconds of
UTC, at least one more than its last, so it rises across GCS restarts.

The neighbour key in an assignment is wrapped for its vehicle:
``neighbour_key XOR HMAC-SHA256(wrap_key, assignment id)`` with
``wrap_key = HMAC-SHA256(vehicle_key, "skyform wrap")``; each load draws a new
neighbour key and a new assignment id, so no pad is used twice.
"""

from __future__ import annotations

import hashlib
import hmac
import json
from dataclasses import dataclass, field

__all__ = [
    "KEY_BYTES",
    "Opener",
    "SealError",
    "Sealer",
    "seal",
    "unwrap_key",
    "wrap_key",
]

KEY_BYTES = 32
_TAG = b"skyform-seal/1\0"


class SealError(ValueError):
    """Why a sealed message was refused: ``reason`` is one of "not sealed", "malformed",
    "bad seal", "replayed", "expired"."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def _subkey(key: bytes, label: bytes) -> bytes:
    if len(key) != KEY_BYTES:
        raise ValueError(f"a vehicle key is {KEY_BYTES} bytes, not {len(key)}")
    return hmac.new(key, label, hashlib.sha256).digest()


def _mac(mac_key: bytes, topic: str, seq: int, exp_ms: int, body: str) -> str:
    msg = b"%s%s\0%d\0%d\0%s" % (_TAG, topic.encode(), seq, exp_ms, body.encode())
    return hmac.new(mac_key, msg, hashlib.sha256).hexdigest()


def seal(key: bytes, topic: str, body: bytes, seq: int, expires_utc: float) -> bytes:
    """``body`` (UTF-8 JSON) sealed for ``topic`` with sequence ``seq``, valid to
    ``expires_utc`` (UTC [s])."""
    text = body.decode()
    exp_ms = int(expires_utc * 1000)
    mac = _mac(_subkey(key, b"skyform mac"), topic, seq, exp_ms, text)
    return json.dumps(
        {"sealed": 1, "seq": seq, "exp_ms": exp_ms, "body": text, "mac": mac},
        separators=(",", ":"),
    ).encode()


@dataclass
class Sealer:
    """The GCS side: per-vehicle keys, one rising sequence for all."""

    keys: dict[int, bytes]
    last_seq: int = 0

    def seal(self, sysid: int, topic: str, body: bytes, now_utc: float, valid_s: float) -> bytes:
        """``body`` sealed for vehicle ``sysid``; KeyError when it has no key."""
        key = self.keys[sysid]
        self.last_seq = max(self.last_seq + 1, int(now_utc * 1e6))
        return seal(key, topic, body, self.last_seq, now_utc + valid_s)


@dataclass
class Opener:
    """The agent side: one vehicle's key and the last sequence taken per topic."""

    key: bytes
    clock_bound_s: float = 2.0
    _last: dict[str, tuple[int, str]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._mac_key = _subkey(self.key, b"skyform mac")

    def open(self, topic: str, payload: bytes, now_utc: float) -> bytes:
        """The message inside ``payload`` if its seal is good, fresh and new on ``topic``
        (the last one again passes: a duplicate); SealError otherwise."""
        try:
            env = json.loads(payload)
        except ValueError:
            raise SealError("not sealed", "not JSON") from None
        if not isinstance(env, dict) or env.get("sealed") != 1:
            raise SealError("not sealed")
        seq, exp_ms, body, mac = env.get("seq"), env.get("exp_ms"), env.get("body"), env.get("mac")
        if not (
            type(seq) is int
            and type(exp_ms) is int
            and isinstance(body, str)
            and isinstance(mac, str)
        ):
            raise SealError("malformed", "seq, exp_ms, body and mac wanted")
        want = _mac(self._mac_key, topic, seq, exp_ms, body)
        if not hmac.compare_digest(want, mac):
            raise SealError("bad seal")
        last = self._last.get(topic)
        if last is not None and (seq < last[0] or (seq == last[0] and mac != last[1])):
            raise SealError("replayed", f"sequence {seq}, last taken {last[0]}")
        if now_utc * 1000 > exp_ms + self.clock_bound_s * 1000:
            raise SealError("expired", f"{now_utc - exp_ms / 1000:.1f} s ago")
        self._last[topic] = (seq, mac)
        return body.encode()


def _pad(key: bytes, assign_id: str) -> bytes:
    return hmac.new(_subkey(key, b"skyform wrap"), assign_id.encode(), hashlib.sha256).digest()


def wrap_key(key: bytes, assign_id: str, neighbour_key: bytes) -> bytes:
    """``neighbour_key`` (32 bytes) wrapped for the vehicle whose key is ``key``."""
    if len(neighbour_key) != KEY_BYTES:
        raise ValueError(f"a neighbour key is {KEY_BYTES} bytes, not {len(neighbour_key)}")
    return bytes(a ^ b for a, b in zip(neighbour_key, _pad(key, assign_id), strict=True))


unwrap_key = wrap_key  # XOR with the same pad
