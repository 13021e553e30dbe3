"""Zenoh session configuration: the daemon (a peer that listens, maybe connected to a router), its generator
and clients (client mode), with user/password or mutual-TLS authentication (docs/cell.md).

Zenoh's own mechanisms do the work; this module only builds their configuration:

- user/password (``transport/auth/usrpwd``): a session presents ``user``/``password``; a session with a
  ``dictionary_file`` (``user:password`` lines) accepts only connections that present one of them. A session
  that presents credentials refuses connections unless it has a dictionary too, which is why the daemon's
  ``users_file`` also holds its own password (its generator connects with it).
- mutual TLS (``transport/link/tls``) on ``tls/`` endpoints: every side presents a certificate signed by the
  cell's CA (``enable_mtls``); the certificate's common name is the subject access control matches.
- access control (``access_control``) is configured where it is enforced: on the router (config/cell/).
"""

from __future__ import annotations

import ipaddress
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

from dmpd.config import ZenohConfig

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock")
"""Link protocols that cannot be reached from another machine."""


@dataclass(frozen=True)
class Credentials:
    """What a connecting session presents: a user and password, and/or a certificate for mutual TLS."""

    user: str | None = None
    password: str | None = None
    tls_root_ca: str | None = None
    tls_certificate: str | None = None
    tls_private_key: str | None = None


def _base(config_file: str | None) -> zenoh.Config:
    if config_file is None:
        return zenoh.Config()
    path = Path(config_file).expanduser()
    if not path.is_file():
        raise ValueError(f"zenoh.config_file: {path} does not exist")
    return zenoh.Config.from_file(str(path))


def _existing(key: str, path: str) -> str:
    p = Path(path).expanduser()
    if not p.is_file():
        raise ValueError(f"{key}: {p} does not exist")
    return str(p)


def read_password(users_file: str, user: str, key: str = "zenoh.users_file") -> str:
    """``user``'s password from a file of ``user:password`` lines (Zenoh's dictionary format)."""
    path = Path(_existing(key, users_file))
    for line in path.read_text().splitlines():
        name, sep, password = line.partition(":")
        if sep and name.strip() == user:
            return password.strip()
    raise ValueError(f"{key}: {path} has no line {user}:<password> (the daemon's own user)")


def read_password_file(path: str, key: str = "--password-file") -> str:
    """The first line of a file that holds just a password (a client's, kept out of the command line)."""
    text = Path(_existing(key, path)).read_text().splitlines()
    if not text or not text[0].strip():
        raise ValueError(f"{key}: {path} is empty")
    return text[0].strip()


def _apply_credentials(zc: zenoh.Config, cred: Credentials, dictionary_file: str | None = None) -> None:
    usrpwd: dict[str, str] = {}
    if cred.user is not None:
        usrpwd["user"] = cred.user
        usrpwd["password"] = cred.password or ""
    if dictionary_file is not None:
        usrpwd["dictionary_file"] = _existing("zenoh.users_file", dictionary_file)
    if usrpwd:
        zc.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    if cred.tls_root_ca is not None:
        tls: dict[str, object] = {
            "root_ca_certificate": _existing("tls root CA", cred.tls_root_ca),
            "enable_mtls": True,
        }
        if cred.tls_certificate is not None and cred.tls_private_key is not None:
            cert = _existing("tls certificate", cred.tls_certificate)
            key = _existing("tls private key", cred.tls_private_key)
            # one certificate for both directions: the daemon listens (its generator) and connects (router)
            tls |= {
                "listen_certificate": cert,
                "listen_private_key": key,
                "connect_certificate": cert,
                "connect_private_key": key,
            }
        zc.insert_json5("transport/link/tls", json.dumps(tls))


def daemon_credentials(cfg: ZenohConfig) -> Credentials:
    """What the daemon (and its generator) present: ``zenoh.user`` with its password from ``users_file``,
    and the daemon's certificate."""
    password = None
    if cfg.user is not None and cfg.users_file is not None:
        password = read_password(cfg.users_file, cfg.user)
    return Credentials(cfg.user, password, cfg.tls_root_ca, cfg.tls_certificate, cfg.tls_private_key)


def daemon_config(cfg: ZenohConfig) -> zenoh.Config:
    """The daemon's session: ``cfg.mode`` listening on ``cfg.listen``, connected to ``cfg.connect`` (a
    router), with the configured authentication. Gossip is off as well as multicast scouting: the daemon
    talks to the endpoints it is given, not to whatever addresses other peers announce."""
    zc = _base(cfg.config_file)
    zc.insert_json5("mode", json.dumps(cfg.mode))
    if cfg.listen:
        zc.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    if cfg.connect:
        zc.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    zc.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    zc.insert_json5("scouting/gossip/enabled", "false")
    _apply_credentials(zc, daemon_credentials(cfg), cfg.users_file)
    return zc


def client_config(
    connect: Sequence[str] = (DEFAULT_ENDPOINT,),
    config_file: str | None = None,
    credentials: Credentials | None = None,
) -> zenoh.Config:
    """A client-mode session connecting to the daemon (or a router) at ``connect``."""
    zc = _base(config_file)
    zc.insert_json5("mode", '"client"')
    zc.insert_json5("connect/endpoints", json.dumps(list(connect)))
    zc.insert_json5("scouting/multicast/enabled", "false")
    if credentials is not None:
        _apply_credentials(zc, credentials)
    return zc


def generator_config(cfg: ZenohConfig, connect: Sequence[str]) -> zenoh.Config:
    """The generator's client session to its daemon: the daemon's own credentials (the daemon's users file
    lists its user, so the generator is let in where nothing else unauthenticated is)."""
    return client_config(connect, cfg.config_file, daemon_credentials(cfg))


def is_loopback(endpoint: str) -> bool:
    """True when ``endpoint`` (``proto/address:port[?...][#...]``) can only be reached from this machine."""
    proto, sep, address = endpoint.partition("/")
    if not sep:
        return False
    if proto in LOCAL_PROTOCOLS:
        return True
    host = address.split("?")[0].split("#")[0].rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may resolve to anything
        return False


def _json(zc: zenoh.Config, key: str) -> object:
    try:
        return json.loads(zc.get_json(key))
    except (ValueError, zenoh.ZError):
        return None


def exposure_problem(cfg: ZenohConfig) -> str | None:
    """Why listening as ``cfg`` says would let anyone on the network drive the arm, or None.

    A listen endpoint beyond loopback needs authentication: a user/password dictionary (``users_file``, or
    ``transport/auth/usrpwd/dictionary_file`` in ``config_file``), or, on a ``tls/``/``quic/`` endpoint,
    mutual TLS (the CA, ``enable_mtls``)."""
    zc = daemon_config(cfg)
    usrpwd = _json(zc, "transport/auth/usrpwd/dictionary_file") is not None
    mtls = bool(_json(zc, "transport/link/tls/enable_mtls")) and bool(
        _json(zc, "transport/link/tls/root_ca_certificate")
    )
    for ep in cfg.listen:
        if is_loopback(ep) or usrpwd:
            continue
        if mtls and ep.split("/", 1)[0] in ("tls", "quic"):
            continue
        return (
            f"zenoh.listen: {ep} is reachable from the network but nothing authenticates who connects "
            "(anyone could move the arm); set zenoh.user and zenoh.users_file, or use a tls/ endpoint with "
            "zenoh.tls_root_ca, tls_certificate and tls_private_key (docs/cell.md), or listen on "
            "127.0.0.1 and connect to a router; `zenoh.insecure: true` starts anyway"
        )
    return None
