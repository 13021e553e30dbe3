"""Shared fixtures: free loopback ports and real Zenoh sessions on loopback."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest
import zenoh

from dmpd.bus.session import client_config, daemon_config
from dmpd.config import ZenohConfig

SLOW = {
    # a daemon, a generator process, a simulated controller process or a cell of them: seconds each
    "test_ack.py",
    "test_arm_feedback.py",
    "test_cell.py",
    "test_cell_tls.py",
    "test_client_api.py",
    "test_daemon_exposure.py",
    "test_dmpctl.py",
    "test_dmpctl_hostile.py",
    "test_dmpctl_motion.py",
    "test_dmpctl_truthful.py",
    "test_e2e.py",
    "test_e2e_arm_fault.py",
    "test_e2e_daemon_killed.py",
    "test_e2e_nonstop.py",
    "test_play_one_at_a_time.py",
    "test_dry_run.py",
    "test_e2e_demo.py",
    "test_e2e_fault.py",
    "test_forged_telemetry.py",
    "test_fuzz.py",
    "test_generator_process.py",
    "test_generator_threads.py",
    "test_lost_link_stop.py",
    "test_robot_factory.py",
    "test_robot_udp.py",
    "test_service.py",
    "test_service_library.py",
    "test_service_logs.py",
    "test_service_no_generator.py",
    "test_service_notify.py",
    "test_service_reload.py",
    "test_service_waits_for_controller.py",
    "test_sim_faults.py",
    "test_sim_server_cli.py",
    "test_store_crash.py",
    "test_systemd.py",
    "test_teach_sources.py",
    "test_vision_cli.py",
    # in-process, but whole rendered recordings, calibrations or injected disk faults: seconds each
    "test_store_faults.py",
    "test_generator_temporal_coupling.py",  # whole plays of learned demonstrations, a property over them
    "test_arm_model_in_use.py",  # whole plays against simulated arms, each identified
    "test_vision_calibration.py",
    "test_vision_pipeline.py",
    "test_run_records.py",  # a play through a daemon against the simulator as a separate process
}
"""Test files marked ``slow`` (``make test-fast`` leaves them out: ``pytest -m "not slow"``)."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.name in SLOW:
            item.add_marker(pytest.mark.slow)


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (bind to 0, read, close)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def zenoh_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def zenoh_pair(zenoh_endpoint: str) -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """A listening peer session (as the daemon has) and a client session connected to it."""
    peer = zenoh.open(daemon_config(ZenohConfig(listen=(zenoh_endpoint,))))
    client = zenoh.open(client_config((zenoh_endpoint,)))
    try:
        yield peer, client
    finally:
        client.close()
        peer.close()
