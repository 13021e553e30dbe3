"""`make demo` (python examples/demo.py): the whole story runs, writes the plot and summary, and leaves
nothing running behind it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

DEMO = Path(__file__).resolve().parent.parent / "examples" / "demo.py"


def _children_of(pid: int) -> list[str]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        out += Path(f"/proc/{pid}/task/{task}/children").read_text().split()
    return out


def test_the_demo_runs_and_cleans_up(tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, str(DEMO), "--out", str(out), "--keep", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    for step in (
        "1. starting dmpd-melfa-sim",
        "2. teaching",
        "3. playing",
        "4. summary",
        "5. wrote",
        "6. shutting",
    ):
        assert step in r.stdout
    summary = json.loads((out / "demo_summary.json").read_text())
    assert summary["velocity_within_limits"] and summary["acceleration_within_limits"]
    assert summary["inside_workspace"]
    assert summary["final_error_to_new_goal_mm"] < 2.0
    assert summary["fit_rmse_mm"] < 2.0
    assert (out / "demo.png").read_bytes()[:4] == b"\x89PNG"
    log = (tmp_path / "run" / "dmpd.log").read_text()
    assert "stopping" in log and "MXT session with" in log and log.rstrip().endswith("closed")  # END sent
    assert _children_of(os.getpid()) == []
