"""amqtt plugins that make the embedded broker check logins and topic rules.

:class:`FleetLoginPlugin` takes a connection only with a username and password that
match a provisioned hash; :class:`FleetTopicPlugin` lets each identity publish,
subscribe and be delivered only what :func:`shared.fleet_auth.permitted` allows. Both
use amqtt's documented plugin API (a ``Config`` dataclass, ``authenticate`` and
``topic_filtering`` coroutines), configured by :class:`gcs.broker.EmbeddedBroker`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

from amqtt.contexts import Action
from amqtt.plugins.base import BaseAuthPlugin, BaseTopicPlugin

from shared.fleet_auth import permitted, verify_password

__all__ = ["FleetLoginPlugin", "FleetTopicPlugin"]

_ACTIONS = {Action.PUBLISH: "publish", Action.SUBSCRIBE: "subscribe", Action.RECEIVE: "receive"}


class FleetLoginPlugin(BaseAuthPlugin):  # type: ignore[misc]  # amqtt ships no types
    """Logins checked against ``users`` (username → Mosquitto ``$7$`` hash)."""

    @dataclass
    class Config:
        users: dict[str, str] = field(default_factory=dict)

    def __init__(self, context: Any) -> None:
        super().__init__(context)
        self._ok: set[tuple[str, bytes]] = set()  # logins already verified (PBKDF2 once)

    async def authenticate(self, *, session: Any) -> bool:
        user, password = session.username, session.password
        if not user or password is None:
            return False
        hashed = self.config.users.get(user)
        if hashed is None:
            return False
        pw = password.decode() if isinstance(password, bytes) else str(password)
        seen = (user, hashlib.sha256(pw.encode()).digest())
        if seen in self._ok:
            return True
        if verify_password(pw, hashed):
            self._ok.add(seen)
            return True
        self.context.logger.warning("refused the broker login of %r: wrong password", user)
        return False


class FleetTopicPlugin(BaseTopicPlugin):  # type: ignore[misc]  # amqtt ships no types
    """Every publish, subscribe and delivery checked against the fleet's topic rules."""

    @dataclass
    class Config:
        enabled: bool = True

    async def topic_filtering(
        self, *, session: Any = None, topic: str | None = None, action: Any = None
    ) -> bool:
        what = _ACTIONS.get(action)
        if session is None or topic is None or what is None:
            return False
        ok = permitted(session.username, what, topic)  # type: ignore[arg-type]
        if not ok and what != "receive":
            self.context.logger.warning("refused %s of %r to %s", what, session.username, topic)
        return ok
