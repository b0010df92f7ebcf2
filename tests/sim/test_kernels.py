"""The compiled servo step (sim/kernels.py) against an independent numpy re-derivation of its law."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from racer5.sim import kernels
from racer5.sim.effects import DeadzoneConfig, EffectsConfig, FrictionConfig, SensorConfig
from racer5.sim.sensors import differentiate, filter_alpha
from racer5.sim.simulate import ControllerConfig, Simulator


def _reference_step(sim: Simulator, state: dict, k: dict, scale: np.ndarray | None) -> dict:
    """One servo period, vectorized over the batch: an independent re-derivation, not a copy of the kernel.

    Written from the documented equations: the encoder and the velocity filter of
    sim/sensors.py's docstring, the cascade of sim/servo.py's docstring with its gains derived
    here from ``ControllerConfig`` (``Kv = 2 zeta J w``, ``Kp = w / (2 zeta)``, ``Ki = Kv 2 pi
    integral_hz``, ``J`` the nominal joint inertia at home), and the drive's effects as the
    numpy ``Effects`` methods (friction, deadzone compensation, saturation, deadzone).
    """
    c, cfg, eff = sim.controller, sim.effects_config.sensors, sim.effects
    dt = c.servo_period
    w = 2 * np.pi * np.asarray(c.bandwidth_hz, dtype=float)
    kv = 2 * c.damping_ratio * sim.servo_inertia * w
    kp = w / (2 * c.damping_ratio)
    ki = kv * 2 * np.pi * c.integral_hz
    if scale is not None:  # gain scheduling: the velocity and integral gains follow the inertia
        kv, ki = kv * scale, ki * scale
    if cfg.enabled:  # encoder counts, then the low-pass of the backward difference
        qm = sim.sensors.encode(k["q"], k["noise"])
        alpha = 1.0 - np.exp(-2.0 * np.pi * cfg.velocity_cutoff_hz * dt)
        vm = state["vm"] + alpha * ((qm - state["qm_prev"]) / dt - state["vm"])
    else:
        qm, vm = k["q"].copy(), k["qd"].copy()
    v_set = k["qd_ref"] + kp * (k["q_ref"] - qm)  # position loop
    u = eff.saturate(eff.compensate_deadzone(k["ff"] + kv * (v_set - vm) + state["integral"]))
    # the integrator: reference at rest, outside the in-position window, not saturated pushing further
    runs = k["at_rest"] & (np.abs(k["q_ref"] - qm) >= c.in_position_window)
    runs &= ~((np.abs(u) >= eff.torque_limit) & ((v_set - vm) * u > 0))
    integral = state["integral"] + np.where(runs, ki * dt * (v_set - vm), 0.0)
    tf = eff.friction(k["qd"])
    return {"qm": qm, "vm": vm, "u": u, "delivered": eff.deadzone(u), "tf": tf, "integral": integral}


@pytest.mark.parametrize(
    "effects, schedule, named",
    [
        (EffectsConfig(), False, False),
        (EffectsConfig(), False, True),  # the NamedTuple blocks themselves, not the plain tuples
        (EffectsConfig(), True, False),
        (EffectsConfig(sensors=SensorConfig(enabled=False), deadzone=DeadzoneConfig(enabled=False)), False, False),
        (
            EffectsConfig(
                friction=FrictionConfig(enabled=False),
                sensors=SensorConfig(encoder_resolution=(0.0, 6e-6, 0.0, 6e-6, 6e-6, 6e-6)),
            ),
            False,
            False,
        ),
        (EffectsConfig.ideal(), True, False),
    ],
)
def test_the_kernel_computes_the_documented_servo_law(effects: EffectsConfig, schedule: bool, named: bool) -> None:
    sim = Simulator(effects, ControllerConfig(gain_schedule=schedule))
    rng = np.random.default_rng(7)
    b, nj = 9, 6
    state = {"vm": rng.normal(size=(b, nj)), "qm_prev": rng.normal(size=(b, nj)), "integral": rng.normal(size=(b, nj))}
    q = rng.normal(size=(b, nj))
    k = {
        "q": q,
        "qd": rng.normal(scale=0.3, size=(b, nj)),
        "noise": rng.normal(scale=1e-5, size=(b, nj)),
        "q_ref": q + rng.normal(scale=1e-3, size=(b, nj)),
        "qd_ref": rng.normal(scale=0.3, size=(b, nj)),
        "at_rest": rng.random((b, nj)) < 0.5,
        "ff": rng.normal(scale=50.0, size=(b, nj)),  # some beyond the torque limits: saturation, anti-windup
    }
    k["q_ref"][0] = q[0]  # inside the in-position window
    calm = slice(1, 5)  # rows whose servo state agrees with their motion: the integrator runs in some
    state["qm_prev"][calm] = q[calm] - k["qd"][calm] * sim.dt
    state["vm"][calm] = k["qd"][calm]
    k["ff"][calm] *= 0.02
    scale = rng.uniform(0.2, 5.0, size=(b, nj)) if schedule else None
    expected = _reference_step(sim, state, k, scale)
    a = b - 2  # the two last rows have finished: untouched
    outs = {name: np.full((b, nj), 123.0) for name in ("qm", "vm", "u", "delivered", "tf")}
    control = np.zeros((b, 2, 2 * nj))
    vm, qm_prev, integral = state["vm"].copy(), state["qm_prev"].copy(), state["integral"].copy()
    blocks = tuple(sim.kernel_params) if named else sim.kernel_params.plain()
    kernels.servo_step(
        k["q"][:a], k["qd"][:a], k["noise"][:a], k["q_ref"][:a], k["qd_ref"][:a], k["at_rest"][:a], k["ff"][:a],
        np.ones((b, nj)) if scale is None else scale, scale is not None, vm, qm_prev, integral, *blocks,
        outs["qm"], outs["vm"], outs["u"], outs["delivered"], outs["tf"], control,
    )  # fmt: skip
    for name in ("qm", "vm", "u", "delivered", "tf"):
        np.testing.assert_allclose(outs[name][:a], expected[name][:a], rtol=1e-12, atol=1e-12, err_msg=name)
        assert np.all(outs[name][a:] == 123.0)
    np.testing.assert_allclose(integral[:a], expected["integral"][:a], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(integral[a:], state["integral"][a:])
    np.testing.assert_allclose(vm[:a], expected["vm"][:a], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(qm_prev[:a], outs["qm"][:a])
    np.testing.assert_array_equal(control[:a, 0, :nj], control[:a, 1, :nj])  # every substep
    np.testing.assert_allclose(control[:a, 0, :nj], expected["delivered"][:a], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(control[:a, 0, nj:], -expected["tf"][:a], rtol=1e-12, atol=1e-12)
    assert np.any(np.abs(expected["u"]) >= sim.effects.torque_limit) or not effects.saturation.enabled
    changed = integral[:a] != state["integral"][:a]  # the integrator both ran and held
    assert np.any(changed) and not np.all(changed)


def test_the_compiled_velocity_filter_is_the_one_differentiate_runs() -> None:
    """kernels.lowpass, step by step, against sensors.differentiate over a whole record."""
    dt, fc = 0.002, 80.0
    x = np.cumsum(np.random.default_rng(3).normal(scale=1e-3, size=(500, 6)), axis=0)
    raw = np.zeros_like(x)
    raw[1:] = np.diff(x, axis=0) / dt
    alpha, y = filter_alpha(fc, dt), np.zeros_like(x)
    for i in range(1, len(x)):
        y[i] = [kernels.lowpass(float(y[i - 1, j]), float(raw[i, j]), alpha) for j in range(6)]
    np.testing.assert_allclose(y, differentiate(x, dt, fc), rtol=1e-9, atol=1e-12)


def test_a_closed_loop_episode_is_the_same_in_any_batch() -> None:
    """Element-wise kernels: an episode's bits do not depend on its batch neighbours."""
    from racer5.acquisition.config import load_config
    from racer5.acquisition.protocol import episode_reference, plan_sweep

    sim = Simulator()
    config = replace(load_config(preset="smoke"))
    plan = plan_sweep(config, sim.limits)
    refs = [episode_reference(e, config, sim.limits)[0] for e in plan.episodes[:3]]
    rngs = lambda: [np.random.default_rng(i) for i in range(3)]  # noqa: E731
    together = sim.closed_loop(refs, rngs())
    alone = sim.closed_loop(refs[1:2], rngs()[1:2])[0]
    for name in ("tau", "q", "truth/tau", "truth/tau_coriolis"):
        np.testing.assert_array_equal(together[1][name], alone[name], err_msg=name)
