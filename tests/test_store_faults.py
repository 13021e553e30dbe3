"""The motion library under faults (findings 4, 6 and the read-only part of 9), in-process on a real
directory.

A full disk (ENOSPC: a short write, then the error), a read-only one (EROFS) and a refused permission (EACCES)
are injected where the kernel returns them, at the store's boundary with the operating system (see
fs_faults.py: no test here can fill a real disk, and root ignores permissions). Files that are not regular
(a FIFO named ``x.json``) and motions that load but do not serialise (NaN in a stored fit) are real files.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
from pathlib import Path

import pytest
from daemon_helpers import demonstration, motion
from fs_faults import Disk

from dmpd import store as store_module
from dmpd.store import BrokenMotion, MotionStore, StoreReadOnly, StoreWriteError


@pytest.fixture
def disk(monkeypatch: pytest.MonkeyPatch) -> Disk:
    monkeypatch.setattr(store_module, "FS", store_module.FileSystem())
    d = Disk()
    d.install()
    return d


def _snapshot(path: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(path.iterdir())}


@pytest.mark.parametrize("free", [0, 1, 4000])
def test_an_overwrite_on_a_full_disk_keeps_the_old_motion_and_its_demonstrations(tmp_path, disk, free):
    lib = MotionStore(tmp_path)
    old, old_demo = motion("wave")
    lib.save(old, [old_demo])
    before = _snapshot(tmp_path)
    new, new_demo = motion("wave", bend=0.01, n=300)
    disk.free = free
    doc = {"format": "dmpd-motion", "version": 1, "motion": new.to_dict(), "demonstrations": []}
    doc["demonstrations"] = [{"t": new_demo.t.tolist(), "x": new_demo.x.tolist()}]
    with pytest.raises(StoreWriteError, match=r"No space left on device \(ENOSPC\)") as info:
        lib.import_document(doc, overwrite=True)
    assert "unchanged" in str(info.value)
    assert _snapshot(tmp_path) == before  # no temporary file left, not one byte changed
    assert lib.load("wave") == old
    [demo] = lib.demonstrations("wave")
    assert demo.t.tolist() == old_demo.t.tolist() and demo.t.size == 60


@pytest.mark.parametrize("code", ["EROFS", "EACCES"])
def test_a_refused_write_or_delete_says_why_and_changes_nothing(tmp_path, disk, code):
    lib = MotionStore(tmp_path)
    m, demo = motion("wave")
    lib.save(m, [demo])
    before = _snapshot(tmp_path)
    disk.refuse = code
    with pytest.raises(StoreWriteError, match=rf"\({code}\)"):
        lib.save(motion("wave", bend=0.02)[0], [demo], overwrite=True)
    with pytest.raises(StoreWriteError, match=rf"\({code}\)"):
        lib.save(motion("other")[0], [demo])
    with pytest.raises(StoreWriteError, match=rf"cannot remove motion 'wave'.*\({code}\)"):
        lib.delete("wave")
    assert _snapshot(tmp_path) == before
    assert lib.load("wave") == m


def test_a_read_only_library_opens_for_reading_and_refuses_writes_with_the_reason(tmp_path, disk):
    m, demo = motion("wave")
    MotionStore(tmp_path).save(m, [demo])
    disk.refuse = "EROFS"
    lib = MotionStore(tmp_path)  # raised "not writable by this user" before
    assert lib.read_only is not None and "EROFS" in lib.read_only
    assert lib.load("wave") == m and lib.entries()[0]["ok"]
    assert lib.export("wave")["motion"]["name"] == "wave"
    with pytest.raises(StoreReadOnly, match=r"read-only.*EROFS"):
        lib.save(motion("other")[0])
    with pytest.raises(StoreReadOnly, match="read-only"):
        lib.delete("wave")


def test_a_fifo_in_the_library_is_listed_as_broken_without_blocking(tmp_path):
    lib = MotionStore(tmp_path)
    m, demo = motion("wave")
    lib.save(m, [demo])
    os.mkfifo(tmp_path / "x.json")
    result: dict[str, object] = {}

    def read_all() -> None:
        result["entries"] = {e["name"]: e for e in lib.entries()}
        try:
            lib.load("x")
        except BrokenMotion as e:
            result["load"] = str(e)

    t = threading.Thread(target=read_all, daemon=True)
    t.start()
    t.join(60)  # a bound on a hang, not a timing: the read used to block forever on the FIFO
    assert not t.is_alive(), "reading the library blocked on a FIFO"
    entries = result["entries"]
    assert entries["wave"]["ok"]
    assert not entries["x"]["ok"] and "not a regular file" in entries["x"]["error"]
    assert "not a regular file" in result["load"]


@pytest.mark.parametrize("fit", ['{"rmse": NaN}', '{"rmse": Infinity}', '{"rmse": 1e999}'])
def test_a_motion_that_does_not_serialise_is_broken_and_the_listing_goes_on(tmp_path, fit):
    lib = MotionStore(tmp_path)
    m, demo = motion("zeta")
    lib.save(m, [demo])
    text = json.dumps({**m.to_dict(), "name": "alpha", "fit": {}}).replace('"fit": {}', f'"fit": {fit}')
    (tmp_path / "alpha.json").write_text(text)
    entries = lib.entries()
    assert [e["name"] for e in entries] == ["alpha", "zeta"]
    assert not entries[0]["ok"] and "alpha.json" in entries[0]["error"]
    assert entries[1]["ok"]
    json.dumps(entries, allow_nan=False)  # what the daemon sends: it raised "Out of range float values"


def test_overwrite_is_needed_in_the_document_to_replace_a_motion(tmp_path):
    lib = MotionStore(tmp_path)
    m, demo = motion("wave")
    lib.save(m, [demo])
    other = motion("wave", bend=0.01)[0]
    doc = {"format": "dmpd-motion", "version": 1, "motion": other.to_dict()}
    with pytest.raises(store_module.MotionExists, match="overwrite"):
        lib.import_document(doc, "wave")
    assert lib.load("wave") == m
    lib.import_document({**doc, "overwrite": True}, "wave")
    assert lib.load("wave") == other
    assert lib.demonstrations("wave") == []
    with pytest.raises(store_module.StoreError, match="overwrite"):
        lib.import_document({**doc, "overwrite": "yes"}, "wave")


def test_the_earlier_layout_is_still_read_without_blocking(tmp_path):
    m, _ = motion("wave")
    (tmp_path / "wave.json").write_text(json.dumps(m.to_dict()))
    os.mkfifo(tmp_path / "wave.demo.csv")
    lib = MotionStore(tmp_path)
    with pytest.raises(BrokenMotion, match="not a regular file"):
        lib.demonstrations("wave")
    assert demonstration().t.size == 60


@pytest.mark.slow
def test_a_real_full_file_system_keeps_the_old_motion(tmp_path):
    """The same on a real, tiny tmpfs where this machine allows mounting one (root with CAP_SYS_ADMIN):
    the kernel's own ENOSPC, no injection."""
    lib_dir = tmp_path / "lib"
    lib_dir.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(lib_dir)], capture_output=True, check=False
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({mounted.stderr.decode().strip()}); injected above")
    try:
        lib = MotionStore(lib_dir)
        old, old_demo = motion("wave")
        lib.save(old, [old_demo])
        before = _snapshot(lib_dir)
        new, _ = motion("wave", bend=0.01)
        new_demo = demonstration(bend=0.01, n=3000)  # ~200 KB of JSON: more than the 64 KB disk (stored as
        # given; learning from all 3000 samples took 13 s of this test and is not what it is about)
        with pytest.raises(StoreWriteError, match=r"No space left on device \(ENOSPC\)"):
            lib.save(new, [new_demo], overwrite=True)
        assert _snapshot(lib_dir) == before
        assert lib.load("wave") == old and len(lib.demonstrations("wave")[0].t) == 60
    finally:
        subprocess.run(["umount", str(lib_dir)], check=False)
