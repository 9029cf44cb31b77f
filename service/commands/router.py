"""``graspsearch router``: a routing-only zenoh session in mode "router", for machines without zenohd.

It opens one session from a zenoh config file (the same JSON5 files zenohd reads, see ``deploy/``) or
from ``--listen`` endpoints, forces ``mode: "router"``, prints one ready line on stdout and routes until
SIGINT or SIGTERM. It declares nothing itself: TLS, mutual TLS and the access-control list of the config
are enforced by zenoh on every link. ``--cfg KEY:VALUE`` overrides one config key with a JSON5 value, as
zenohd's option of the same name does (e.g. ``--cfg 'listen/endpoints:["tls/127.0.0.1:7447"]'``).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from graspsearch.commands.exit import BAD_INPUT, SERVICE_ERROR

EXIT_CONFIG = BAD_INPUT  #: the config file or an override is invalid
EXIT_OPEN = SERVICE_ERROR  #: zenoh could not open the session (the port is taken, a certificate is missing)
READY = "graspsearch router ready:"  #: the first line on stdout once the router routes


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="zenoh JSON5 config file (e.g. deploy/router.json5)")
    parser.add_argument(
        "--listen", metavar="ENDPOINT", action="append", default=[],
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; replaces the config's list)",
    )
    parser.add_argument(
        "--cfg", metavar="KEY:VALUE", action="append", default=[],
        help="override one config key with a JSON5 value, e.g. 'scouting/multicast/enabled:false'",
    )


def build_config(config_file: str | None, listen: list[str], overrides: list[str]):
    """The router's ``zenoh.Config``; ``ValueError`` naming the bad option when something is invalid.

    Without a file the config listens only on ``listen``, has multicast and gossip scouting off (zenoh's
    default would listen on every interface) and reassembles no message larger than the protocol allows
    (``transport/link/rx/max_message_size``, as in ``deploy/zenoh/router.json5``; zenoh's default is 1 GiB).
    """
    import zenoh

    if config_file is None and not listen:
        raise ValueError("give --config FILE or at least one --listen ENDPOINT")
    if config_file is not None:
        try:
            config = zenoh.Config.from_file(config_file)
        except Exception as exc:  # zenoh raises its own ZError on parse failure
            raise ValueError(f"--config {config_file}: {exc}") from None
    else:
        from client.client import zenoh_config  # the safe default: no scouting, the protocol's size limit

        config = zenoh_config()
    config.insert_json5("mode", '"router"')
    for endpoint in listen:
        if "/" not in endpoint:
            raise ValueError(f"--listen {endpoint!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
    if listen:
        _insert(config, "listen/endpoints", json.dumps(listen), "--listen")
    for item in overrides:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"--cfg {item!r}: expected KEY:VALUE with a JSON5 value")
        _insert(config, key, value, f"--cfg {key}")
    return config


def _insert(config, key: str, value: str, option: str) -> None:
    try:
        config.insert_json5(key, value)
    except Exception as exc:
        raise ValueError(f"{option}: {exc}") from None


def run(args: argparse.Namespace) -> int:
    import zenoh

    try:
        config = build_config(args.config, args.listen, args.cfg)
    except ValueError as exc:
        print(f"graspsearch router: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = zenoh.open(config)
    except Exception as exc:
        print(f"graspsearch router: cannot open the zenoh session: {exc}", file=sys.stderr)
        return EXIT_OPEN
    try:
        endpoints = json.loads(config.get_json("listen/endpoints"))
        print(f"{READY} zid {session.zid()} listening on {json.dumps(endpoints)}", flush=True)
        while not stop.wait(1.0):
            pass
    finally:
        session.close()
    return 0

