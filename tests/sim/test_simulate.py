"""The ideal and closed-loop data makers: truth bookkeeping, tracking, determinism."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from racer5.config import ConfigError, from_mapping
from racer5.sim.effects import EffectsConfig
from racer5.sim.robot import HOME_QPOS
from racer5.sim.simulate import TRUTH_PARTS, ControllerConfig, Reference, Simulator

DT = 0.002


def quintic_move(q0: np.ndarray, joint: int, delta: float, duration: float, hold: float = 0.2) -> Reference:
    t = np.arange(0.0, duration + hold, DT)
    s = np.clip(t / duration, 0.0, 1.0)
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    dp = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    ddp = (60 * s - 180 * s**2 + 120 * s**3) / duration**2
    q, qd, qdd = (np.tile(q0, (len(t), 1)) * k for k in (1.0, 0.0, 0.0))
    q[:, joint] += delta * p
    qd[:, joint] = delta * dp
    qdd[:, joint] = delta * ddp
    return Reference(q, qd, qdd)


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator(payload_kg=2.0)


@pytest.fixture(scope="module")
def moves() -> list[Reference]:
    return [quintic_move(HOME_QPOS, j, -0.8 if j in (0, 4) else 0.8, 0.7) for j in range(6)]


@pytest.fixture(scope="module")
def closed(sim: Simulator, moves: list[Reference]) -> list:
    return sim.closed_loop(moves, [np.random.default_rng(i) for i in range(len(moves))])


def parts_sum(rec) -> np.ndarray:
    return sum(rec[f"truth/{p}"] for p in TRUTH_PARTS)


def test_closed_loop_truth_parts_sum_to_the_motor_torque(closed: list) -> None:
    for rec in closed:
        np.testing.assert_allclose(parts_sum(rec), rec["truth/tau"], atol=1e-9)


def test_mj_inverse_on_the_true_state_reproduces_what_mujoco_applied(sim: Simulator, closed: list) -> None:
    data = mujoco.MjData(sim.model)
    for rec in closed:
        applied = rec["truth/tau"] - rec["truth/tau_friction"] - rec["truth/tau_deadzone"]
        for k in range(0, len(rec), 5):
            data.qpos[:], data.qvel[:], data.qacc[:] = (rec[f"truth/{c}"][k] for c in ("q", "qd", "qdd"))
            mujoco.mj_inverse(sim.model, data)
            np.testing.assert_allclose(data.qfrc_inverse, applied[k], atol=1e-6)
            rigid = sum(rec[f"truth/tau_{p}"][k] for p in ("inertial", "coriolis", "gravity"))
            np.testing.assert_allclose(data.qfrc_inverse, rigid, atol=1e-6)


def test_true_state_is_consistent_with_semi_implicit_euler(closed: list) -> None:
    rec = closed[1]
    q, qd, qdd = rec["truth/q"], rec["truth/qd"], rec["truth/qdd"]
    np.testing.assert_allclose(qd[1:], qd[:-1] + DT * qdd[:-1], atol=1e-12)
    np.testing.assert_allclose(q[1:], q[:-1] + DT * qd[1:], atol=1e-12)


TRACKING_BOUND = 0.02  # rad: stated bound on |q_true - q_ref| for these 0.7 s, 0.8 rad moves


def test_closed_loop_tracks_within_the_stated_bound(closed: list) -> None:
    for rec in closed:
        err = np.abs(rec["truth/q"] - rec["reference/q"])
        assert err.max() < TRACKING_BOUND
        assert err.max() > 1e-5  # the nominal model is wrong: tracking is not perfect
        # During the 0.2 s hold it creeps towards the target: the smoothed friction acts as a
        # steep damper at low speed, and the deadzone leaves a band of about threshold / Kp.
        final = np.abs(rec["truth/q"][-1] - rec["reference/q"][-1])
        assert final.max() < 0.01


def test_effects_act_on_the_closed_loop_motion(closed: list) -> None:
    rec = closed[1]  # joint 2 moves
    moving = np.abs(rec["truth/qd"][:, 1]) > 0.1
    assert np.all(np.abs(rec["truth/tau_friction"][moving, 1]) > 5.0)
    # the deadzone eats its threshold whenever the drive is commanded beyond it
    th = EffectsConfig().deadzone.threshold[1]
    big = np.abs(rec["truth/tau"][:, 1]) > th
    np.testing.assert_allclose(np.abs(rec["truth/tau_deadzone"][big, 1]), th)


def test_measured_channels_are_noisy_and_lagged_estimates_of_truth(closed: list) -> None:
    rec = closed[1]
    dq = rec["q"] - rec["truth/q"]
    assert 1e-6 < dq.std() < 1e-5
    lagged = np.abs(rec["qd"] - rec["truth/qd"])[:, 1].max()
    assert 0.005 < lagged < 0.5  # rad/s: an estimate, not the truth
    assert np.abs(rec["tau"] - rec["truth/tau"]).std() > 0.01


def test_same_seed_same_bits_other_seed_differs(sim: Simulator, moves: list[Reference]) -> None:
    a = sim.closed_loop(moves[:2], [np.random.default_rng(7), np.random.default_rng(8)])
    b = sim.closed_loop(moves[:2], [np.random.default_rng(7), np.random.default_rng(8)])
    c = sim.closed_loop(moves[:2], [np.random.default_rng(9), np.random.default_rng(8)])
    for name in a[0].channels:
        assert np.array_equal(a[0][name], b[0][name]), name
    assert not np.array_equal(a[0]["q"], c[0]["q"])
    assert np.array_equal(a[1]["q"], c[1]["q"])  # each episode has its own generator


def test_an_episode_does_not_depend_on_its_batch(sim: Simulator, moves: list[Reference], closed: list) -> None:
    alone = sim.closed_loop([moves[3]], [np.random.default_rng(3)])[0]
    for name in alone.channels:
        np.testing.assert_array_equal(alone[name], closed[3][name], err_msg=name)


def test_ideal_mode_is_the_exact_inverse(sim: Simulator, moves: list[Reference]) -> None:
    rec = sim.ideal(moves[1], np.random.default_rng(0))
    np.testing.assert_allclose(parts_sum(rec), rec["truth/tau"], atol=1e-9)
    data = mujoco.MjData(sim.model)
    for k in range(0, len(rec), 9):
        data.qpos[:], data.qvel[:], data.qacc[:] = (rec[f"truth/{c}"][k] for c in ("q", "qd", "qdd"))
        mujoco.mj_inverse(sim.model, data)
        rigid = sum(rec[f"truth/tau_{p}"][k] for p in ("inertial", "coriolis", "gravity"))
        np.testing.assert_allclose(rigid, data.qfrc_inverse, atol=1e-9)
    # beyond the compensation band the drive gets exactly what the motion needs: deadzone(tau) =
    # rigid + friction; inside it, the compensated command (continuous in the needed torque)
    rigid = sum(rec[f"truth/tau_{p}"] for p in ("inertial", "coriolis", "gravity"))
    needed = rigid + rec["truth/tau_friction"]
    outside = np.abs(needed) >= np.array(sim.effects_config.deadzone.compensation_band)
    assert outside.mean() > 0.5
    np.testing.assert_allclose(sim.effects.deadzone(rec["truth/tau"])[outside], needed[outside], atol=1e-9)
    np.testing.assert_allclose(rec["truth/tau"], sim.effects.compensate_deadzone(needed), atol=1e-12)
    assert not rec["truth/saturated"].any()


def test_ideal_truth_is_continuous_in_a_needed_torque_near_zero(sim: Simulator) -> None:
    """Holding still at poses where joint 1 needs almost nothing: no +-threshold flips."""
    q = np.tile(HOME_QPOS, (2001, 1))
    q[:, 1] = np.linspace(-0.3, 0.3, 2001)  # joint 2 swept through the poses; joint 1 needs ~0
    rec = sim.ideal(Reference(q, 0 * q, 0 * q), np.random.default_rng(0))
    needed = sum(rec[f"truth/tau_{p}"] for p in ("inertial", "coriolis", "gravity", "friction"))
    lift = rec["truth/tau"] - needed  # the deadzone part, a function of the needed torque
    band = np.array(sim.effects_config.deadzone.compensation_band)
    slope = sim.effects.deadzone_threshold / band
    dneeded = np.abs(np.diff(needed, axis=0))
    assert np.all(np.abs(np.diff(lift, axis=0)) <= slope * dneeded + 1e-9)


def test_ideal_mode_reports_saturation_as_its_own_part() -> None:
    sim = Simulator(
        payload_kg=5.0,
        effects=from_mapping(EffectsConfig, {"saturation": {"limit": [216, 20, 82, 34, 23, 18]}}),
    )
    stretched = np.tile([0, np.pi / 2, 0, 0, 0, 0], (10, 1))
    rec = sim.ideal(Reference(stretched, 0 * stretched, 0 * stretched), np.random.default_rng(0))
    assert rec["truth/saturated"][:, 1].all()
    np.testing.assert_allclose(np.abs(rec["truth/tau"][:, 1]), 20.0)
    np.testing.assert_allclose(parts_sum(rec), rec["truth/tau"], atol=1e-9)


def test_without_effects_closed_loop_measures_truth(moves: list[Reference]) -> None:
    sim = Simulator(effects=EffectsConfig.ideal())
    rec = sim.closed_loop([moves[2]], [np.random.default_rng(0)])[0]
    np.testing.assert_array_equal(rec["q"], rec["truth/q"])
    np.testing.assert_array_equal(rec["truth/tau_friction"], 0.0)
    np.testing.assert_array_equal(rec["tau"], rec["truth/tau"])


def test_reference_outside_the_limits_is_rejected(sim: Simulator) -> None:
    ref = quintic_move(HOME_QPOS, 4, 0.8, 0.7)  # wrist beyond +125 deg
    with pytest.raises(ConfigError, match=r"reference.position.joint_5: .* out of range"):
        sim.closed_loop([ref], [np.random.default_rng(0)])
    with pytest.raises(ConfigError, match=r"reference.speed.joint_3"):
        sim.ideal(quintic_move(HOME_QPOS, 2, 1.0, 0.1), np.random.default_rng(0))


def test_too_stiff_friction_for_the_step_is_a_config_error() -> None:
    stiff = from_mapping(EffectsConfig, {"friction": {"smoothing_velocity": 0.001}})
    with pytest.raises(ConfigError, match=r"physics_substeps"):
        Simulator(effects=stiff)


def test_physics_substeps_keep_the_bookkeeping_exact(moves: list[Reference]) -> None:
    sim = Simulator(controller=ControllerConfig(physics_substeps=4))
    rec = sim.closed_loop([moves[1]], [np.random.default_rng(0)])[0]
    np.testing.assert_allclose(parts_sum(rec), rec["truth/tau"], atol=1e-9)
    data = mujoco.MjData(sim.model)
    applied = rec["truth/tau"] - rec["truth/tau_friction"] - rec["truth/tau_deadzone"]
    for k in range(0, len(rec), 25):
        data.qpos[:], data.qvel[:], data.qacc[:] = (rec[f"truth/{c}"][k] for c in ("q", "qd", "qdd"))
        mujoco.mj_inverse(sim.model, data)
        np.testing.assert_allclose(data.qfrc_inverse, applied[k], atol=1e-6)
