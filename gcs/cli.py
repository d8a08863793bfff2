"""``skyform gcs``: run the ground control service (REST + MQTT) until interrupted."""

from __future__ import annotations

import argparse
import secrets
import sqlite3
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from shared.errors import ConfigError, Refusal

__all__ = ["register", "run", "settings_from_args"]


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "gcs",
        help="run the GCS: show upload and fleet control (REST /api/v1, MQTT)",
        description="Serve the REST API (OpenAPI at /docs) and talk to agents over MQTT.",
    )
    p.add_argument("--host", default="127.0.0.1", help="HTTP bind address")
    p.add_argument("--port", type=int, default=8000, help="HTTP port")
    p.add_argument("--db", type=Path, default=Path("skyform-gcs.sqlite"), help="SQLite file")
    p.add_argument(
        "--mqtt",
        default="embedded",
        help="'embedded' (in-process amqtt broker) or mqtt://user:pass@host:port (mqtts:// = TLS)",
    )
    p.add_argument(
        "--mqtt-port", type=int, default=1884, help="embedded broker port (1883 is often taken)"
    )
    p.add_argument(
        "--mqtt-host",
        default="127.0.0.1",
        help="where the embedded broker listens (0.0.0.0 or the field interface's address for"
        " agents on other machines; the GCS itself connects over loopback)",
    )
    p.add_argument(
        "--mqtt-tls",
        metavar="CERT:KEY",
        help="the embedded broker's listener speaks TLS with this certificate and key (PEM;"
        " agents connect with mqtts://HOST:PORT?ca=CA)",
    )
    tok = p.add_mutually_exclusive_group()
    tok.add_argument("--token", help="bearer token (default: a random one, printed)")
    tok.add_argument("--token-file", type=Path, help="file holding the bearer token")
    p.add_argument("--open-reads", action="store_true", help="serve GET routes without the token")
    p.add_argument("--cors", action="append", default=[], metavar="ORIGIN", help="allow ORIGIN")
    p.add_argument(
        "--fleet",
        type=Path,
        help="provisioned credentials (the folder `skyform gcs provision` wrote): the broker "
        "takes only their logins, and commands are sealed for each vehicle",
    )
    p.add_argument(
        "--insecure-fleet-link",
        action="store_true",
        help="run the fleet link without --fleet: the broker takes anyone, commands go"
        " unsealed (anyone on the network can command the fleet); for a bench only",
    )
    p.set_defaults(func=run)
    actions = p.add_subparsers(dest="gcs_action", metavar="ACTION")
    prov = actions.add_parser(
        "provision",
        help="write a fleet's broker logins and keys",
        description="Write gcs.json (for --fleet), vehicle-N.json (for each agent's "
        "--credentials) and a Mosquitto password file, ACL and configuration; files 0600.",
    )
    prov.add_argument("--vehicles", type=int, required=True, help="vehicles 1..N")
    prov.add_argument("--out", type=Path, required=True, help="a new folder")
    prov.set_defaults(func=_provision)


def _provision(args: argparse.Namespace) -> int:
    from gcs.provision import run as provision

    return provision(args)


def settings_from_args(args: argparse.Namespace) -> Any:
    from gcs.settings import Settings, parse_mqtt

    for name in ("port", "mqtt_port"):
        value = getattr(args, name)
        if not 1 <= value <= 65535:
            raise ConfigError(f"port {value} out of range", where=f"--{name.replace('_', '-')}")
    mqtt = parse_mqtt(args.mqtt, args.mqtt_port)
    if mqtt.embedded and mqtt.port == args.port:
        # checked before anything binds: else uvicorn and the broker both tried, and
        # one died with Errno 98 amid the other's start-up noise
        raise ConfigError(
            f"port {args.port} is given twice",
            where="--port and --mqtt-port",
            why="the HTTP server and the embedded broker each need a port of their own",
        )
    listen = _broker_listen(args, mqtt.embedded)
    if listen is not None:
        # the field listener takes --mqtt-host:--mqtt-port; the GCS talks to its own broker
        # on a loopback port of its own
        from gcs.broker import free_port

        mqtt = replace(mqtt, host="127.0.0.1", port=free_port("127.0.0.1"))
    if args.token_file is not None:
        try:
            token = args.token_file.read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise ConfigError(
                "cannot read the token file", where=str(args.token_file), why=exc.strerror or ""
            ) from None
        except UnicodeDecodeError:
            raise ConfigError(
                "token file is not text", where=str(args.token_file), why="expected UTF-8"
            ) from None
        if not token:
            raise ConfigError("token file is empty", where=str(args.token_file))
        where = str(args.token_file)
    else:
        token = args.token or ""
        where = "--token"
    # one rule for either source (a short token in a file guesses as easily); only the
    # random one generated below is exempt
    if (args.token_file is not None or args.token is not None) and len(token) < 8:
        raise ConfigError("token too short", where=where, why="8 characters at least")
    if token and not (token.isascii() and token.isprintable() and " " not in token):
        # A header carries Latin-1 at best, and clients send ASCII: such a token could
        # never match, and every request would be refused.
        raise ConfigError(
            "token has characters an Authorization header cannot carry",
            where=where,
            why="printable ASCII without spaces, e.g. the output of `openssl rand -hex 24`",
        )
    if not token:
        token = secrets.token_urlsafe(24)
        print(f"skyform gcs: bearer token {token}", file=sys.stderr)
    fleet = None
    if args.fleet is None and not args.insecure_fleet_link:
        raise ConfigError(
            "no provisioned fleet",
            where="--fleet",
            why="without it anyone on the network can command the fleet: `skyform gcs provision"
            " --vehicles N --out DIR`, then --fleet DIR (each agent --credentials"
            " DIR/vehicle-K.json); --insecure-fleet-link for a bench",
        )
    if args.fleet is not None:
        from gcs.provision import load_fleet

        fleet = load_fleet(args.fleet)
        if mqtt.username is None:  # the provisioned GCS login
            mqtt = replace(mqtt, username=fleet.gcs.username, password=fleet.gcs.password)
    return Settings(
        db=args.db,
        fleet=fleet,
        mqtt=mqtt,
        broker_listen=listen,
        token=token,
        open_reads=args.open_reads,
        cors_origins=tuple(args.cors),
    )


def _broker_listen(
    args: argparse.Namespace, embedded: bool
) -> tuple[str, int, str | None, str | None] | None:
    """The embedded broker's field listener from --mqtt-host / --mqtt-tls, or None where
    it listens on loopback alone, in the clear."""
    host = getattr(args, "mqtt_host", "127.0.0.1")
    tls = getattr(args, "mqtt_tls", None)
    if not embedded:
        for flag, given in (("--mqtt-host", host != "127.0.0.1"), ("--mqtt-tls", tls)):
            if given:
                raise ConfigError(
                    f"{flag} is for the embedded broker",
                    where=flag,
                    why=f"the broker at --mqtt {args.mqtt} listens where it is configured",
                )
        return None
    if host == "127.0.0.1" and tls is None:
        return None
    cert = key = None
    if tls is not None:
        cert, sep, key = tls.partition(":")
        if not sep or not cert or not key:
            raise ConfigError("bad --mqtt-tls", where=tls, why="CERT:KEY, two PEM files")
        for path in (cert, key):
            try:
                Path(path).read_bytes()
            except OSError as exc:
                raise ConfigError(
                    "cannot read a TLS file", where=f"--mqtt-tls {path}", why=exc.strerror or ""
                ) from None
    return host, args.mqtt_port, cert, key


def _check_db(path: Path) -> None:
    """Open the database (creating it if new) before serving: a path that cannot be
    opened, or a file that is not a database, is refused untouched, not a traceback."""
    from gcs.store import Store

    try:
        Store(path).close()
    except sqlite3.Error as exc:
        raise ConfigError(
            "cannot open the GCS database", where=f"--db {path}", why=str(exc)
        ) from None


def _check_listen(host: str, port: int) -> None:
    """Bind the HTTP address once before uvicorn does, for a message naming the option."""
    from gcs.broker import bind_error

    exc = bind_error(host, port)
    if exc is not None:
        raise Refusal(
            "cannot listen", where=f"--host {host} --port {port}", why=exc.strerror or str(exc)
        )


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from gcs.app import create_app
    from gcs.broker import port_taken

    settings = settings_from_args(args)
    _check_db(settings.db)
    _check_listen(args.host, args.port)
    listen = settings.broker_listen
    if listen is not None and port_taken(listen[0], listen[1]):
        raise Refusal(
            f"port {listen[1]} is taken on {listen[0]}",
            where="--mqtt-port",
            why="pick another port for the embedded broker",
        )
    if settings.mqtt.embedded and port_taken(settings.mqtt.host, settings.mqtt.port):
        raise Refusal(
            f"port {settings.mqtt.port} is taken",
            where="--mqtt-port",
            why="pick another port for the embedded broker",
        )
    uvicorn.Server(server_config(create_app(settings), args.host, args.port)).run()
    return 0


def server_config(app: Any, host: str, port: int) -> Any:
    """uvicorn's configuration, its loggers made to hide tokens in query strings (the
    access log printed ``GET /?token=…`` in full, the error log every WebSocket's URL)."""
    import logging

    import uvicorn

    from gcs.auth import RedactTokens

    config = uvicorn.Config(app, host=host, port=port, log_level="info")  # sets up logging
    for name in ("uvicorn.access", "uvicorn.error"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in logger.filters):
            logger.addFilter(RedactTokens())
    return config
