"""kill -9 in the middle of library writes leaves every motion readable (atomic rename, fsync)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from dmpd.store import MotionStore

HAMMER = textwrap.dedent(
    """
    import sys
    from daemon_helpers import motion
    from dmpd.store import MotionStore

    store = MotionStore(sys.argv[1])
    variants = [motion(n, bend=b) for n in ("a", "b", "c") for b in (0.01, 0.04)]
    i = 0
    while True:
        m, d = variants[i % len(variants)]
        store.save(m, [d] * (1 + i % 3), overwrite=True)
        if i % 2:
            store.delete(m.name)
        i += 1
        print(i, flush=True)
    """
)


@pytest.mark.parametrize("writes_before_kill", [3, 17, 40])
def test_kill_9_during_writes_leaves_every_motion_readable(tmp_path: Path, writes_before_kill: int) -> None:
    lib = tmp_path / "lib"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), *sys.path])}
    proc = subprocess.Popen(
        [sys.executable, "-c", HAMMER, str(lib)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        for _ in range(writes_before_kill):
            line = proc.stdout.readline()
            assert line, "the writer died on its own"
        os.kill(proc.pid, signal.SIGKILL)  # lands somewhere inside the next save or delete
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    store = MotionStore(lib)  # a fresh open, as after a reboot
    names = store.names()
    assert set(names) <= {"a", "b", "c"}
    for name in names:
        m = store.load(name)
        assert m.name == name
        assert len(store.demonstrations(name)) in (1, 2, 3)
    assert all(e["ok"] for e in store.entries())
    assert not [p for p in lib.iterdir() if p.name.startswith(".")], "temporary files survive the reopen"
