"""The grouped grid-sweep protocol, checked on generated data."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import mujoco
import numpy as np
import pytest

from racer5.acquisition.config import load_config
from racer5.acquisition.log import TRUTH, read_log
from racer5.acquisition.protocol import batches, episode_reference, grid_points_visited, plan_sweep
from racer5.config import ConfigError
from racer5.sim.robot import joint_limits, load_model

LIMITS = joint_limits(load_model())
PARTS = [c for c in TRUTH if c.startswith("truth/tau_")]


@pytest.fixture(scope="module")
def log(smoke_log: Path):
    return read_log(smoke_log)


def test_inside_a_segment_only_the_moving_joint_moves(log) -> None:
    moving = log["moving_joint"]
    q_ref, q_true = log["reference/q"], log["truth/q"]
    for seg in np.unique(log["segment"]):
        rows = np.flatnonzero((log["segment"] == seg) & (moving >= 0))
        if len(rows) == 0:
            continue
        j = int(moving[rows[0]])
        assert np.all(moving[rows] == j)
        others = [k for k in range(6) if k != j]
        span_ref = np.ptp(q_ref[rows][:, others], axis=0)
        np.testing.assert_array_equal(span_ref, 0.0)  # the reference holds the others exactly
        span_true = np.ptp(q_true[rows][:, others], axis=0)
        assert span_true.max() < 0.02  # ... and the arm, within the closed loop's tracking error
        assert np.ptp(q_ref[rows, j]) > 0.1


def test_joint_1_moves_only_when_the_speed_level_changes(log) -> None:
    q1 = log["reference/q"][:, 0]
    changed = np.flatnonzero(np.diff(q1) != 0) + 1
    episodes_where_j1_moves = set(log["episode"][changed])
    cfg = log.config
    plan = plan_sweep(load_config(preset="smoke"), LIMITS)
    first_of_level = {e.index for e in plan.episodes if e.group == 0}
    assert episodes_where_j1_moves <= first_of_level
    # and each of those episodes is the first of its speed level
    for e in first_of_level:
        level = plan.episodes[e].speed_level
        assert e == min(x.index for x in plan.episodes if x.speed_level == level)
    assert len(cfg["speed_levels"]) == len(first_of_level)


def test_every_configured_grid_point_is_visited() -> None:
    config = load_config(preset="smoke")
    plan = plan_sweep(config, LIMITS)
    visited = grid_points_visited(plan)
    for g, joints in enumerate(config.groups):
        grids = [config.grid.joint(j).points() for j in joints]
        expected = {tuple(round(float(x), 9) for x in p) for p in itertools.product(*grids)}
        assert expected <= visited[g], f"group {g + 1}"


def test_no_reset_between_moves_and_moves_are_between_neighbours() -> None:
    config = load_config(preset="demo")
    plan = plan_sweep(config, LIMITS)
    grids = [config.grid.joint(j).points() for j in range(6)]
    for prev, ep in itertools.pairwise(plan.episodes):
        end = prev.start.copy()
        for m in prev.moves:
            end[m.joint] = m.target
        np.testing.assert_array_equal(ep.start, end)  # each episode starts where the last ended
    for ep in plan.episodes:
        q = ep.start.copy()
        for m in ep.moves:
            i_from = int(np.argmin(np.abs(grids[m.joint] - q[m.joint])))
            i_to = int(np.argmin(np.abs(grids[m.joint] - m.target)))
            assert abs(i_from - i_to) == 1  # neighbouring grid points
            q[m.joint] = m.target


def test_wrist_is_swept_at_several_shoulder_elbow_configurations() -> None:
    config = load_config(preset="demo")
    plan = plan_sweep(config, LIMITS)
    for level in range(len(config.speed_levels)):
        wrist = [e for e in plan.episodes if e.group == 2 and e.speed_level == level]
        assert len(wrist) == config.configurations
        bases = set()
        for e in wrist:
            q = e.start.copy()
            for m in e.moves:
                if m.joint in (1, 2):
                    q[m.joint] = m.target
            bases.add((round(q[1], 9), round(q[2], 9)))
        assert len(bases) == config.configurations  # distinct gravity directions


def test_shuffle_permutes_configurations_with_the_seed() -> None:
    def wrist_bases(seed: int, shuffle: bool = True) -> list:
        plan = plan_sweep(load_config(preset="demo", seed=seed, shuffle=shuffle), LIMITS)
        return [tuple(e.moves[0].__dict__.values()) for e in plan.episodes if e.group == 2]

    assert wrist_bases(1) == wrist_bases(1)
    assert wrist_bases(1) != wrist_bases(2)
    assert wrist_bases(1, False) == wrist_bases(2, False)


def test_velocities_and_accelerations_stay_within_limits() -> None:
    for preset in ("smoke", "demo"):
        config = load_config(preset=preset)
        plan = plan_sweep(config, LIMITS)
        top = max(config.speed_levels)
        for ep in plan.episodes:
            ref = episode_reference(ep, config, LIMITS)[0]
            assert np.all(np.abs(ref.qd) <= top * LIMITS.speed * (1 + 1e-9))
            assert np.all(np.abs(ref.qdd) <= config.acceleration_fraction * LIMITS.acceleration * (1 + 1e-9))


def test_measured_speeds_in_the_log_respect_the_limits(log) -> None:
    assert np.all(np.abs(log["truth/qd"]) <= 1.05 * LIMITS.speed)


def test_truth_is_the_sum_of_its_parts_for_every_sample(log) -> None:
    total = sum(log[p] for p in PARTS)
    np.testing.assert_allclose(total, log["truth/tau"], atol=1e-9)


@pytest.mark.parametrize("which", ["closed-loop", "ideal"])
def test_mj_inverse_of_the_logged_mjcf_reproduces_the_rigid_body_part(which, smoke_log, smoke_ideal_log) -> None:
    log = read_log(smoke_log if which == "closed-loop" else smoke_ideal_log)
    model = mujoco.MjModel.from_xml_string(log.attrs["mjcf"])
    model.opt.timestep = log.attrs["sample_period"]
    data = mujoco.MjData(model)
    rigid = log["truth/tau_inertial"] + log["truth/tau_coriolis"] + log["truth/tau_gravity"]
    for k in range(0, len(log), 7):
        data.qpos[:], data.qvel[:], data.qacc[:] = (log[f"truth/{c}"][k] for c in ("q", "qd", "qdd"))
        mujoco.mj_inverse(model, data)
        np.testing.assert_allclose(data.qfrc_inverse, rigid[k], atol=1e-6)


def test_time_is_continuous_across_episodes(log) -> None:
    dt = log.attrs["sample_period"]
    np.testing.assert_allclose(np.diff(log["time"]), dt, atol=1e-9)
    assert np.all(np.diff(log["episode"]) >= 0) and np.all(np.diff(log["segment"]) >= 0)


def test_batches_do_not_depend_on_anything_but_the_plan() -> None:
    plan = plan_sweep(load_config(preset="demo"), LIMITS)
    got = batches(plan)
    assert sorted(i for b in got for i in b) == list(range(len(plan.episodes)))
    assert got == batches(plan_sweep(load_config(preset="demo"), LIMITS))


def test_excitation_protocol_starts_and_ends_at_rest_within_limits(tmp_path) -> None:
    config = load_config(preset="smoke", protocol="excitation")
    plan = plan_sweep(config, LIMITS)
    assert len(plan.episodes) == config.excitation.episodes
    for ep in plan.episodes[:3]:
        ref, _, joint = episode_reference(ep, config, LIMITS)
        np.testing.assert_allclose(ref.qd[[0, -1]], 0, atol=1e-9)
        assert np.all(joint == -2)
        assert np.all(ref.q >= LIMITS.position_lower) and np.all(ref.q <= LIMITS.position_upper)
        assert np.all(np.abs(ref.qd) <= LIMITS.speed) and np.ptp(ref.q, axis=0).min() > 0.01
        np.testing.assert_allclose(np.gradient(ref.q, config.sample_period, axis=0)[5:-5], ref.qd[5:-5], atol=2e-3)


def test_the_example_config_loads_and_plans() -> None:
    from pathlib import Path

    path = Path(__file__).parents[2] / "examples" / "sweep.toml"
    config = load_config(path)
    assert config.payload_kg == 1.0 and config.configurations == 4
    assert config.effects.deadzone.threshold[0] == 2.0 and config.effects.deadzone.threshold[1] == 1.5
    plan = plan_sweep(config, LIMITS)
    assert len(plan.episodes) == 3 * (1 + 1 + 4) and plan.n_samples > 100_000


def _plan(**kw):
    config = load_config(**kw)
    return config, plan_sweep(config, LIMITS)


def test_a_robot_time_cuts_the_grid_by_configurations_keeping_every_group() -> None:
    config, whole = _plan(preset="demo")
    _, cut = _plan(preset="demo", robot_time_s=300.0)
    longest = max(e.n_samples for e in whole.episodes) * config.sample_period
    assert 300.0 - longest < cut.duration <= 300.0 < whole.duration
    for level in range(len(config.speed_levels)):  # every group at every level, fewer wrist configurations
        assert {e.group for e in cut.episodes if e.speed_level == level} == {0, 1, 2}
    wrist = [e for e in cut.episodes if e.group == 2]
    assert 0 < len(wrist) < len([e for e in whole.episodes if e.group == 2])
    said = json.loads(cut.attributes["robot_time"])
    assert said["budget_s"] == 300.0 and said["planned_s"] == pytest.approx(cut.duration)
    assert cut.notes == said["notes"] and "grid: cut to fit 300 s: configurations per speed level" in cut.notes[0]
    # the grid's continuity is kept: every episode starts where the one before ended
    ends = [e.start.copy() for e in cut.episodes]
    for prev, nxt in zip(cut.episodes, ends[1:], strict=False):
        q = prev.start.copy()
        for m in prev.moves:
            q[m.joint] = m.target
        assert np.array_equal(q, nxt)


def test_a_budget_beyond_the_grid_is_said_not_padded() -> None:
    _, whole = _plan(preset="demo")
    _, long = _plan(preset="demo", robot_time_s=1000.0)
    assert [e.n_samples for e in long.episodes] == [e.n_samples for e in whole.episodes]
    assert "planned whole, not padded" in long.notes[0] and not whole.notes and not whole.attributes


def test_a_stream_protocol_is_planned_until_its_budget_is_spent() -> None:
    config, plan = _plan(preset="demo", protocol="excitation", robot_time_s=95.0)
    one = plan.episodes[0].n_samples * config.sample_period
    assert len(plan.episodes) == 9 and 95.0 - one < plan.duration <= 95.0
    _, default = _plan(preset="demo", protocol="excitation")  # the same episodes, as many as the budget holds
    assert all(np.array_equal(a.fourier, b.fourier) for a, b in zip(plan.episodes, default.episodes, strict=False))


def test_a_mix_shares_the_budget_between_protocols_in_order() -> None:
    _, plan = _plan(preset="smoke", robot_time_s=100.0, mix={"excitation": 0.6, "grid": 0.4})
    kinds = [e.kind for e in plan.episodes]
    n_exc = kinds.count("excitation")
    assert kinds[:n_exc] == ["excitation"] * n_exc == ["excitation"] * 5 and "excitation" not in kinds[n_exc:]
    assert [e.index for e in plan.episodes] == list(range(len(plan.episodes)))
    said = json.loads(plan.attributes["robot_time"])["protocols"]
    assert said["excitation"]["budget_s"] == pytest.approx(60.0) and said["grid"]["budget_s"] == pytest.approx(40.0)
    assert 60.0 - 10.002 < said["excitation"]["planned_s"] <= 60.0  # 10.002 s episodes: 5 of them


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"robot_time_s": float("nan")}, "robot_time_s: nan is not a finite number"),
        ({"robot_time_s": -5.0}, "robot_time_s: -5 is out of range"),
        ({"robot_time_s": 30.0}, "robot_time_s: 30 s is shorter than the grid's shortest plan that keeps every group"),
        ({"robot_time_s": 5.0, "protocol": "excitation"}, "robot_time_s: 5 s is shorter than one excitation episode"),
        ({"robot_time_s": 50.0, "mix": {"grid": 0.5, "excitaton": 0.5}}, "mix.excitaton: unknown protocol"),
        ({"robot_time_s": 50.0, "mix": {"grid": 0.5, "excitation": 0.6}}, "mix: the shares sum to 1.1, not 1"),
        ({"robot_time_s": 50.0, "mix": {"grid": float("nan")}}, "mix.grid: nan is not a finite number"),
        ({"mix": {"grid": 1.0}}, "mix: shares of the robot time need robot_time_s"),
        ({"robot_time_s": 100.0, "mix": {"grid": 0.95, "excitation": 0.05}}, "mix.excitation: 5 s is shorter than one"),
    ],
)
def test_bad_budgets_are_one_line(overrides: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=f"^{re.escape(message)}") as e:
        _plan(preset="demo", **overrides)
    assert "\n" not in str(e.value)


def test_the_cli_caps_a_sweep_and_refuses_a_bad_budget_with_exit_2(tmp_path: Path, capsys) -> None:
    from racer5.cli import main

    out = tmp_path / "capped.h5"
    assert main(["sweep", "--preset", "smoke", "--protocol", "excitation", "--robot-time-s", "25", "--mode", "ideal",
                 "--out", str(out), "--json"]) == 0  # fmt: skip
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["episodes"] == 2 and report["robot_seconds"] == pytest.approx(20.004)
    assert main(["sweep", "--preset", "smoke", "--robot-time-s", "-1", "--out", str(tmp_path / "bad.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--robot-time-s: -1 is out of range" in err and not (tmp_path / "bad.h5").exists()
