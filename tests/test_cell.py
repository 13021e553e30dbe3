"""A cell on one machine: the shipped router config (user/password, access control by role) in a router
process, two daemons from the shipped arm configs with two simulated controllers over UDP, under two
prefixes; operator, monitor and intruder clients through the router. Ends with a router restart mid-motion."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cell_helpers import (
    ARMS,
    CELL,
    Feed,
    Router,
    Sim,
    arm_config,
    credentials,
    prefix,
    start_daemon,
    store_motion,
    wait_client,
    write_users,
)
from conftest import free_port
from daemon_helpers import motion

from dmpctl.cli import main as dmpctl_main
from dmpctl.client import Client, DmpdError, NoDaemon
from dmpd.bus.session import Credentials, client_config, is_loopback
from dmpd.config import load_config

A1, A2 = prefix("arm1"), prefix("arm2")
WAVE_GOAL = motion("wave")[0].g.tolist()


class Cell:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        write_users(tmp)
        self.router = Router(
            CELL / "router.json5",
            f"tcp/127.0.0.1:{free_port()}",
            {"transport/auth/usrpwd/dictionary_file": str(tmp / "users.txt")},
        )
        self.sims = [Sim() for _ in ARMS]
        self.daemons = []
        for arm, sim in zip(ARMS, self.sims, strict=True):
            store_motion(tmp, arm)
            cfg = arm_config(tmp, arm, self.router.endpoint, tmp / f"{arm}-users.txt", sim.port)
            self.daemons.append(start_daemon(cfg))

    def client(self, who: str, arm: str = "arm1") -> Client:
        cred = credentials(self.tmp, who)
        return wait_client(lambda: Client(self.router.endpoint, prefix(arm), timeout=10, credentials=cred))

    def close(self) -> None:
        for d in self.daemons:
            d.stop()
        for s in self.sims:
            s.stop()
        self.router.kill()


@pytest.fixture(scope="module")
def cell_up(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cell]:
    c = Cell(tmp_path_factory.mktemp("cell"))
    try:
        yield c
    finally:
        c.close()


@pytest.fixture
def cell(cell_up: Cell) -> Iterator[Cell]:
    """The module's cell, both arms at rest after each test: a run a test left playing or settling would
    make the next test's play refused (one run at a time)."""
    yield cell_up
    with cell_up.client("operator") as op:
        for c in (op, op.arm(A2)):
            states = Feed(c.session, c.keys.state)
            try:
                if c.status()["mode"] not in ("IDLE", "HOLD", "FAULT"):
                    c.stop()
                    states.wait(lambda s: s["mode"] in ("IDLE", "HOLD"))
            finally:
                states.close()


@pytest.mark.parametrize("name", ["arm1.yaml", "arm2.yaml", "arm1-tls.yaml", "arm2-tls.yaml"])
def test_shipped_arm_configs_are_valid(name: str) -> None:
    cfg = load_config(CELL / name)
    arm = name.split(".")[0].split("-")[0]
    assert cfg.zenoh.prefix == prefix(arm) and cfg.zenoh.connect and cfg.robot.backend == "melfa"
    assert all(is_loopback(ep) for ep in cfg.zenoh.listen)  # the cell reaches the daemon through the router
    assert (cfg.zenoh.user == arm) or (cfg.zenoh.tls_certificate or "").endswith(f"{arm}.pem")
    other = name.replace(arm, "arm2" if arm == "arm1" else "arm1")
    assert set(cfg.zenoh.listen).isdisjoint(load_config(CELL / other).zenoh.listen)  # side by side on one PC


def _finished(events: Feed, run_id: str) -> dict[str, Any]:
    return events.wait(lambda e: e.get("run_id") == run_id and bool(e.get("finished")))


def _play_to_end(c: Client, **play: Any) -> dict[str, Any]:
    events = Feed(c.session, c.keys.events)
    try:
        r = c.play("wave", **play)
        return _finished(events, r["run_id"])
    finally:
        events.close()


def test_operator_plays_both_arms_and_retargets_one_the_other_unaffected(cell: Cell) -> None:
    with cell.client("operator") as arm1:
        arm2 = arm1.arm(A2)
        feeds = {
            k: Feed(arm1.session, f"{p}/{k2}")
            for k, (p, k2) in {
                "s1": (A1, "state"),
                "s2": (A2, "state"),
                "e1": (A1, "events"),
                "e2": (A2, "events"),
            }.items()
        }
        g1, g2, new = [0.42, 0.05, 0.30], [0.44, 0.10, 0.32], [0.40, -0.05, 0.36]
        # long enough that arm 1 still plays once arm 2's play is planned and started (each is planned first)
        r1 = arm1.play("wave", goal=g1, tau=12.0)
        r2 = arm2.play("wave", goal=g2, tau=12.0)
        feeds["s1"].wait(lambda s: s["run_id"] == r1["run_id"] and s["mode"] == "PLAYING")
        feeds["s2"].wait(lambda s: s["run_id"] == r2["run_id"] and s["mode"] == "PLAYING")
        arm1.goal(new)  # through the router, mid-motion
        feeds["s1"].wait(lambda s: s["goal"] is not None and np.allclose(s["goal"], new))
        end1 = _finished(feeds["e1"], r1["run_id"])
        end2 = _finished(feeds["e2"], r2["run_id"])
        assert end1["final_error"] < 1e-3 and end2["final_error"] < 1e-3
        goals2 = [s["goal"] for s in feeds["s2"].log if s.get("run_id") == r2["run_id"] and s["goal"]]
        assert goals2 and all(np.allclose(g, g2) for g in goals2)  # arm 2 never saw arm 1's goal
        assert np.allclose(arm1.status()["x"], new, atol=1e-3)
        assert np.allclose(arm2.status()["x"], g2, atol=1e-3)
        for f in feeds.values():
            f.close()


def test_monitor_reads_but_its_goal_and_play_are_refused_and_change_nothing(cell: Cell) -> None:
    bad_goal = [0.33, 0.20, 0.45]
    with cell.client("operator") as op, cell.client("monitor") as mon:
        _play_to_end(op, goal=[0.42, 0.0, 0.30], tau=1.5)  # the last play: no goal put since
        state = Feed(mon.session, mon.keys.state)
        state.wait(lambda s: True)  # the monitor reads state ...
        assert [m["name"] for m in mon.motions()] == ["wave"]  # ... motions ...
        before = mon.status()  # ... and status
        mon.session.put(mon.keys.goal, json.dumps(bad_goal))
        with pytest.raises(DmpdError, match="does not show the goal"):  # dmpctl goal does not claim it
            mon.goal(bad_goal)
        refused = list(mon.session.get(mon.keys.play, payload=json.dumps({"motion": "wave"}), timeout=2.0))
        assert refused == []  # dropped at the router: no daemon ever saw it
        mon.status()  # same link, in order: the goal put passed (or was dropped) before this query
        after = op.status()
        assert after["run_id"] == before["run_id"] and after["mode"] == before["mode"]
        # a goal put since the last play would be the next play's goal: the monitor's did not count
        events = Feed(op.session, op.keys.events)
        ours = op.play("wave", tau=1.5)
        playing = state.wait(lambda s: s["run_id"] == ours["run_id"] and s["goal"] is not None)
        assert np.allclose(playing["goal"], WAVE_GOAL) and not np.allclose(playing["goal"], bad_goal)
        _finished(events, ours["run_id"])
        events.close()
        state.close()


def test_only_the_arms_publish_state_events_alive_and_answers(cell: Cell) -> None:
    forged_state = {"mode": "PLAYING", "pose": [9, 9, 9, 0, 0, 0], "s": 0.5}
    forged_fault = {"level": "error", "source": "generator", "message": "FAULT forged", "fault": "forged"}
    with cell.client("operator") as op, cell.client("monitor") as mon, cell.client("monitor") as obs:
        # obs: a third session that forges nothing (a session answers its own gets and liveliness queries)
        states, events = Feed(obs.session, obs.keys.state), Feed(obs.session, obs.keys.events)
        tokens = []
        for forger in (op, mon):
            forger.session.put(forger.keys.state, json.dumps(forged_state))
            forger.session.put(forger.keys.events, json.dumps(forged_fault))
            tokens.append(forger.session.liveliness().declare_token("cell1/arm3/dmp/alive"))
            tokens.append(
                forger.session.declare_queryable(
                    forger.keys.status, lambda q: q.reply(q.key_expr, json.dumps({"mode": "FORGED"}))
                )
            )
            with pytest.raises(DmpdError, match="replies from two processes"):  # its own session's answer
                forger.status()  # in order on the forger's link: its puts went before
        replies = list(obs.session.get(obs.keys.status, timeout=5.0))
        assert [json.loads(r.ok.payload.to_bytes())["mode"] != "FORGED" for r in replies] == [True]
        assert list(obs.session.liveliness().get("cell1/arm3/dmp/alive", timeout=2.0)) == []
        states.wait(lambda s: s["pose"] is not None)  # real samples flow after the forged ones
        assert all(s.get("pose") != forged_state["pose"] for s in states.log)
        assert all(e.get("message") != "FAULT forged" for e in events.log)
        assert obs.status()["pose"][:3] != [9, 9, 9]
        for t in tokens:
            t.undeclare()
        states.close()
        events.close()


def test_one_monitor_watches_every_arm_with_one_wildcard_subscription(cell: Cell) -> None:
    with cell.client("monitor") as mon:
        keys: set[str] = set()
        both = threading.Event()

        def on_sample(sample: Any) -> None:
            keys.add(str(sample.key_expr))
            if len(keys) == 2:
                both.set()

        sub = mon.session.declare_subscriber("cell1/*/dmp/state", on_sample)
        try:
            assert both.wait(30), keys
        finally:
            sub.undeclare()
        assert keys == {f"{A1}/state", f"{A2}/state"}
        alive = {str(r.ok.key_expr) for r in mon.session.liveliness().get("cell1/*/dmp/alive", timeout=5.0)}
        assert alive == {f"{A1}/alive", f"{A2}/alive"}


@pytest.mark.parametrize(
    "who",
    [
        pytest.param(None, id="no-credentials"),
        pytest.param(("operator", "wrong-password"), id="wrong-password"),
        pytest.param(("nobody", "whatever"), id="unknown-user"),
    ],
)
def test_wrong_credentials_cannot_connect(cell: Cell, who: tuple[str, str] | None) -> None:
    cred = None if who is None else Credentials(*who)
    with pytest.raises(NoDaemon, match="no dmpd answers"):
        Client(cell.router.endpoint, A1, timeout=2.0, credentials=cred)


def test_a_login_no_policy_names_gets_nothing(cell: Cell) -> None:
    import zenoh

    s = zenoh.open(client_config((cell.router.endpoint,), credentials=credentials(cell.tmp, "intruder")))
    try:
        assert list(s.liveliness().get(f"{A1}/alive", timeout=2.0)) == []
        assert list(s.get(f"{A1}/status", timeout=2.0)) == []
    finally:
        s.close()
    with pytest.raises(NoDaemon, match="nothing declares"):
        Client(cell.router.endpoint, A1, timeout=2.0, credentials=credentials(cell.tmp, "intruder"))


def test_operator_stop_stops_both_arms_while_a_monitor_floods_them(cell: Cell, capsys: Any) -> None:
    with cell.client("operator") as op, cell.client("monitor") as mon:
        arm2 = op.arm(A2)
        s1, s2 = Feed(op.session, f"{A1}/state"), Feed(op.session, f"{A2}/state")
        r1, r2 = op.play("wave", goal=[0.42, 0.05, 0.30], tau=6.0), arm2.play("wave", tau=6.0)
        s1.wait(lambda s: s["run_id"] == r1["run_id"] and s["mode"] == "PLAYING")
        s2.wait(lambda s: s["run_id"] == r2["run_id"] and s["mode"] == "PLAYING")
        flooding = threading.Event()

        def flood() -> None:  # a monitor hammering goals and plays: refused, and it must not matter
            while not flooding.is_set():
                for p in (A1, A2):
                    mon.session.put(f"{p}/goal", "[0.3, 0.2, 0.4]")
                    mon.session.put(f"{p}/tau", "60")

        t = threading.Thread(target=flood, daemon=True)
        t.start()
        try:
            argv = ["--connect", cell.router.endpoint, "--user", "operator"]
            argv += ["--password-file", str(cell.tmp / "operator.password"), "--prefix", A1, "--prefix", A2]
            assert dmpctl_main([*argv, "stop"]) == 0
            held1 = s1.wait(lambda s: s["mode"] == "HOLD")
            held2 = s2.wait(lambda s: s["mode"] == "HOLD")
        finally:
            flooding.set()
            t.join(5)
        out = capsys.readouterr().out
        assert f"[{A1}]" in out and f"[{A2}]" in out
        assert held1["tau"] is None or held1["tau"] != 60
        assert held2["run_id"] == r2["run_id"] or held2["run_id"] is None
        s1.close()
        s2.close()


def test_router_restart_mid_motion_arms_keep_playing_clients_reconnect(cell: Cell) -> None:
    import zenoh

    with cell.client("operator") as op:
        arm2 = op.arm(A2)
        runs = [op.play("wave", goal=[0.42, 0.05, 0.30], tau=6.0), arm2.play("wave", tau=6.0)]
        # a local observer on arm 1's robot PC: its loopback endpoint, with the arm's own login
        d1 = cell.daemons[0]
        local = zenoh.open(
            client_config(
                (f"tcp/127.0.0.1:{_listen_port(d1.config)}",),
                credentials=credentials_of_arm(cell.tmp, "arm1"),
            )
        )
        try:
            local_state = Feed(local, f"{A1}/state")
            before = local_state.wait(lambda s: s["run_id"] == runs[0]["run_id"] and s["mode"] == "PLAYING")
            cell.router.kill()
            # without the router the generator cycles on: the arm's own state keeps advancing
            later = local_state.wait(
                lambda s: (
                    s["run_id"] == runs[0]["run_id"] and (s["progress"] or 0) > before["progress"] + 0.05
                )
            )
            assert later["mode"] in ("PLAYING", "SETTLING")
            cell.router.start()
            # the operator's session reconnects by itself: the arms answer again through it
            for c, run in ((op, runs[0]), (arm2, runs[1])):
                st = wait_status(c)
                assert st["fault"] is None and st["generator"]["restarts"] == 0
                assert st["run_id"] == run["run_id"] or st["mode"] in ("IDLE", "SETTLING")
            end = local_state.wait(lambda s: s["mode"] == "IDLE", 30)  # idle: the run is over
            assert np.allclose(end["cmd"], [0.42, 0.05, 0.30], atol=1e-3)
            local_state.close()
        finally:
            local.close()


def credentials_of_arm(tmp: Path, arm: str) -> Credentials:
    line = (tmp / f"{arm}-users.txt").read_text().strip()
    user, _, password = line.partition(":")
    return Credentials(user, password)


def _listen_port(config: Path) -> int:
    import yaml

    return int(yaml.safe_load(config.read_text())["zenoh"]["listen"][0].rsplit(":", 1)[1])


def wait_status(c: Client, timeout: float = 30.0) -> dict[str, Any]:
    """The daemon's status once a get gets through again (the session reconnects on its own)."""
    import time

    from dmpctl.client import DmpdError

    deadline = time.monotonic() + timeout
    while True:
        try:
            return c.get(c.keys.status, timeout=1.0)
        except DmpdError:
            if time.monotonic() > deadline:
                raise


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--user", "operator"], "--user: give --password-file too"),
        (["--password-file", "pw.txt"], "--password-file: give --user too"),
        (["--tls-cert", "me.pem"], "--tls-cert and --tls-key go together"),
    ],
)
def test_dmpctl_credential_options_that_make_no_sense(args: list[str], message: str, capsys: Any) -> None:
    with pytest.raises(SystemExit) as exc:
        dmpctl_main([*args, "status"])
    assert exc.value.code == 2 and message in capsys.readouterr().err


def _as(cell: Cell, who: str, *args: str) -> list[str]:
    return [
        "--connect",
        cell.router.endpoint,
        "--user",
        who,
        "--password-file",
        str(cell.tmp / f"{who}.password"),
        *args,
    ]


def test_one_wildcard_watch_follows_both_arms_at_once(cell: Cell, capsys: Any) -> None:
    # `dmpctl --prefix 'cell1/*/dmp' watch` crashed with a traceback (a wildcard is no Keys prefix)
    with cell.client("operator") as op:
        arm2 = op.arm(A2)
        r1, r2 = op.play("wave", tau=3.0), arm2.play("wave", tau=3.0)
        code = dmpctl_main(
            _as(cell, "monitor", "--prefix", "cell1/*/dmp", "watch", "--json", "--count", "40")
        )
        docs = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
        assert code == 0 and len(docs) == 40
        assert {d["prefix"] for d in docs} == {A1, A2}  # each line says its arm, one session, both at once
        assert {d["run_id"] for d in docs if d["prefix"] == A1} <= {r1["run_id"], None}
        assert {d["run_id"] for d in docs if d["prefix"] == A2} <= {r2["run_id"], None}
        code = dmpctl_main(_as(cell, "monitor", "--prefix", "cell1/*/dmp", "watch", "--count", "6"))
        lines = capsys.readouterr().out.splitlines()
        assert code == 0 and all(line.split()[0] in (A1, A2) for line in lines), lines
        op.stop()
        arm2.stop()


def test_events_of_two_arms_at_once_and_status_of_every_arm(cell: Cell, capsys: Any) -> None:
    with cell.client("operator") as op:
        arm2 = op.arm(A2)

        def play_both() -> None:
            op.play("wave", tau=1.5)
            arm2.play("wave", tau=1.5)

        t = threading.Timer(1.0, play_both)  # while events is subscribed (it runs for 8 s)
        t.start()
        code = dmpctl_main(
            _as(cell, "monitor", "--prefix", A1, "--prefix", A2, "events", "--json", "--seconds", "8")
        )
        t.join()
        heads = {json.loads(line)["prefix"] for line in capsys.readouterr().out.splitlines()}
        assert code == 0 and heads == {A1, A2}
    assert dmpctl_main(_as(cell, "monitor", "--prefix", "cell1/*/dmp", "status")) == 0
    lines = capsys.readouterr().out.splitlines()
    assert {line.split()[0] for line in lines} == {A1, A2} and any(" mode " in f" {line} " for line in lines)


def test_arms_lists_the_arms_that_are_up_with_their_mode(cell: Cell, capsys: Any) -> None:
    assert dmpctl_main(_as(cell, "monitor", "--prefix", "cell1/*/dmp", "arms", "--json")) == 0
    arms = json.loads(capsys.readouterr().out)
    assert set(arms) == {A1, A2}
    assert len({a["zid"] for a in arms.values()}) == 2  # two daemons, each named by its own token
    assert all(a["mode"] in ("IDLE", "HOLD", "SETTLING", "PLAYING") for a in arms.values())
    assert dmpctl_main(_as(cell, "monitor", "--prefix", "cell1/*/dmp", "arms")) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == [A1, A2]


def test_a_monitors_refused_requests_say_so_at_once_and_tau_exits_1(cell: Cell, capsys: Any) -> None:
    # a monitor's play or stop waited the whole timeout and said "no reply within 5 s" (teach: "600 s"
    # after 0.6 s); its tau and obstacles exited 0 though nothing changed
    for args in (["play", "wave"], ["stop"], ["teach", "x"], ["ack"]):
        code = dmpctl_main(_as(cell, "monitor", "--prefix", A1, "--timeout", "60", *args))
        err = capsys.readouterr().err
        assert code == 1 and "refused or not answered" in err and "within" not in err, (args, err)
    code = dmpctl_main(_as(cell, "monitor", "--prefix", A1, "tau", "5"))
    assert code == 1 and "does not show the tau 5.0" in capsys.readouterr().err


def test_a_wildcard_prefix_is_refused_where_one_arm_is_meant(capsys: Any) -> None:
    for args, message in [
        (["--prefix", "cell1/*/dmp", "play", "wave"], "a wildcard is for watch, events, status, arms"),
        (["--prefix", "a//b", "status"], "'a//b': not a key expression"),
    ]:
        with pytest.raises(SystemExit) as e:  # a usage error, before anything connects
            dmpctl_main(args)
        assert e.value.code == 2 and message in capsys.readouterr().err
