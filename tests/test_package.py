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


def test_the_zenoh_cli_the_readme_uses_is_an_extra_of_its_own() -> None:
    requires = importlib.metadata.requires("dmpd") or []
    tools = [r for r in requires if 'extra == "tools"' in r]
    assert any(r.startswith("zenoh-cli") for r in tools), requires
