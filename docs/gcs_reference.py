"""Print the reference tables of docs/gcs.md from the code itself.

    .venv/bin/python docs/gcs_reference.py

The REST table comes from the OpenAPI schema of the app ``gcs.create_app`` builds; the
MQTT table from the pydantic payload models of ``shared.fleet_protocol``.
"""

from __future__ import annotations

from typing import Any

from gcs import Settings, create_app
from shared import fleet_protocol

PAYLOADS = ("ShowBlob", "Assignment", "Command", "Ack", "Telemetry", "Event", "Presence")


def _ref(schema: dict[str, Any]) -> str:
    """The model a schema names (``list[Model]`` for an array of one), else ''."""
    if "$ref" in schema:
        return str(schema["$ref"]).rsplit("/", 1)[-1]
    if "anyOf" in schema:
        return " | ".join(_ref(s) or str(s.get("type", "")) for s in schema["anyOf"])
    if schema.get("type") == "array" and "$ref" in schema.get("items", {}):
        return f"list[{_ref(schema['items'])}]"
    return ""


def _type(schema: dict[str, Any]) -> str:
    """A JSON-schema property written short: ``number``, ``[integer, integer]|null``."""
    if "anyOf" in schema:
        return "|".join(_type(s) for s in schema["anyOf"])
    if "const" in schema:
        return repr(schema["const"])
    if "enum" in schema:
        return "|".join(str(e) for e in schema["enum"])
    if "prefixItems" in schema:
        return "[" + ", ".join(_type(s) for s in schema["prefixItems"]) + "]"
    return str(schema.get("type", "any"))


def rest_table() -> list[str]:
    """One row per operation of the GCS's REST API."""
    spec = create_app(Settings()).openapi()
    rows = ["| method and path | body | reply (2xx) | status codes |", "|---|---|---|---|"]
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            content = op.get("requestBody", {}).get("content", {})
            body = ", ".join(_ref(c.get("schema", {})) or kind for kind, c in content.items())
            ok = next(c for c in op["responses"] if c.startswith("2"))
            reply = op["responses"][ok].get("content", {}).get("application/json", {})
            codes = ", ".join(sorted(op["responses"]))
            reply_s = _ref(reply.get("schema", {}))
            cells = [f"`{method.upper()} {path}`", body, reply_s, codes]
            rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return rows


def mqtt_table() -> list[str]:
    """One row per payload field of the fleet protocol's messages."""
    rows = ["| payload | field | type | required | meaning |", "|---|---|---|---|---|"]
    for name in PAYLOADS:
        model = getattr(fleet_protocol, name)
        props = model.model_json_schema()["properties"]
        for field, info in model.model_fields.items():
            doc = " ".join((info.description or "").split())
            need = "yes" if info.is_required() else ""
            kind = _type(props[field]).replace("|", " \\| ")
            rows.append(f"| `{name}` | `{field}` | {kind} | {need} | {doc} |")
    return rows


if __name__ == "__main__":
    print("\n".join(rest_table()))
    print()
    print("\n".join(mqtt_table()))
