"""dmpctl against a running dmpd: exit codes (0 ok, 1 error, 2 usage), --json outputs, help, no daemon."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import free_port
from daemon_helpers import DaemonProcess, ctl, motion, running_daemon

from dmpctl.cli import main
from dmpd.store import MotionStore
from dmpd.vision import demo_recording


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    tmp = tmp_path_factory.mktemp("dmpctl")
    m, demo = motion("wave")
    MotionStore(tmp / "motions").save(m, [demo])
    with running_daemon(tmp, free_port()) as d:
        d.wait_generator()  # a plot of a play plans it from the arm: the generator must be there
        yield d


def test_help_teaches_with_examples(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "dmpctl play wave --goal 0.4 0.1 0.3 --wait" in text and "exit codes" in text
    assert "zenoh --mode client --connect tcp/127.0.0.1:7447 put -k dmp/goal" in text
    with pytest.raises(SystemExit):
        main(["play", "--help"])
    text = capsys.readouterr().out
    assert "examples:" in text and "approach a start point first" in text and "dmpctl teach" not in text


@pytest.mark.parametrize(
    "args",
    [
        [],
        ["bogus"],
        ["play"],
        ["goal", "1", "2"],
        ["tau", "-1"],
        ["obstacles", "1,2"],
        ["--timeout", "0", "status"],
        ["play", "wave", "--tau", "2", "--duration", "3"],
    ],
)
def test_usage_errors_exit_2(capsys, args: list[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(args)
    assert e.value.code == 2
    assert "usage:" in capsys.readouterr().err


def test_no_daemon_is_said_clearly(capsys) -> None:
    code = main(["--connect", f"tcp/127.0.0.1:{free_port()}", "status"])
    assert code == 1
    assert "no dmpd answers" in capsys.readouterr().err


def test_a_zenoh_peer_without_dmpd_is_not_a_daemon(capsys, zenoh_endpoint: str, zenoh_pair) -> None:
    code = main(["--connect", zenoh_endpoint, "status"])  # the pair's peer listens there, no dmpd token
    assert code == 1 and "nothing declares dmp/alive" in capsys.readouterr().err


def test_status_text_and_json(daemon, capsys) -> None:
    code, out, _ = ctl(daemon, capsys, "status")
    assert code == 0 and out.startswith("dmpd 0.1.0") and "library   1 motion in" in out
    code, out, _ = ctl(daemon, capsys, "status", "--json")
    assert code == 0 and json.loads(out)["store"]["motions"] == 1
    code, out, _ = ctl(daemon, capsys, "--json", "status")
    assert code == 0 and "version" in json.loads(out)


def test_list_show_export_import_rm(daemon, capsys, tmp_path: Path) -> None:
    code, out, _ = ctl(daemon, capsys, "list")
    assert code == 0 and out.splitlines()[1].startswith("wave ")
    code, out, _ = ctl(daemon, capsys, "--json", "list")
    assert [e["name"] for e in json.loads(out)] == ["wave"]
    code, out, _ = ctl(daemon, capsys, "show", "wave")
    assert code == 0 and "bases     10" in out
    code, out, _ = ctl(daemon, capsys, "show", "wave", "--json")
    assert json.loads(out)["motion"]["name"] == "wave"
    f = tmp_path / "wave.json"
    assert ctl(daemon, capsys, "export", "wave", "-o", str(f))[0] == 0
    assert json.loads(f.read_text())["format"] == "dmpd-motion"
    code, _, err = ctl(daemon, capsys, "import", str(f))
    assert code == 1 and "exists" in err
    code, out, _ = ctl(daemon, capsys, "--json", "import", str(f), "--name", "wave2")
    assert code == 0 and json.loads(out) == {"imported": "wave2"}
    code, out, _ = ctl(daemon, capsys, "--json", "list")
    assert [e["name"] for e in json.loads(out)] == ["wave", "wave2"]
    assert ctl(daemon, capsys, "rm", "wave2")[0] == 0
    code, _, err = ctl(daemon, capsys, "rm", "wave2")
    assert code == 1 and "no motion named 'wave2'" in err
    code, _, err = ctl(daemon, capsys, "show", "../etc")
    assert code == 1 and "not a valid motion name" in err
    (tmp_path / "junk.json").write_text("[1, 2")
    code, _, err = ctl(daemon, capsys, "import", str(tmp_path / "junk.json"))
    assert code == 1 and "cannot read a motion document" in err


def test_plot_writes_a_png(daemon, capsys, tmp_path: Path) -> None:
    out_png = tmp_path / "wave.png"
    code, out, _ = ctl(
        daemon, capsys, "--json", "plot", "wave", "-o", str(out_png), "--goal", "0.4", "0.1", "0.3"
    )
    assert code == 0 and json.loads(out)["plot"] == str(out_png)
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_teach_and_recognize(daemon, capsys) -> None:
    code, out, _ = ctl(daemon, capsys, "--json", "teach", "shipped", "--source", str(demo_recording()))
    assert code == 0
    r = json.loads(out)
    assert r["name"] == "shipped" and r["fit"]["rmse"] < 0.002
    code, _, err = ctl(daemon, capsys, "teach", "shipped", "--source", str(demo_recording()))
    assert code == 1 and "--overwrite" in err
    code, out, _ = ctl(daemon, capsys, "teach", "shipped", "--source", str(demo_recording()), "--overwrite")
    assert code == 0 and out.startswith("stored shipped: ") and "fit RMSE" in out
    code, out, _ = ctl(daemon, capsys, "--json", "recognize", "--source", str(demo_recording()))
    assert code == 0 and json.loads(out)["ranking"][0]["name"] == "shipped"


def test_a_broken_library_file_makes_list_exit_1(daemon, capsys) -> None:
    broken = daemon.config.parent / "motions" / "broken.json"
    broken.write_text("{")
    try:
        code, out, _ = ctl(daemon, capsys, "list")
        assert code == 1 and "BROKEN" in out
    finally:
        broken.unlink()
