"""The experiment is faithful: every speed level reached, no teleport, a servo that settles,
learnable truth, labels that follow the motion. Asserted on generated logs."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from racer5.acquisition import fidelity
from racer5.acquisition.config import load_config
from racer5.acquisition.log import read_log
from racer5.acquisition.protocol import REST_SPEED
from racer5.config import ConfigError
from racer5.sim.effects import Effects
from racer5.sim.robot import joint_limits, load_model

LIMITS = joint_limits(load_model())


@pytest.fixture(scope="module")
def demo(demo_log: Path):
    return read_log(demo_log, channels=[*fidelity.CHANNELS, "truth/qdd"])


@pytest.fixture(scope="module")
def ideal(smoke_ideal_log: Path):
    return read_log(smoke_ideal_log)


def test_every_speed_level_is_reached_and_distinct(demo) -> None:
    levels = demo.config["speed_levels"]
    reached = fidelity.speeds_reached(demo, LIMITS.speed, levels)
    for row in reached:
        assert len(row["truth"]) == 6  # every joint moves at every level
        for name in row["truth"]:
            # the reference peaks at the level (durations rounded up to whole periods lower it
            # by at most one period over the move), and the arm follows it
            assert 0.985 * row["requested"] <= row["reference"][name] <= row["requested"] * (1 + 1e-9), name
            assert abs(row["truth"][name] / row["requested"] - 1) < 0.02, name
    for name in reached[0]["truth"]:
        peaks = [row["truth"][name] for row in reached]
        assert all(b > 1.2 * a for a, b in itertools.pairwise(peaks)), (name, peaks)


def test_no_teleport_at_episode_boundaries(demo) -> None:
    b = fidelity.boundary_jumps(demo)
    assert b["boundaries"] == len(np.unique(demo["episode"])) - 1 > 20
    assert max(b["max_jump"]) <= 1e-4, b  # rad: within the static-error bound
    assert max(b["max_speed"]) < REST_SPEED, b


def test_the_servo_settles_at_the_end_of_every_dwell(demo) -> None:
    s = fidelity.settling(demo)
    assert s["moves"] > 500
    assert max(s["median"]) <= 1e-4, s  # rad, on every joint


def test_a_held_joint_does_not_creep(demo) -> None:
    c = fidelity.creep(demo)
    assert min(c["held_samples"]) > 10000
    assert min(c["still_fraction"]) >= 0.99, c


def test_tracking_error_during_moves_is_real_but_bounded(demo) -> None:
    t = fidelity.tracking(demo)
    assert all(1e-5 < r < 5e-3 for r in t["rms"]), t  # rad: the nominal model is wrong, the servo good
    assert max(t["max"]) < 2e-2, t


def test_moving_labels_follow_the_motion(demo, ideal) -> None:
    for log in (demo, ideal):
        moving = log["moving_joint"]
        rows = np.arange(len(moving))
        labelled = moving >= 0
        j = np.clip(moving, 0, None)
        in_motion = (log["reference/qd"][rows, j] != 0) | (np.abs(log["truth/qd"][rows, j]) >= REST_SPEED)
        assert np.all(in_motion[labelled])
        # at rest (-1): every joint's reference rests, and the arm with it
        rest = moving == -1
        assert np.all(log["reference/qd"][rest] == 0)
        assert np.mean(np.abs(log["truth/qd"][rest]) < REST_SPEED) > 0.999
    # ideal mode: the sample where a move arrives at rest is not labelled moving
    arrived = (ideal["moving_joint"][:-1] >= 0) & (ideal["moving_joint"][1:] == -1)
    assert arrived.sum() > 10
    assert np.all(ideal["reference/qd"][1:][arrived] == 0)


def test_truth_qdd_means_what_the_format_doc_says(demo, ideal) -> None:
    # closed loop: the acceleration MuJoCo applied over the step (semi-implicit Euler)
    qd, qdd, ep = demo["truth/qd"], demo["truth/qdd"], demo["episode"]
    same = ep[1:] == ep[:-1]
    np.testing.assert_allclose(qd[1:][same], (qd[:-1] + 0.002 * qdd[:-1])[same], atol=1e-10)
    # ideal: the reference's analytic acceleration at the sample
    np.testing.assert_array_equal(ideal["truth/qdd"], ideal["reference/qdd"])


def test_ideal_deadzone_part_is_a_continuous_function_of_the_needed_torque(ideal) -> None:
    cfg = load_config(preset="smoke")
    effects = Effects(cfg.effects, LIMITS.torque)
    parts = ("inertial", "coriolis", "gravity", "friction")
    needed = sum(ideal[f"truth/tau_{p}"] for p in parts)
    band = np.array(cfg.effects.deadzone.compensation_band)
    expected = effects.deadzone_threshold * np.clip(needed / band, -1, 1)
    np.testing.assert_allclose(ideal["truth/tau_deadzone"], expected, atol=1e-9)


def test_an_unreachable_speed_level_is_refused_before_running() -> None:
    with pytest.raises(ConfigError) as err:
        load_config(preset="smoke", speed_levels=[0.2, 0.6])
    message = str(err.value)
    assert "\n" not in message
    for part in ("speed_levels: 0.6", "joint_1", "40 deg grid step", "s-curve", "reaches at most 0.486", "at least"):
        assert part in message, message


def test_the_refusal_is_one_line_on_the_command_line(racer5, tmp_path: Path) -> None:
    cfg = tmp_path / "fast.toml"
    cfg.write_text("speed_levels = [0.3, 0.9]\n")
    out = racer5("sweep", "--config", str(cfg), "--out", str(tmp_path / "x.h5"))
    assert out.returncode == 2
    assert (
        out.stderr.startswith("racer5: error: speed_levels: 0.9 is not reached on joint_")
        and out.stderr.count("\n") == 1
    )
    assert not (tmp_path / "x.h5").exists()


def test_repeated_speed_levels_are_refused() -> None:
    with pytest.raises(ConfigError, match="repeats a level"):
        load_config(preset="smoke", speed_levels=[0.1, 0.1])


def test_info_shows_the_fidelity_beside_the_request(racer5, smoke_log: Path) -> None:
    out = racer5("info", str(smoke_log), check=True).stdout
    assert "speed level 0.15   reached" in out and "episode boundary jump" in out and "error after dwell" in out
    import json

    info = json.loads(racer5("info", str(smoke_log), "--json", check=True).stdout)
    assert [s["requested"] for s in info["fidelity"]["speeds"]] == [0.15, 0.3]
