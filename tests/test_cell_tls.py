"""Mutual TLS in a cell: the shipped config/cell/router-tls.json5 in a router process, arm 1's daemon from the
shipped config/cell/arm1-tls.yaml with a simulated controller over UDP, certificates made at test time by
the shipped config/cell/make-certs.sh. Access control by certificate common name; no valid certificate, no
connection."""

from __future__ import annotations

import json
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
import zenoh
from cell_helpers import CELL, Feed, Router, Sim, prefix, start_daemon, store_motion, wait_client
from conftest import free_port

from dmpctl.client import Client, NoDaemon
from dmpd.bus.session import Credentials, client_config

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="make-certs.sh needs openssl")
A1 = prefix("arm1")


def make_certs(directory: Path, *names: str) -> None:
    subprocess.run(
        ["sh", str(CELL / "make-certs.sh"), str(directory), *names], check=True, capture_output=True
    )


class TlsCell:
    def __init__(self, tmp: Path) -> None:
        self.pki = tmp / "pki"
        make_certs(self.pki, "router", "arm1", "operator", "monitor")
        make_certs(tmp / "rogue", "operator")  # the right name, signed by another CA
        p = self.pki
        self.router = Router(
            CELL / "router-tls.json5",
            f"tls/127.0.0.1:{free_port()}",
            {
                "transport/link/tls/root_ca_certificate": str(p / "ca.pem"),
                "transport/link/tls/listen_certificate": str(p / "router.pem"),
                "transport/link/tls/listen_private_key": str(p / "router.key"),
            },
        )
        self.sim = Sim()
        store_motion(tmp, "arm1")
        data = yaml.safe_load((CELL / "arm1-tls.yaml").read_text())
        data["zenoh"].update(
            listen=[f"tcp/127.0.0.1:{free_port()}"],
            connect=[self.router.endpoint],
            tls_root_ca=str(p / "ca.pem"),
            tls_certificate=str(p / "arm1.pem"),
            tls_private_key=str(p / "arm1.key"),
        )
        data["robot"].update(host="127.0.0.1", port=self.sim.port, lost_after=0.5)
        data["store"] = {"path": str(tmp / "arm1" / "motions")}
        data["generator"] = {"priority": 0}
        cfg = tmp / "arm1-tls.yaml"
        cfg.write_text(yaml.safe_dump(data))
        self.daemon = start_daemon(cfg)

    def cred(self, name: str, pki: Path | None = None) -> Credentials:
        d = pki or self.pki
        return Credentials(
            tls_root_ca=str(self.pki / "ca.pem"),
            tls_certificate=str(d / f"{name}.pem"),
            tls_private_key=str(d / f"{name}.key"),
        )

    def client(self, name: str) -> Client:
        return wait_client(lambda: Client(self.router.endpoint, A1, timeout=10, credentials=self.cred(name)))

    def close(self) -> None:
        self.daemon.stop()
        self.sim.stop()
        self.router.kill()


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TlsCell]:
    c = TlsCell(tmp_path_factory.mktemp("tls"))
    try:
        yield c
    finally:
        c.close()


def test_the_tls_router_has_the_same_rules_and_policies() -> None:
    a = zenoh.Config.from_file(str(CELL / "router.json5"))
    b = zenoh.Config.from_file(str(CELL / "router-tls.json5"))
    for key in ("access_control/rules", "access_control/policies", "access_control/default_permission"):
        assert json.loads(a.get_json(key)) == json.loads(b.get_json(key)), key


def test_operator_certificate_plays_monitor_certificate_only_reads(cell: TlsCell) -> None:
    with cell.client("operator") as op, cell.client("monitor") as mon:
        events = Feed(mon.session, mon.keys.events)  # the monitor reads events ...
        r = op.play("wave", goal=[0.42, 0.05, 0.30], tau=1.5)
        end = events.wait(lambda e: e.get("run_id") == r["run_id"] and bool(e.get("finished")))
        assert end["final_error"] < 1e-3
        assert mon.status()["mode"] in ("IDLE", "SETTLING")  # ... and status
        before = op.status()
        assert list(mon.session.get(mon.keys.play, payload=json.dumps({"motion": "wave"}), timeout=2.0)) == []
        mon.status()
        assert op.status()["run_id"] == before["run_id"]
        events.close()


@pytest.mark.parametrize("case", ["no-certificate", "another-ca", "wrong-root", "clear-text"])
def test_no_valid_certificate_no_connection(cell: TlsCell, case: str) -> None:
    endpoint, cred = cell.router.endpoint, None
    if case == "no-certificate":
        cred = Credentials(tls_root_ca=str(cell.pki / "ca.pem"))
    elif case == "another-ca":
        cred = cell.cred("operator", cell.pki.parent / "rogue")
    elif case == "wrong-root":  # a valid client certificate, but the router's is not trusted
        cred = Credentials(
            tls_root_ca=str(cell.pki.parent / "rogue" / "ca.pem"),
            tls_certificate=str(cell.pki / "operator.pem"),
            tls_private_key=str(cell.pki / "operator.key"),
        )
    else:
        endpoint = endpoint.replace("tls/", "tcp/")
    with pytest.raises(zenoh.ZError):
        zenoh.open(client_config((endpoint,), credentials=cred))
    with pytest.raises(NoDaemon):
        Client(endpoint, A1, timeout=2.0, credentials=cred)
