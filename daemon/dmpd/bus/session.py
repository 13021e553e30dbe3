"""Zenoh session configuration for the daemon (a peer that listens) and for clients (client mode)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import zenoh

from dmpd.config import ZenohConfig

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def _base(config_file: str | None) -> zenoh.Config:
    if config_file is None:
        return zenoh.Config()
    path = Path(config_file).expanduser()
    if not path.is_file():
        raise ValueError(f"zenoh.config_file: {path} does not exist")
    return zenoh.Config.from_file(str(path))


def daemon_config(cfg: ZenohConfig) -> zenoh.Config:
    """The daemon's session: ``cfg.mode`` listening on ``cfg.listen``, scouting as configured."""
    zc = _base(cfg.config_file)
    zc.insert_json5("mode", json.dumps(cfg.mode))
    if cfg.listen:
        zc.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    if cfg.connect:
        zc.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    zc.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    return zc


def client_config(
    connect: Sequence[str] = (DEFAULT_ENDPOINT,), config_file: str | None = None
) -> zenoh.Config:
    """A client-mode session connecting to the daemon (or a router) at ``connect``."""
    zc = _base(config_file)
    zc.insert_json5("mode", '"client"')
    zc.insert_json5("connect/endpoints", json.dumps(list(connect)))
    zc.insert_json5("scouting/multicast/enabled", "false")
    return zc
