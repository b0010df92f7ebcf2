"""Task motions (--protocol pick-place): synchronised moves of every joint at once between random
collision-free configurations, with dwells, at the sweep's speed levels."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from racer5.acquisition import tasks
from racer5.acquisition.config import load_config
from racer5.acquisition.excitation import ContactCheck
from racer5.acquisition.protocol import EXCITATION_ALL_JOINTS, episode_reference, moving_labels, plan_sweep
from racer5.config import ConfigError

SMALL = {"episodes": 3, "moves": 4}


@pytest.fixture(scope="module")
def planned():
    config = load_config(preset="smoke", protocol="pick-place", pick_place=SMALL)
    limits = config.robot_limits()
    return config, limits, plan_sweep(config, limits)


def test_a_synchronised_move_arrives_together_within_every_joints_limits() -> None:
    start, target = np.zeros(3), np.array([1.0, -0.25, 0.0])
    v, a = np.array([1.0, 0.1, 1.0]), np.array([4.0, 4.0, 4.0])
    q, qd, qdd = tasks.synchronised_move(start, target, v, a, "s-curve", 0.002)
    assert np.array_equal(q[-1], target) and np.allclose(qd[-1], 0) and np.allclose(qdd[-1], 0)
    assert np.all(qd[:, 2] == 0)  # a joint that does not move stays still
    # one profile for all: joint 2 at 0.1 rad/s sets the time (2.5 s of cruise plus the ramps)
    assert np.allclose(qd[:, 1] / -0.25, qd[:, 0] / 1.0)
    assert np.abs(qd).max(axis=0)[1] == pytest.approx(0.1, rel=1e-3) and np.all(np.abs(qd).max(axis=0) <= v + 1e-12)
    assert np.all(np.abs(qdd).max(axis=0) <= a + 1e-9)
    assert len(q) == tasks.move_samples(start, target, v, a, "s-curve", 0.002)
    assert len(q) * 0.002 == pytest.approx(0.25 / 0.1 + 1.5 * 0.1 / (4.0 * 0.25), abs=0.002)


def test_pick_place_keeps_the_limits_dwells_and_touches_nothing(planned) -> None:
    config, limits, plan = planned
    contact = ContactCheck(config.robot_xml())
    dwell = round(config.pick_place.dwell / config.sample_period)
    assert len(plan.episodes) == SMALL["episodes"] and {e.speed_level for e in plan.episodes} == {0, 1}
    for prev, ep in zip(plan.episodes, plan.episodes[1:], strict=False):
        assert np.array_equal(prev.waypoints[-1], ep.start)  # no jump between episodes
    for ep in plan.episodes:
        ref, seg, joint = episode_reference(ep, config, limits)
        assert len(ref.q) == ep.n_samples and np.array_equal(ref.q[0], ep.start)
        v = config.speed_levels[ep.speed_level] * limits.speed
        assert np.all(np.abs(ref.qd) <= v * (1 + 1e-9)) and np.all(ref.q >= limits.position_lower)
        assert np.all(np.abs(ref.qdd) <= config.acceleration_fraction * limits.acceleration * (1 + 1e-9))
        assert all(contact.contacts(q) == [] for q in ref.q[::10])
        for s, target in enumerate(ep.waypoints):
            rows = np.flatnonzero(seg == s)[1:] if s == 0 else np.flatnonzero(seg == s)
            moving = np.flatnonzero(np.abs(ref.qd[rows]).max(axis=1) > 0)
            # every joint that moves starts and stops with the others, then a dwell at rest at the target
            travel = target - ref.q[rows[0] - 1]
            for j in np.flatnonzero(travel):
                assert np.flatnonzero(ref.qd[rows, j])[[0, -1]].tolist() == moving[[0, -1]].tolist()
            assert len(rows) - moving[-1] - 1 >= dwell and np.array_equal(ref.q[rows[-1]], target)
        labels = moving_labels(joint, ref.qd, ref.qd)
        assert set(labels.tolist()) == {EXCITATION_ALL_JOINTS, -1}
        assert np.all((labels == EXCITATION_ALL_JOINTS) == (np.abs(ref.qd).max(axis=1) > 0))


def test_pick_place_is_the_same_for_the_same_seed_and_a_budget_takes_its_prefix(planned) -> None:
    config, limits, plan = planned
    again = plan_sweep(load_config(preset="smoke", protocol="pick-place", pick_place=SMALL), limits)
    assert all(np.array_equal(a, b) for ea, eb in zip(plan.episodes, again.episodes, strict=True)
               for a, b in zip(ea.waypoints, eb.waypoints, strict=True))  # fmt: skip
    other = plan_sweep(load_config(preset="smoke", protocol="pick-place", pick_place=SMALL, seed=1), limits)
    assert not np.array_equal(other.episodes[0].waypoints[0], plan.episodes[0].waypoints[0])
    budget = sum(e.n_samples for e in plan.episodes[:2]) * config.sample_period + 0.5
    capped = plan_sweep(load_config(preset="smoke", protocol="pick-place", pick_place=SMALL, robot_time_s=budget),
                        limits)  # fmt: skip
    assert len(capped.episodes) == 2 and capped.duration <= budget
    assert all(
        np.array_equal(a.waypoints[0], b.waypoints[0]) for a, b in zip(capped.episodes, plan.episodes, strict=False)
    )
    assert json.loads(capped.attributes["robot_time"])["protocols"]["pick-place"]["episodes"] == 2


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("moves", 0, "pick_place.moves: 0 is out of range"),
        ("dwell", float("nan"), "pick_place.dwell: nan is not a finite number"),
        ("margin", 0.5, "pick_place.margin: 0.5 is out of range"),
        ("episodes", -1, "pick_place.episodes: -1 is out of range"),
    ],
)
def test_bad_pick_place_fields_are_one_line(field: str, value: float, message: str) -> None:
    with pytest.raises(ConfigError, match=f"^{message}"):
        load_config(preset="smoke", pick_place={field: value})


def test_a_pick_place_sweep_runs_and_labels_every_joint_moving(tmp_path: Path, capsys) -> None:
    from racer5.acquisition.log import read_log
    from racer5.cli import main

    out, cfg = tmp_path / "task.h5", tmp_path / "task.toml"
    cfg.write_text("[pick_place]\nmoves = 3\n")
    assert main(["sweep", "--preset", "smoke", "--config", str(cfg), "--protocol", "pick-place", "--robot-time-s", "20",
                 "--out", str(out), "--quiet", "--json"]) == 0  # fmt: skip
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    log = read_log(out)
    assert report["robot_seconds"] <= 20 and log.attrs["protocol"] == "pick-place"
    moving = log["moving_joint"] == EXCITATION_ALL_JOINTS
    assert 0.3 < moving.mean() < 0.95 and set(np.unique(log["moving_joint"]).tolist()) == {-2, -1}
    still = np.abs(log["truth/qd"]).max(axis=1) < 0.01
    assert not np.any(moving & still & (np.abs(log["reference/qd"]).max(axis=1) == 0))
