"""tools/import_graph.py (`make graph`): the import graph of this checkout has no arrow pointing upwards,
the daemon package never imports the client package, and an upward arrow is found when there is one."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "tools" / "import_graph.py"

_spec = importlib.util.spec_from_file_location("import_graph", SCRIPT)
assert _spec is not None and _spec.loader is not None
import_graph = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(import_graph)


@pytest.fixture(scope="module")
def arrows() -> dict[str, set[str]]:
    return import_graph.graph(REPO)


def test_this_checkout_has_no_upward_arrow(arrows: dict[str, set[str]]) -> None:
    assert {"dmpd.service", "dmpd.dmp", "dmpctl"} <= set(arrows)  # the files were found and read
    assert "dmpd.dmp" in arrows["dmpd.learn"]
    assert import_graph.upward(arrows) == []


def test_the_daemon_package_never_imports_the_client_package(arrows: dict[str, set[str]]) -> None:
    daemon_parts = [p for p in arrows if p == "dmpd" or p.startswith("dmpd.")]
    assert daemon_parts
    assert [(p, t) for p in daemon_parts for t in arrows[p] if t == "dmpctl"] == []
    for path in (REPO / "daemon").rglob("*.py"):  # also as plain text: no import of it at all
        text = path.read_text(encoding="utf-8")
        assert "import dmpctl" not in text and "from dmpctl" not in text, path


def _tree(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        f = root / name
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    return root


def test_an_upward_arrow_is_found_and_fails_the_command(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "daemon/dmpd/__init__.py": "",
            "daemon/dmpd/service.py": "from dmpd.dmp import step\n",
            "daemon/dmpd/dmp/__init__.py": "from .fit import fit\n",
            "daemon/dmpd/dmp/fit.py": "def fit():\n    from dmpd import service  # inside a function\n",
            "daemon/dmpd/store.py": "import json\n",
            "clients/dmpctl/__init__.py": "from dmpd.store import x\n",
            "daemon/dmpd/demo.py": "from dmpctl.client import Client\n",
        },
    )
    arrows = import_graph.graph(root)
    assert arrows["dmpd.service"] == {"dmpd.dmp"}
    assert arrows["dmpctl"] == {"dmpd.store"}
    assert import_graph.upward(arrows) == [("dmpd.demo", "dmpctl"), ("dmpd.dmp", "dmpd.service")]
    r = subprocess.run([sys.executable, str(SCRIPT), str(root)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert (
        "upward:\n  dmpd.demo [wiring] -> dmpctl [clients]\n  dmpd.dmp [maths] -> dmpd.service [wiring]"
        in (r.stdout)
    )


def test_the_command_on_this_checkout_says_so() -> None:
    r = subprocess.run([sys.executable, str(SCRIPT)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout
    assert r.stdout.rstrip().endswith("no upward arrow")
    assert "dmpd.service [wiring] -> " in r.stdout
