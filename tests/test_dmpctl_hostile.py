"""dmpctl and the daemon facing hand-edited or hostile library files and payloads (findings 1, 6 and 9):
control characters are printed escaped, an out-of-range or 2-D motion file is refused with the reason instead
of crashing the client or the generator, a FIFO does not hang the library, error messages stay short."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator

import pytest
from conftest import free_port
from daemon_helpers import DaemonProcess, motion, running_daemon
from daemon_helpers import ctl as dmpctl

from dmpd.bus.payloads import PayloadError, parse_goal, parse_tau, parse_teach
from dmpd.config import Config
from dmpd.store import MotionStore

HOSTILE_TEXT = "\x1b[2J\x1b]0;owned\x07\rcarriage\u202ereversed"


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    tmp = tmp_path_factory.mktemp("hostile")
    lib = tmp / "motions"
    store = MotionStore(lib)
    m, demo = motion("wave")
    store.save(m, [demo])
    doc = m.to_dict()
    (lib / "ctrl.json").write_text(
        json.dumps({**doc, "name": "ctrl", "source": HOSTILE_TEXT, "created": "\r\x1b[K"})
    )
    (lib / "odd.json").write_text(json.dumps({**doc, "name": "odd", "tau": 1e300}))
    flat = {**doc, "name": "flat", "weights": doc["weights"][:2], "K": doc["K"][:2], "D": doc["D"][:2]}
    (lib / "flat.json").write_text(json.dumps({**flat, "x0": doc["x0"][:2], "g": doc["g"][:2]}))
    (lib / "nanfit.json").write_text(
        json.dumps({**doc, "name": "nanfit"}).replace('"rmse": ', '"rmse": NaN, "x": ')
    )
    os.mkfifo(lib / "pipe.json")
    with running_daemon(tmp, free_port()) as d:
        d.wait_generator()
        yield d


def ctl(daemon: DaemonProcess, capsys, *args: str) -> tuple[int, str, str]:
    return dmpctl(daemon, capsys, "--timeout", "20", *args)


def _raw_controls(text: str) -> list[str]:
    return [c for c in text if (not c.isprintable() and c not in "\n ") or c == "\u202e"]


def test_list_shows_every_motion_and_escapes_control_characters(daemon, capsys) -> None:
    code, out, _ = ctl(daemon, capsys, "list")
    assert code == 1  # broken files make list exit 1, but every motion is listed
    names = [line.split()[0] for line in out.splitlines()[1:]]
    assert names == ["ctrl", "flat", "nanfit", "odd", "pipe", "wave"], out
    assert _raw_controls(out) == [], repr(out)
    assert "\\x1b" in out
    rows = {line.split()[0]: line for line in out.splitlines()[1:]}
    assert "BROKEN" in rows["odd"] and "tau" in rows["odd"]
    assert "BROKEN" in rows["flat"] and "3 dimensions" in rows["flat"]
    assert "BROKEN" in rows["nanfit"] and "BROKEN" in rows["pipe"] and "not a regular file" in rows["pipe"]
    assert "BROKEN" not in rows["wave"] and "BROKEN" not in rows["ctrl"]


def test_show_escapes_control_characters(daemon, capsys) -> None:
    code, out, _ = ctl(daemon, capsys, "show", "ctrl")
    assert code == 0
    assert _raw_controls(out) == [], repr(out)
    assert "\\x1b[2J" in out and "\\u202e" in out


def test_play_wait_on_an_out_of_range_file_says_why_and_the_generator_lives(daemon, capsys) -> None:
    code, _, err = ctl(daemon, capsys, "play", "odd", "--wait")
    assert code == 1 and "tau" in err and "Traceback" not in err
    code, out, _ = ctl(daemon, capsys, "--json", "status")
    st = json.loads(out)
    assert code == 0 and st["generator"]["healthy"] and st["generator"]["restarts"] == 0


def test_plot_of_a_two_dimensional_file_is_a_clear_error(daemon, capsys, tmp_path) -> None:
    code, _, err = ctl(daemon, capsys, "plot", "flat", "-o", str(tmp_path / "flat.png"))
    assert code == 1 and "3 dimensions" in err and "IndexError" not in err
    assert not (tmp_path / "flat.png").exists()


def test_show_of_a_fifo_does_not_hang(daemon, capsys) -> None:
    code, _, err = ctl(daemon, capsys, "show", "pipe")
    assert code == 1 and "not a regular file" in err


@pytest.mark.parametrize(
    "parse",
    [
        lambda: parse_goal("dmp/goal", [1e308, 0.0, 0.0], Config().workspace),
        lambda: parse_goal("dmp/goal", [0.3, -1.7976931348623157e308, 0.3], Config().workspace),
        lambda: parse_tau("dmp/tau", 1e308),
        lambda: parse_teach("dmp/teach", {"name": "x", "seconds": 1e308}),
        lambda: parse_teach("dmp/teach", {"name": "x" * 10_000}),
    ],
)
def test_error_messages_stay_short_whatever_the_number(parse) -> None:
    with pytest.raises(PayloadError) as info:
        parse()
    assert len(str(info.value)) < 200, str(info.value)
