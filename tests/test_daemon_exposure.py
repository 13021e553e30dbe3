"""dmpd refuses to listen beyond loopback unless who connects is authenticated (or `zenoh.insecure: true`
says otherwise, warned at every start); with a users file its generator connects with the daemon's login and
nothing unauthenticated does."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
import zenoh
from conftest import free_port
from daemon_helpers import DaemonProcess

from dmpd.bus.session import Credentials, client_config, exposure_problem, is_loopback
from dmpd.config import ConfigError, ZenohConfig, config_from_dict


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.0.1.1:7447", True),
        ("tcp/[::1]:7447", True),
        ("tcp/localhost:7447", True),
        ("udp/127.0.0.1:7447?iface=lo", True),
        ("unixsock-stream//run/dmpd.sock", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:7447", False),
        ("tcp/192.168.10.11:7447", False),
        ("tls/robot-pc.cell:7447", False),
        ("nonsense", False),
    ],
)
def test_loopback_endpoints(endpoint: str, loopback: bool) -> None:
    assert is_loopback(endpoint) is loopback


def test_exposure_needs_authentication(tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("arm1:secret\n")
    assert exposure_problem(ZenohConfig()) is None
    open_ = ZenohConfig(listen=("tcp/0.0.0.0:7447",))
    assert "zenoh.listen: tcp/0.0.0.0:7447 is reachable" in (exposure_problem(open_) or "")
    assert (
        exposure_problem(ZenohConfig(listen=("tcp/0.0.0.0:7447",), user="arm1", users_file=str(users)))
        is None
    )
    # authentication may also come from the zenoh config file merged underneath
    zfile = tmp_path / "zenoh.json5"
    zfile.write_text(json.dumps({"transport": {"auth": {"usrpwd": {"dictionary_file": str(users)}}}}))
    assert exposure_problem(ZenohConfig(listen=("tcp/0.0.0.0:7447",), config_file=str(zfile))) is None
    # mutual TLS authenticates tls/ endpoints only
    pem = tmp_path / "x.pem"
    pem.write_text("not read here\n")
    tls = {"tls_root_ca": str(pem), "tls_certificate": str(pem), "tls_private_key": str(pem)}
    assert exposure_problem(ZenohConfig(listen=("tls/0.0.0.0:7447",), **tls)) is None
    assert exposure_problem(ZenohConfig(listen=("tcp/0.0.0.0:7447",), **tls)) is not None


@pytest.mark.parametrize(
    ("zenoh_keys", "message"),
    [
        ({"user": "arm1"}, "zenoh.users_file: required with zenoh.user"),
        ({"users_file": "/x"}, "zenoh.user: required with zenoh.users_file"),
        ({"user": "arm 1", "users_file": "/x"}, "zenoh.user: expected a user name"),
        ({"tls_root_ca": "/ca.pem"}, "zenoh.tls_certificate: mutual TLS needs all of"),
        ({"insecure": "yes"}, "zenoh.insecure: expected true or false"),
    ],
)
def test_bad_auth_keys_name_the_key(zenoh_keys: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        config_from_dict({"zenoh": zenoh_keys})


def _config(tmp: Path, listen: str, **zenoh_keys: object) -> Path:
    data = {
        "zenoh": {"listen": [listen], **zenoh_keys},
        "store": {"path": str(tmp / "motions")},
        "generator": {"priority": 0},
    }
    path = tmp / "dmpd.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_refuses_to_start_listening_beyond_loopback_without_authentication(tmp_path: Path) -> None:
    # refused before anything binds, so the wildcard address is safe to name here
    cfg = _config(tmp_path, f"tcp/0.0.0.0:{free_port()}")
    r = subprocess.run(
        [sys.executable, "-m", "dmpd.service", "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stderr
    assert "refusing to start: zenoh.listen: tcp/0.0.0.0:" in r.stderr and "zenoh.insecure" in r.stderr


def _loopback_hostname() -> str:
    """This machine's name when it resolves to a loopback address: an endpoint dmpd cannot prove local (a
    name may resolve to anything) that still binds on loopback only."""
    name = socket.gethostname()
    try:
        addr = socket.gethostbyname(name)
    except OSError:
        addr = ""
    if not addr.startswith("127."):
        pytest.skip(f"the host name {name!r} does not resolve to loopback here")
    return name


def test_insecure_true_starts_and_warns(tmp_path: Path) -> None:
    port = free_port()
    host = _loopback_hostname()
    d = DaemonProcess(_config(tmp_path, f"tcp/{host}:{port}", insecure=True), port)
    try:
        line = d.wait_for_line("INSECURE", timeout=60)
        assert f"tcp/{host}:{port} is reachable from the network" in line
        d.connect()  # and it serves anyone
    finally:
        d.stop()


def test_users_file_lets_in_the_generator_and_logins_only(tmp_path: Path) -> None:
    port = free_port()
    host = _loopback_hostname()
    users = tmp_path / "users.txt"
    users.write_text("arm1:arm1-secret\noperator:op-secret\n")
    d = DaemonProcess(_config(tmp_path, f"tcp/{host}:{port}", user="arm1", users_file=str(users)), port)
    try:
        d.wait_for_line("ready on", timeout=60)
        with pytest.raises(zenoh.ZError):
            zenoh.open(client_config((d.endpoint,)))
        with pytest.raises(zenoh.ZError):
            zenoh.open(client_config((d.endpoint,), credentials=Credentials("operator", "wrong")))
        s = zenoh.open(client_config((d.endpoint,), credentials=Credentials("operator", "op-secret")))
        d.session = s
        d.wait_generator()  # the generator connected with the daemon's own login
        ok, st = d.get("dmp/status")
        assert ok and st["generator"]["healthy"] and "INSECURE" not in d.output()
    finally:
        d.stop()
