"""Config: the shipped file is the defaults, and every bad value is refused naming its key."""

from __future__ import annotations

from pathlib import Path

import pytest

from dmpd.config import Config, ConfigError, config_from_dict, describe_schema, load_config

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_config_is_the_documented_defaults() -> None:
    assert load_config(ROOT / "config" / "dmpd.yaml") == Config()


def test_shipped_config_documents_every_key() -> None:
    shipped = (ROOT / "config" / "dmpd.yaml").read_text()
    assert describe_schema() in shipped


def test_values_are_converted() -> None:
    cfg = config_from_dict({"robot": {"backend": "melfa", "cycle": 0.0035}, "limits": {"jerk": [1, 2, 3]}})
    assert cfg.robot.backend == "melfa"
    assert cfg.robot.cycle == 0.0035
    assert cfg.limits.jerk == (1.0, 2.0, 3.0)
    assert cfg.limits.velocity == Config().limits.velocity


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"robot": {"port": "abc"}}, "robot.port: expected an integer"),
        ({"robot": {"port": 70000}}, "robot.port: must be in 1..65535"),
        ({"robot": {"backend": "kuka"}}, "robot.backend: expected one of 'sim', 'melfa'"),
        ({"robot": {"cycle": 0}}, "robot.cycle: must be a positive number of seconds below 1"),
        ({"robot": {"cycle": -0.0071}}, "robot.cycle: must be a positive number of seconds below 1"),
        ({"robot": {1: 2, "prot": 3}}, "robot.1: unknown key"),
        ({"teach": {"K": 10**400}}, "teach.K: expected a finite number"),
        ({"zenoh": {"prefix": "dmp/"}}, "zenoh.prefix: 'dmp/' is not a plain key prefix"),
        ({"robto": {}}, "robto: unknown key"),
        ({"robot": {"prot": 1}}, "robot.prot: unknown key"),
        ({"limits": {"velocity": [1, 2]}}, "limits.velocity: expected a list of 3 values"),
        ({"limits": {"velocity": [1, 2, -3]}}, "limits.velocity: every component must be > 0"),
        ({"limits": {"jerk": [1, 2, ".nan"]}}, "limits.jerk[2]: expected a finite number"),
        ({"workspace": {"min": [0, 0, 1], "max": [1, 1, 1]}}, "workspace.min[2]: must be below"),
        ({"generator": {"priority": True}}, "generator.priority: expected an integer"),
        ({"zenoh": {"multicast_scouting": "yes"}}, "zenoh.multicast_scouting: expected true or false"),
        ({"zenoh": {"listen": "tcp/1.2.3.4:1"}}, "zenoh.listen: expected a list"),
        ([1, 2], "config: expected a mapping"),
    ],
)
def test_bad_values_name_the_key(data: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace(".", r"\.")):
        config_from_dict(data)  # type: ignore[arg-type]


def test_nan_from_yaml_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text("limits:\n  jerk: [1, 2, .nan]\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: limits\.jerk\[2\]"):
        load_config(p)


def test_unreadable_and_invalid_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)


def test_store_path_follows_systemd_state_directory(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("STATE_DIRECTORY", "/var/lib/dmpd")
    assert Config().store_path() == Path("/var/lib/dmpd/motions")
    assert config_from_dict({"store": {"path": "/srv/m"}}).store_path() == Path("/srv/m")


def test_workspace_contains() -> None:
    ws = Config().workspace
    assert ws.contains((0.3, 0.0, 0.3))
    assert not ws.contains((0.3, 0.0, 0.7))
