"""Teaching from live cameras: a camera that cannot be opened fails the teach, naming it; nothing stored."""

from __future__ import annotations

from pathlib import Path

from conftest import free_port
from daemon_helpers import running_daemon


def test_a_missing_camera_fails_the_teach_and_stores_nothing(tmp_path: Path) -> None:
    camera = {"source": "live", "left": str(tmp_path / "no-left-camera"), "right": str(tmp_path / "no-right")}
    with running_daemon(tmp_path, free_port(), camera=camera) as d:
        ok, err = d.get("dmp/teach", {"name": "live1", "seconds": 1.0}, timeout=30)
        assert not ok
        assert err["error"].startswith("live cameras: camera ") and "cannot be opened" in err["error"]
        ok, st = d.get("dmp/status")
        assert ok and st["store"]["motions"] == 0 and st["teaching"] is None
    assert not (tmp_path / "motions" / "live1.json").exists()
