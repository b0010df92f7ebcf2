"""Rigid-body ground truth against closed-form dynamics and MuJoCo's own inverse dynamics."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from racer5.sim.dynamics import RigidBodyModel
from racer5.sim.robot import load_model

G = 9.81
L1, LC1, LC2, M1, M2, I1, I2, ARM = 0.7, 0.35, 0.25, 3.0, 2.0, 0.12, 0.05, 0.01

# A planar two-link arm in the x-z plane: at q = 0 it points along +x; the hinges turn about
# -y so that positive angles lift the arm (the textbook convention), gravity along -z.
TWO_LINK = f"""
<mujoco>
  <option gravity="0 0 -{G}"/>
  <worldbody>
    <body name="l1">
      <joint name="j1" type="hinge" axis="0 -1 0" armature="{ARM}"/>
      <inertial pos="{LC1} 0 0" mass="{M1}" diaginertia="{I1} {I1} {I1}"/>
      <body name="l2" pos="{L1} 0 0">
        <joint name="j2" type="hinge" axis="0 -1 0" armature="{ARM}"/>
        <inertial pos="{LC2} 0 0" mass="{M2}" diaginertia="{I2} {I2} {I2}"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def closed_form(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> tuple[np.ndarray, ...]:
    """Textbook inverse dynamics of the planar 2R arm (e.g. Siciliano et al., ch. 7)."""
    c2, s2 = np.cos(q[:, 1]), np.sin(q[:, 1])
    m11 = I1 + I2 + M1 * LC1**2 + M2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * c2) + ARM
    m12 = I2 + M2 * (LC2**2 + L1 * LC2 * c2)
    m22 = I2 + M2 * LC2**2 + ARM
    inertial = np.stack([m11 * qdd[:, 0] + m12 * qdd[:, 1], m12 * qdd[:, 0] + m22 * qdd[:, 1]], axis=1)
    h = M2 * L1 * LC2 * s2
    coriolis = np.stack([-h * (2 * qd[:, 0] * qd[:, 1] + qd[:, 1] ** 2), h * qd[:, 0] ** 2], axis=1)
    c1, c12 = np.cos(q[:, 0]), np.cos(q[:, 0] + q[:, 1])
    gravity = np.stack([(M1 * LC1 + M2 * L1) * G * c1 + M2 * LC2 * G * c12, M2 * LC2 * G * c12], axis=1)
    return inertial, coriolis, gravity


def samples(n: int, nv: int, seed: int = 0, scale: float = 1.0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    return tuple(rng.uniform(-scale, scale, (n, nv)) * s for s in (np.pi, 3.0, 10.0))


def test_two_link_parts_match_closed_form() -> None:
    rb = RigidBodyModel.from_mujoco(mujoco.MjModel.from_xml_string(TWO_LINK))
    q, qd, qdd = samples(500, 2)
    parts = rb.torques(q, qd, qdd)
    expected = closed_form(q, qd, qdd)
    for got, want in zip(parts, expected, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)


def test_two_link_gravity_at_horizontal_is_mgl() -> None:
    rb = RigidBodyModel.from_mujoco(mujoco.MjModel.from_xml_string(TWO_LINK))
    g = rb.torques(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2))).gravity[0]
    assert g[1] == pytest.approx(M2 * LC2 * G)
    assert g[0] == pytest.approx((M1 * LC1 + M2 * (L1 + LC2)) * G)


@pytest.fixture(scope="module", params=[0.0, 5.0], ids=["no-payload", "5kg"])
def racer(request: pytest.FixtureRequest) -> mujoco.MjModel:
    return load_model(request.param)


def in_range_samples(model: mujoco.MjModel, n: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(1)
    lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
    q = rng.uniform(np.maximum(lo, -np.pi), np.minimum(hi, np.pi), (n, 6))  # joint limits inactive
    return q, rng.normal(0, 2, (n, 6)), rng.normal(0, 10, (n, 6))


def test_racer5_parts_match_mj_rne_and_mj_inverse(racer: mujoco.MjModel) -> None:
    rb = RigidBodyModel.from_mujoco(racer)
    q, qd, qdd = in_range_samples(racer, 200)
    parts = rb.torques(q, qd, qdd)
    data = mujoco.MjData(racer)
    full = np.zeros((6, 6))
    rel = lambda got, want: np.abs(got - want).max() / max(np.abs(want).max(), 1e-3)  # noqa: E731
    for i in range(len(q)):
        data.qpos[:], data.qvel[:], data.qacc[:] = q[i], qd[i], qdd[i]
        mujoco.mj_inverse(racer, data)
        assert rel(parts.total[i], data.qfrc_inverse) < 1e-9
        mujoco.mj_fullM(racer, data, full)
        assert rel(parts.inertial[i], full @ qdd[i]) < 1e-9
        bias = np.zeros(6)
        mujoco.mj_rne(racer, data, 0, bias)  # Coriolis + gravity
        assert rel(parts.coriolis[i] + parts.gravity[i], bias) < 1e-9
        data.qvel[:] = 0
        mujoco.mj_forward(racer, data)  # mj_rne reads the velocity stage's cvel
        mujoco.mj_rne(racer, data, 0, bias)
        assert rel(parts.gravity[i], bias) < 1e-9


def test_bias_and_inverse_agree_with_torques(racer: mujoco.MjModel) -> None:
    rb = RigidBodyModel.from_mujoco(racer)
    q, qd, qdd = in_range_samples(racer, 20000)  # crosses the vectorization chunk size
    parts = rb.torques(q, qd, qdd)
    coriolis, gravity = rb.bias(q, qd)
    np.testing.assert_allclose(coriolis, parts.coriolis, atol=1e-10)
    np.testing.assert_allclose(gravity, parts.gravity, atol=1e-10)
    np.testing.assert_allclose(rb.inverse(q, qd, qdd), parts.total, atol=1e-9)


def test_scaled_model_scales_each_part() -> None:
    rb = RigidBodyModel.from_mujoco(load_model())
    q, qd, qdd = in_range_samples(load_model(), 50)
    base, half = rb.torques(q, qd, qdd), rb.scaled(0.5, 0.5).torques(q, qd, qdd)
    np.testing.assert_allclose(half.inertial, 0.5 * base.inertial, atol=1e-12)
    np.testing.assert_allclose(half.gravity, 0.5 * base.gravity, atol=1e-12)
