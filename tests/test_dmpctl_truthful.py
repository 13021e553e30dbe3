"""dmpctl's output and exit codes tell the truth about the daemon: a pending goal is shown by status and by
the play it applies to, a tau with nothing running is refused, --json failures are JSON on stdout,
--version everywhere, `events`, a plot preview from where the arm is, a refused goal refused, cosmetics."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import free_port
from daemon_helpers import DaemonProcess, ctl, daemon_with_wave

from dmpctl.cli import BAR_FORMAT, main
from dmpd.config import Config, StoreConfig
from dmpd.vision import demo_recording


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    tmp = tmp_path_factory.mktemp("truthful")
    with daemon_with_wave(tmp, duration=1.0) as d:
        yield d


def test_a_goal_put_while_idle_is_shown_by_status_and_by_the_play_it_applies_to(daemon, capsys) -> None:
    pending = [0.41, 0.02, 0.33]
    code, _, _ = ctl(daemon, capsys, "goal", *map(str, pending))
    assert code == 0
    code, out, _ = ctl(daemon, capsys, "--json", "status")
    st = json.loads(out)
    assert st["pending_goal"] == pytest.approx(pending) and st["goal"] == pytest.approx(pending)
    code, out, _ = ctl(daemon, capsys, "status")
    assert "(pending: the next play without --goal goes there)" in out
    code, out, _ = ctl(daemon, capsys, "--json", "play", "wave", "--wait")
    assert code == 0
    r = json.loads(out)
    assert r["play"]["goal"] == pytest.approx(pending)
    assert r["end"]["final_error"] < 0.001  # and it really went there
    code, out, _ = ctl(daemon, capsys, "--json", "status")
    assert json.loads(out)["pending_goal"] is None  # taken by that play


def test_a_tau_put_with_nothing_running_is_refused_with_a_reason(daemon, capsys) -> None:
    code, out, err = ctl(daemon, capsys, "tau", "4")
    assert code == 1 and out == ""
    assert "nothing is playing" in err and "--tau" in err


def test_json_failures_are_a_json_document_on_stdout_with_the_same_exit_code(daemon, capsys) -> None:
    code, out, err = ctl(daemon, capsys, "--json", "play", "nosuch")
    assert code == 1 and err == ""
    e = json.loads(out)["error"]
    assert e["key"] == "dmp/play" and "no motion named 'nosuch'" in e["reason"]
    code, out, _ = ctl(daemon, capsys, "--json", "tau", "3")
    assert code == 1 and json.loads(out)["error"]["key"] == "dmp/tau"
    code = main(["--connect", f"tcp/127.0.0.1:{free_port()}", "--json", "status"])
    out = capsys.readouterr().out
    assert code == 1 and json.loads(out)["error"]["key"] == "connect"
    code, out, _ = ctl(daemon, capsys, "--json", "play", "wave", "--queue", "--start", "current")
    assert code == 2 and json.loads(out)["error"]["key"] == "usage"
    with pytest.raises(SystemExit) as e:
        main(["--json", "goal", "1", "2"])  # argparse's own usage error
    assert e.value.code == 2 and "goal" in json.loads(capsys.readouterr().out)["error"]["reason"]


@pytest.mark.parametrize("program", ["dmpctl.cli", "dmpd.service", "dmpd.robot.simserver"])
def test_every_program_has_a_version(program: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", program, "--version"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0 and r.stdout.split()[1] == "0.1.0", r.stderr


def test_status_shows_limits_and_workspace_and_counts_in_good_english(daemon, capsys) -> None:
    code, out, _ = ctl(daemon, capsys, "status")
    assert code == 0
    assert "limits    v 0.25 m/s" in out and "workspace [" in out
    assert "library   1 motion in " in out


def test_events_follows_the_event_key_readably(daemon, capsys) -> None:
    import threading

    done = threading.Event()

    def nudge() -> None:  # something to report once the subscriber runs: a refused put is an event
        while not done.wait(0.2):
            assert daemon.session is not None
            daemon.session.put("dmp/tau", "-1")

    threading.Thread(target=nudge, daemon=True).start()
    try:
        code, out, _ = ctl(daemon, capsys, "events", "--count", "1", "--seconds", "20")
    finally:
        done.set()
    assert code == 0
    line = out.splitlines()[0]
    assert " error   generator dmp/tau: " in line and "[key=dmp/tau" in line


def test_teach_seconds_with_a_recording_is_refused(daemon, capsys) -> None:
    code, _, err = ctl(daemon, capsys, "teach", "x", "--source", str(demo_recording()), "--seconds", "3")
    assert code == 1 and "seconds" in err and "drop --seconds" in err


def test_plot_previews_from_the_arm_and_refuses_a_goal_play_would_refuse(daemon, capsys, tmp_path) -> None:
    png = tmp_path / "preview.png"
    code, out, _ = ctl(daemon, capsys, "--json", "plot", "wave", "-o", str(png), "--goal", "0.9", "0", "0.3")
    assert code == 1 and "outside the workspace box" in json.loads(out)["error"]["reason"]
    assert not png.exists()
    code, out, _ = ctl(daemon, capsys, "--json", "status")
    arm = json.loads(out)["x"]
    code, out, _ = ctl(daemon, capsys, "--json", "plot", "wave", "-o", str(png), "--tau", "3")
    assert code == 0 and json.loads(out)["from"] == pytest.approx(arm)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_broken_pipe_message_when_the_reader_goes_away(daemon) -> None:
    ctl = f"{sys.executable} -m dmpctl.cli --connect {daemon.endpoint}"
    r = subprocess.run(
        f"{ctl} watch --json --rate 50 --count 100 | head -n 1",
        shell=True,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert json.loads(r.stdout)["mode"] == "IDLE"
    assert "Broken pipe" not in r.stderr and "Traceback" not in r.stderr and "Exception" not in r.stderr


def test_progress_bar_and_status_line_cosmetics(tmp_path: Path) -> None:
    from tqdm import tqdm

    line = tqdm.format_meter(100, 100, 1.0, prefix="teach wave", bar_format=BAR_FORMAT, postfix="stored")
    assert "100%, stored" in line
    from dmpd.service import Daemon

    d = Daemon(Config(store=StoreConfig(path=str(tmp_path / "m"))))
    d._gp_status = {"mode": "PLAYING", "motion": "wave", "progress": -0.0}
    assert d._idle_status() == "playing wave 0%"


def test_an_exported_motion_plays_with_the_generator_alone(daemon, capsys, tmp_path: Path) -> None:
    f = tmp_path / "wave.json"
    assert ctl(daemon, capsys, "export", "wave", "-o", str(f))[0] == 0
    r = subprocess.run(
        [sys.executable, "-m", "dmpd.generator", "--no-bus", "--virtual", "--play", str(f), "--seconds", "1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "schema_version" not in r.stderr and '"op": "stats"' in r.stdout
