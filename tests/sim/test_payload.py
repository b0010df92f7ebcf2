"""A payload as a rigid body: its MJCF is what it says, its torque is exactly what it adds to the arm,
its parameters round-trip, and a body that cannot exist is refused in one line."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from racer5.config import ConfigError
from racer5.sim.dynamics import RigidBodyModel
from racer5.sim.payload import Payload, payload_body, payload_torque
from racer5.sim.robot import load_model, model_xml

TOOL = Payload(2.0, (0.01, -0.02, 0.06), (0.004, 0.005, 0.003, 0.0002, -0.0001, 0.0003))


def test_the_mjcf_carries_the_payload_exactly() -> None:
    model = load_model(xml=model_xml(TOOL))
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "payload")
    assert model.body_mass[b] == pytest.approx(2.0)
    np.testing.assert_allclose(model.body_ipos[b], TOOL.com_m, atol=1e-12)
    # MuJoCo diagonalises a full inertia: the same principal moments
    np.testing.assert_allclose(np.sort(model.body_inertia[b]), np.linalg.eigvalsh(TOOL.inertia_matrix()), rtol=1e-9)


def test_the_payload_torque_is_what_the_payload_adds_to_mujocos_inverse_dynamics() -> None:
    rng = np.random.default_rng(3)
    q, qd, qdd = rng.uniform(-1, 1, (3, 5, 6))
    bare, loaded = load_model(), load_model(xml=model_xml(TOOL))

    def inverse(model: mujoco.MjModel) -> np.ndarray:
        data, out = mujoco.MjData(model), []
        for k in range(len(q)):
            data.qpos[:], data.qvel[:], data.qacc[:] = q[k], qd[k], qdd[k]
            mujoco.mj_inverse(model, data)
            out.append(data.qfrc_inverse.copy())
        return np.array(out)

    added = inverse(loaded) - inverse(bare)
    rigid = RigidBodyModel.from_mujoco(bare)
    got = payload_torque(rigid, payload_body(model_xml(0.0)), TOOL, q, qd, qdd)
    np.testing.assert_allclose(got, added, rtol=1e-8, atol=1e-9)
    assert np.abs(added).max() > 1.0  # N m: a 2 kg tool is not nothing


def test_the_ten_parameters_round_trip() -> None:
    again = Payload.from_parameters(TOOL.parameters())
    assert again.mass_kg == pytest.approx(TOOL.mass_kg)
    np.testing.assert_allclose(again.com_m, TOOL.com_m, atol=1e-12)
    np.testing.assert_allclose(again.inertia, TOOL.inertia, atol=1e-12)


def test_a_point_mass_is_the_old_payload() -> None:
    assert model_xml(Payload(2.0)) == model_xml(2.0) and model_xml(Payload(0.0)) == model_xml(0.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mass_kg": 6.0}, "payload_kg: 6.0 is out of range"),
        ({"mass_kg": float("nan")}, "payload_kg: nan is out of range"),
        ({"mass_kg": 1.0, "com_m": (0.0, 0.0, 0.9)}, "within 0.5 m"),
        ({"mass_kg": 1.0, "com_m": (0.0, float("inf"), 0.0)}, "3 finite numbers"),
        ({"mass_kg": 1.0, "inertia": (-0.01, 0.01, 0.01, 0, 0, 0)}, "a principal moment is negative"),
        ({"mass_kg": 1.0, "inertia": (0.001, 0.001, 0.01, 0, 0, 0)}, "triangle inequality"),
        ({"mass_kg": 1.0, "inertia": (0.01, 0.01)}, "6 finite numbers"),
        ({"mass_kg": 2.0, "inertia": (0, 0, 0, 0, 0, 0)}, "a principal moment is zero"),  # MuJoCo would refuse it
        ({"mass_kg": 0.0, "inertia": (1, 1, 1, 0, 0, 0)}, "an inertia needs a payload_kg above 0"),
        ({"mass_kg": 0.001, "inertia": (100, 100, 100, 0, 0, 0)}, "reaching beyond 0.5 m from its centre of mass"),
    ],
)
def test_a_body_that_cannot_exist_is_refused_in_one_line(kwargs, message) -> None:
    with pytest.raises(ConfigError, match=message):
        Payload(**kwargs)
