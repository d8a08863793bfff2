"""The full-stack rehearsal's fleet link: credentials made for one run, and the broker the
GCS and the agents meet on."""

from __future__ import annotations

import contextlib
import secrets
from collections.abc import AsyncIterator

from gcs import BrokerUrl, free_port, parse_mqtt
from shared.credentials import (
    FleetSecrets,
    VehicleCredentials,
    parse_fleet,
    parse_vehicle,
    provision,
)
from sim.fullstack.procs import Child

__all__ = ["broker", "ephemeral_fleet"]


def ephemeral_fleet(n: int) -> tuple[FleetSecrets, dict[int, VehicleCredentials]]:
    """Credentials for this run only (never written): the rehearsal's broker takes only
    these logins and every agent takes only commands sealed with its own key, as a
    provisioned fleet does."""
    files = provision(n, secrets.token_bytes)
    fleet = parse_fleet(files["gcs.json"], "the rehearsal's credentials")
    creds = {s: parse_vehicle(files[f"vehicle-{s}.json"], f"vehicle {s}") for s in range(1, n + 1)}
    return fleet, creds


@contextlib.asynccontextmanager
async def broker(spec: str, fleet: FleetSecrets) -> AsyncIterator[tuple[BrokerUrl, Child | None]]:
    """The broker of ``spec`` (``--mqtt``: embedded, process or mqtt://HOST:PORT) taking
    ``fleet``'s logins: its URL and, for ``process``, its child process (whose CPU time
    it sets on leaving)."""
    login = {"username": fleet.gcs.username, "password": fleet.gcs.password}
    if spec == "embedded":
        yield BrokerUrl(port=free_port(), embedded=True, **login), None
    elif spec == "process":
        async with Child("sim.fullstack.broker_worker", "broker") as child:
            await child.send({"config": {"port": 0, "users": fleet.password_hashes()}})
            up = await child.expect("port", 20)
            yield BrokerUrl(port=int(up["port"]), embedded=False, **login), child
            await child.send({"stop": True})
            cpu = float((await child.expect("stopped", 10))["cpu_s"])
            child.cpu_s = cpu - float(up["cpu_s"])
    else:
        yield parse_mqtt(spec), None
