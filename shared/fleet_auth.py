"""Who may do what on the fleet's MQTT broker: identities, topic ACLs, password hashes.

Sans-io. One table of rules (:func:`rules`) serves both brokers: the embedded amqtt
broker asks :func:`permitted` for every connect, subscribe, publish and delivery, and
:func:`mosquitto_acl` writes the same rules as a Mosquitto ``acl_file``.

Identities: the GCS is ``gcs``; vehicle N is ``vehicle-N``. Anyone else, anonymous
clients included, may do nothing. Rules (``skyform/v1`` prefix)::

    gcs          read and write  skyform/v1/#
    vehicle-N    write           vehicle/N/telemetry, vehicle/N/ack, vehicle/N/event,
                                 vehicle/N/presence
                 read            vehicle/N/cmd, vehicle/N/assign, show/+, gcs/presence

So a vehicle's credentials cannot publish another's telemetry, read another's commands
or publish any command, assignment or show: only the GCS does.

Passwords are stored as Mosquitto 2.0 writes them (``$7$``: PBKDF2-HMAC-SHA512, base64
salt and hash), so one password file serves both brokers.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import hmac
from collections.abc import Mapping
from typing import Literal

from shared.fleet_protocol import PREFIX

__all__ = [
    "GCS_USER",
    "Access",
    "Action",
    "hash_password",
    "mosquitto_acl",
    "mosquitto_passwords",
    "permitted",
    "rules",
    "sysid_of_user",
    "vehicle_user",
    "verify_password",
]

GCS_USER = "gcs"
Action = Literal["publish", "subscribe", "receive"]
Access = Literal["read", "write", "readwrite"]

_VEHICLE_WRITES = ("telemetry", "ack", "event", "presence")
_VEHICLE_READS = ("cmd", "assign")
PBKDF2_ITERATIONS = 1000  # passwords are random 24-byte tokens: the hash guards no guessable secret


def vehicle_user(sysid: int) -> str:
    return f"vehicle-{sysid}"


def sysid_of_user(user: str) -> int | None:
    """``vehicle-7`` → 7; None for any other name."""
    head, _, num = user.partition("-")
    if head != "vehicle" or not num.isdigit() or num != str(int(num)):
        return None
    sysid = int(num)
    return sysid if 1 <= sysid <= 255 else None


@functools.lru_cache(maxsize=1024)
def rules(user: str | None) -> tuple[tuple[Access, str], ...]:
    """The topic filters ``user`` may read (subscribe, receive) and write (publish)."""
    if user == GCS_USER:
        return (("readwrite", f"{PREFIX}/#"),)
    sysid = sysid_of_user(user) if user is not None else None
    if sysid is None:
        return ()
    me = f"{PREFIX}/vehicle/{sysid}"
    out: list[tuple[Access, str]] = [("write", f"{me}/{k}") for k in _VEHICLE_WRITES]
    out += [("read", f"{me}/{k}") for k in _VEHICLE_READS]
    out += [("read", f"{PREFIX}/show/+"), ("read", f"{PREFIX}/gcs/presence")]
    return tuple(out)


def _covers(allowed: str, wanted: str) -> bool:
    """Whether every topic the filter ``wanted`` matches is matched by ``allowed`` (a
    plain topic is a filter that matches itself)."""
    a, w = allowed.split("/"), wanted.split("/")
    for i, level in enumerate(a):
        if level == "#":
            return True
        if i >= len(w) or w[i] == "#":
            return False
        if level != "+" and level != w[i]:
            return False
    return len(a) == len(w)


def permitted(user: str | None, action: Action, topic: str) -> bool:
    """Whether ``user`` may publish to ``topic``, subscribe to the filter ``topic``, or
    be handed a message published to ``topic``."""
    need = "write" if action == "publish" else "read"
    return any(
        (access == need or access == "readwrite") and _covers(pattern, topic)
        for access, pattern in rules(user)
    )


def hash_password(password: str, salt: bytes, iterations: int = PBKDF2_ITERATIONS) -> str:
    """Mosquitto 2.0's ``$7$`` hash of ``password`` with ``salt`` (12 bytes as it draws)."""
    h = hashlib.pbkdf2_hmac("sha512", password.encode(), salt, iterations, 64)
    return f"$7${iterations}${base64.b64encode(salt).decode()}${base64.b64encode(h).decode()}"


def verify_password(password: str, hashed: str) -> bool:
    """Whether ``password`` matches a ``$7$`` hash (False for anything malformed)."""
    parts = hashed.split("$")
    if len(parts) != 5 or parts[:2] != ["", "7"] or not parts[2].isdigit():
        return False
    iterations = int(parts[2])
    if not 1 <= iterations <= 1_000_000:
        return False
    try:
        salt = base64.b64decode(parts[3], validate=True)
        want = base64.b64decode(parts[4], validate=True)
    except ValueError:
        return False
    got = hashlib.pbkdf2_hmac("sha512", password.encode(), salt, iterations, len(want) or 64)
    return hmac.compare_digest(got, want)


def mosquitto_passwords(hashes: Mapping[str, str]) -> str:
    """A Mosquitto ``password_file``: ``user:hash`` lines."""
    return "".join(f"{user}:{h}\n" for user, h in sorted(hashes.items()))


def mosquitto_acl(users: list[str]) -> str:
    """A Mosquitto ``acl_file`` holding :func:`rules` for each of ``users``."""
    blocks = []
    for user in users:
        lines = [f"user {user}"] + [f"topic {a} {p}" for a, p in rules(user)]
        blocks.append("\n".join(lines) + "\n")
    return "\n".join(blocks)
