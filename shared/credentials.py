"""A fleet's provisioned credentials: what ``skyform gcs provision`` writes, what the GCS
(``--fleet``) and each agent (``--credentials``) read. Sans-io: randomness is passed in,
files are read and written by the callers.

Files (all JSON, written 0600):

- ``gcs.json``: the GCS's broker login, and for each vehicle its broker password's hash
  and its key (the GCS seals commands with it and wraps neighbour keys for it);
- ``vehicle-N.json``: vehicle N's broker login and key, nothing of any other vehicle;
- ``mosquitto/passwd``, ``mosquitto/acl``, ``mosquitto/mosquitto.conf``: the same logins
  and rules for a Mosquitto broker.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from shared.command_auth import KEY_BYTES
from shared.errors import ConfigError
from shared.fleet_auth import (
    GCS_USER,
    hash_password,
    mosquitto_acl,
    mosquitto_passwords,
    vehicle_user,
)

__all__ = [
    "FleetSecrets",
    "VehicleCredentials",
    "VehicleEntry",
    "parse_fleet",
    "parse_vehicle",
    "provision",
]

HexKey = Annotated[str, Field(pattern=f"^[0-9a-f]{{{2 * KEY_BYTES}}}$")]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class VehicleCredentials(_Model):
    format: Literal["skyform-vehicle/1"] = "skyform-vehicle/1"
    sysid: Annotated[int, Field(ge=1, le=255)]
    username: str
    password: str = Field(min_length=16)
    key: HexKey

    @property
    def key_bytes(self) -> bytes:
        return bytes.fromhex(self.key)


class VehicleEntry(_Model):
    password_hash: str
    key: HexKey


class GcsLogin(_Model):
    username: str = GCS_USER
    password: str = Field(min_length=16)
    password_hash: str


class FleetSecrets(_Model):
    format: Literal["skyform-fleet/1"] = "skyform-fleet/1"
    gcs: GcsLogin
    vehicles: dict[int, VehicleEntry]

    def keys(self) -> dict[int, bytes]:
        return {s: bytes.fromhex(v.key) for s, v in self.vehicles.items()}

    def password_hashes(self) -> dict[str, str]:
        """Every broker login: username → ``$7$`` hash."""
        out = {self.gcs.username: self.gcs.password_hash}
        out.update({vehicle_user(s): v.password_hash for s, v in self.vehicles.items()})
        return out


def _parse(model: type[_Model], text: str, where: str) -> _Model:
    try:
        return model.model_validate(json.loads(text))
    except json.JSONDecodeError as exc:
        raise ConfigError("credentials file is not JSON", where=where, why=str(exc)) from None
    except ValidationError as exc:
        e = exc.errors()[0]
        loc = ".".join(map(str, e["loc"])) or "(top level)"
        raise ConfigError("bad credentials file", where=f"{where}: {loc}", why=e["msg"]) from None


def parse_vehicle(text: str, where: str) -> VehicleCredentials:
    c = _parse(VehicleCredentials, text, where)
    assert isinstance(c, VehicleCredentials)
    return c


def parse_fleet(text: str, where: str) -> FleetSecrets:
    c = _parse(FleetSecrets, text, where)
    assert isinstance(c, FleetSecrets)
    return c


MOSQUITTO_CONF = """\
# Skyform fleet broker: logins and topic rules from `skyform gcs provision`.
# Start it in this folder (`mosquitto -c mosquitto.conf`); paths are relative to it.
# passwd and acl are 0600: the user below must own them (chown mosquitto passwd acl).
user mosquitto
per_listener_settings false
allow_anonymous false
password_file passwd
acl_file acl
listener 1883
# For TLS, in place of the listener above (then the GCS and the agents connect to
# mqtts://HOST:8883?ca=PATH, PATH the CA certificate that signed server.crt):
# listener 8883
# certfile server.crt
# keyfile server.key
"""


def provision(n: int, random_bytes: Callable[[int], bytes]) -> dict[str, str]:
    """The files for a fleet of vehicles 1..``n``: relative path → text."""
    if not 1 <= n <= 255:
        raise ConfigError(f"{n} vehicles", where="--vehicles", why="1..255")

    def secret() -> str:
        return random_bytes(24).hex()

    def hashed(password: str) -> str:
        return hash_password(password, random_bytes(12))

    gcs_pw = secret()
    files: dict[str, str] = {}
    vehicles: dict[int, VehicleEntry] = {}
    for s in range(1, n + 1):
        pw, key = secret(), random_bytes(KEY_BYTES).hex()
        vehicles[s] = VehicleEntry(password_hash=hashed(pw), key=key)
        cred = VehicleCredentials(sysid=s, username=vehicle_user(s), password=pw, key=key)
        files[f"vehicle-{s}.json"] = cred.model_dump_json(indent=1) + "\n"
    fleet = FleetSecrets(
        gcs=GcsLogin(password=gcs_pw, password_hash=hashed(gcs_pw)), vehicles=vehicles
    )
    files["gcs.json"] = fleet.model_dump_json(indent=1) + "\n"
    hashes = fleet.password_hashes()
    files["mosquitto/passwd"] = mosquitto_passwords(hashes)
    files["mosquitto/acl"] = mosquitto_acl(sorted(hashes))
    files["mosquitto/mosquitto.conf"] = MOSQUITTO_CONF
    return files
