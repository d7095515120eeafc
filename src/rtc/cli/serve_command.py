"""``rtc serve``: a policy over WebSocket (openpi-wire-compatible, with RTC's fields)."""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
from typing import Any

from rtc.utils.flags import add_config_flags, config_from_args


def add_parser(sub: Any) -> None:
    from rtc.serving.policies import ServeOptions
    from rtc.serving.server import ServerConfig

    serve = sub.add_parser("serve", help="serve a policy over WebSocket (openpi-wire-compatible, with RTC fields)")
    add_config_flags(serve, ServeOptions)
    add_config_flags(
        serve,
        ServerConfig,
        help_of={
            "host": "bind address",
            "token": "require 'Authorization: Api-Key TOKEN' (better: set $RTC_SERVE_TOKEN, which the process "
            "list does not show)",
            "inject_latency_ms": "extra latency per reply",
        },
    )
    serve.set_defaults(func=run)


def run(args: argparse.Namespace) -> None:
    import logging

    from rtc.serving.policies import ServeOptions
    from rtc.serving.server import ServerConfig

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)  # not a line per connection opened and closed
    opts = config_from_args(ServeOptions(), args)
    cfg = config_from_args(ServerConfig(), args)
    if cfg.token is None and os.environ.get("RTC_SERVE_TOKEN"):
        cfg = dataclasses.replace(cfg, token=os.environ["RTC_SERVE_TOKEN"])
    served = opts.build()
    server = served.server(cfg)
    # until the server's loop takes the signals over (PolicyServer._serve), Ctrl-C and SIGTERM raise
    # KeyboardInterrupt, which serve_forever suppresses, even when the starting shell ignored SIGINT
    # (a background job inherits SIG_IGN)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    print(
        f"serving {served.name} (H={served.horizon}, action_dim={served.action_dim}) on ws://{cfg.host}:{cfg.port} "
        "(GET /healthz)"
    )
    server.serve_forever()
    print("stopped")
