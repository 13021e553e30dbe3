"""The distribution installs both packages and its console scripts."""

import importlib.metadata

import dmpctl
import dmpd


def test_version_matches_distribution() -> None:
    assert dmpd.__version__ == importlib.metadata.version("dmpd")


def test_console_scripts_declared() -> None:
    scripts = {
        ep.name: ep.value
        for ep in importlib.metadata.entry_points(group="console_scripts")
        if ep.dist is not None and ep.dist.name == "dmpd"
    }
    assert scripts["dmpd"] == "dmpd.service:main"
    assert scripts["dmpctl"] == "dmpctl.cli:main"
    assert dmpctl.__doc__
