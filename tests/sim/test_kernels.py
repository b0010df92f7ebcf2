"""The compiled servo step (sim/kernels.py) against the numpy reference it replaces in the loop."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from racer5.sim import kernels
from racer5.sim.effects import DeadzoneConfig, EffectsConfig, FrictionConfig, SensorConfig
from racer5.sim.simulate import ControllerConfig, Simulator


def _reference_step(sim: Simulator, state: dict, k: dict, scale: np.ndarray | None) -> dict:
    """One period as the numpy objects compute it (what _lock_step did before the kernel)."""
    sen, servo, eff = sim.sensors, sim.servo, sim.effects
    qm = sen.encode(k["q"], k["noise"])
    vm = sen.velocity_step(state["vm"], qm, state["qm_prev"]) if sen.enabled else k["qd"].copy()
    integral = state["integral"].copy()
    u = servo.command(integral, k["q_ref"], k["qd_ref"], k["at_rest"], k["ff"], qm, vm, scale)
    tf = eff.friction(k["qd"])
    return {"qm": qm, "vm": vm, "u": u, "delivered": eff.deadzone(u), "tf": tf, "integral": integral}


@pytest.mark.parametrize(
    "effects, schedule",
    [
        (EffectsConfig(), False),
        (EffectsConfig(), True),
        (EffectsConfig(sensors=SensorConfig(enabled=False), deadzone=DeadzoneConfig(enabled=False)), False),
        (
            EffectsConfig(
                friction=FrictionConfig(enabled=False),
                sensors=SensorConfig(encoder_resolution=(0.0, 6e-6, 0.0, 6e-6, 6e-6, 6e-6)),
            ),
            False,
        ),
        (EffectsConfig.ideal(), True),
    ],
)
def test_the_kernel_computes_what_the_numpy_servo_does(effects: EffectsConfig, schedule: bool) -> None:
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
    scale = rng.uniform(0.2, 5.0, size=(b, nj)) if schedule else None
    expected = _reference_step(sim, state, k, scale)
    a = b - 2  # the two last rows have finished: untouched
    outs = {name: np.full((b, nj), 123.0) for name in ("qm", "vm", "u", "delivered", "tf")}
    control = np.zeros((b, 2, 2 * nj))
    vm, qm_prev, integral = state["vm"].copy(), state["qm_prev"].copy(), state["integral"].copy()
    kernels.servo_step(
        k["q"][:a], k["qd"][:a], k["noise"][:a], vm, qm_prev, integral, k["q_ref"][:a], k["qd_ref"][:a],
        k["at_rest"][:a], k["ff"][:a], np.ones((b, nj)) if scale is None else scale, scale is not None,
        **kernels.parameters(sim.sensors, sim.servo, sim.effects),
        out_qm=outs["qm"], out_vm=outs["vm"], out_u=outs["u"], out_delivered=outs["delivered"], out_tf=outs["tf"],
        control=control,
    )  # fmt: skip
    for name in ("qm", "vm", "u", "delivered", "tf"):
        np.testing.assert_allclose(outs[name][:a], expected[name][:a], rtol=1e-12, atol=1e-12, err_msg=name)
        assert np.all(outs[name][a:] == 123.0)
    np.testing.assert_allclose(integral[:a], expected["integral"][:a], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(integral[a:], state["integral"][a:])
    np.testing.assert_allclose(vm[:a], expected["vm"][:a], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(control[:a, 0, :nj], control[:a, 1, :nj])  # every substep
    np.testing.assert_allclose(control[:a, 0, :nj], expected["delivered"][:a], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(control[:a, 0, nj:], -expected["tf"][:a], rtol=1e-12, atol=1e-12)
    assert np.any(np.abs(expected["u"]) >= sim.effects.torque_limit) or not effects.saturation.enabled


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
