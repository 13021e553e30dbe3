"""The dry run's report, in-process (``dmpd.generator.dryrun``): a path through the singular band fails at the
margin, or without a margin at the simulated arm's own alarm; a feasible plan reports its duration, where it
is slowed and its peaks within the limits; joints outside the arm's ranges are refused, not planned."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from test_sim_reset_on_ack import ACROSS, _line

from dmpd.config import Config, RobotConfig
from dmpd.generator.dryrun import dry_run
from dmpd.robot.kinematics import HOME_JOINTS

CFG = Config()


def test_a_path_through_the_singular_band_fails_at_the_margin() -> None:
    a, b = ACROSS
    r = dry_run(CFG, {"motion": _line(a, b, "across").to_dict(), "start": a}, HOME_JOINTS)
    assert not r["feasible"] and r["failure"]["what"] == "singularity" and r["failure"]["joint"] == 5
    assert abs(r["failure"]["value_deg"]) < CFG.robot.singularity_margin_deg <= r["failure"]["limit_deg"]
    assert r["reason"].startswith("at (") and "J5 at" in r["reason"]


def test_without_a_margin_the_simulated_arms_alarm_is_the_reason() -> None:
    config = dataclasses.replace(CFG, robot=RobotConfig(singularity_margin_deg=0.0))
    a, b = ACROSS
    r = dry_run(config, {"motion": _line(a, b, "across").to_dict(), "start": a}, HOME_JOINTS)
    assert not r["feasible"] and r["failure"]["what"] == "alarm"
    assert "out_of_reach" in r["reason"] and "orientation not reached" in r["reason"]


def test_a_feasible_plan_says_how_long_where_it_is_slowed_and_its_peaks() -> None:
    motion = _line([0.40, 0.0, 0.35], [0.45, 0.10, 0.38], "step")
    r = dry_run(
        CFG,
        {"motion": motion.to_dict(), "tau": 0.3, "start": [0.40, 0.0, 0.35]},
        HOME_JOINTS,
        trajectory=True,
    )
    assert r["feasible"] and r["reason"] is None and r["duration_s"] > 0.3
    assert r["slowed"] and 0 < r["time_scale"]["min"] < 1  # tau 0.3 s is faster than the limits allow
    for name in ("velocity", "acceleration", "jerk"):
        c = r["cartesian"][name]
        assert np.all(np.asarray(c["peak"]) <= np.asarray(c["limit"]) * (1 + 1e-6)), (name, c)
    j = r["joints"]
    assert np.all(np.asarray(j["peak_speed_deg_s"]) < np.asarray(j["speed_limit_deg_s"]))
    assert j["min_abs_j5_deg"] >= j["singularity_margin_deg"]
    tr = r["trajectory"]
    assert len(tr["t"]) == len(tr["x"]) == len(tr["joints_deg"]) == r["cycles"]
    assert math.isclose(tr["t"][-1], r["duration_s"], abs_tol=1e-4)  # the last sample is the run's end
    assert np.allclose(tr["x"][-1], r["goal"], atol=2e-6)  # landed on the goal


def test_joints_outside_the_arms_ranges_are_refused_not_planned() -> None:
    motion = _line([0.40, 0.0, 0.35], [0.45, 0.10, 0.38], "step")
    r = dry_run(CFG, {"motion": motion.to_dict()}, [3.5, 0, 1.57, 0, 1.57, 0])
    assert not r["feasible"] and "joints" in r["reason"] and r["duration_s"] is None
