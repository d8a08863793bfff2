"""The ground control service: REST show upload and fleet control over MQTT.

Run it with ``skyform gcs`` or in-process with :func:`create_app` (docs/gcs.md).
Names are loaded lazily so that ``skyform validate`` does not import FastAPI.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["BrokerUrl", "EmbeddedBroker", "Settings", "create_app", "free_port", "parse_mqtt"]

_WHERE = {
    "create_app": "gcs.app",
    "EmbeddedBroker": "gcs.broker",
    "free_port": "gcs.broker",
    "BrokerUrl": "gcs.settings",
    "Settings": "gcs.settings",
    "parse_mqtt": "gcs.settings",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(name)
