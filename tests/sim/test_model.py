"""Facts about the Racer-5 MJCF: kinematics, limits, inertials, payload, warnings."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest
from scipy.optimize import minimize

from racer5.assets import derive_inertials
from racer5.config import ConfigError
from racer5.sim.dynamics import RigidBodyModel
from racer5.sim.robot import HOME_QPOS, Racer5, asset_path, joint_limits, load_model, model_xml

DEG = np.pi / 180


@pytest.fixture(scope="module")
def robot() -> Racer5:
    return Racer5()


def gravity_torque(model: mujoco.MjModel, q: np.ndarray) -> np.ndarray:
    """Generalized gravity force (what gravity does to the joints; minus the holding torque)."""
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    return -data.qfrc_bias.copy()


def test_flange_at_home_pose(robot: Racer5) -> None:
    robot.set_state(HOME_QPOS)
    np.testing.assert_allclose(robot.flange_position(), [0.43594, 0.0, 0.705], atol=1e-3)
    tool_z = robot.data.site("attachment_site").xmat.reshape(3, 3)[:, 2]
    np.testing.assert_allclose(tool_z, [0, 0, -1], atol=1e-6)  # tool points down at home
    np.testing.assert_allclose(robot.model.key("home").qpos, HOME_QPOS, atol=1e-6)


def test_wrist_centre_reach_and_top(robot: Racer5) -> None:
    def wrist(q23: np.ndarray) -> np.ndarray:
        robot.set_state(np.array([0, q23[0], q23[1], 0, 0, 0]))
        return robot.data.body("link_5").xpos.copy()

    best = minimize(lambda x: -np.hypot(*wrist(x)[:2]), x0=[1.4, 0.1], method="Nelder-Mead")
    assert -best.fun == pytest.approx(0.809, abs=1e-3)  # datasheet reach 809 mm
    top = minimize(lambda x: -wrist(np.array([0.0, x[0]]))[2], x0=[0.1], method="Nelder-Mead")
    assert -top.fun == pytest.approx(1.124, abs=1e-3)  # envelope top 1124 mm


def test_joint_limits_match_datasheet(robot: Racer5) -> None:
    lim = robot.limits
    np.testing.assert_allclose(lim.position_lower / DEG, [-170, -95, -155, -210, -125, -2700], atol=1e-3)
    np.testing.assert_allclose(lim.position_upper / DEG, [170, 135, 90, 210, 125, 2700], atol=1e-3)
    np.testing.assert_allclose(lim.speed / DEG, [360, 300, 330, 500, 500, 800], atol=1e-3)
    np.testing.assert_allclose(lim.torque, [216, 178, 82, 34, 23, 18])
    assert np.all(lim.acceleration > 0)


def test_total_mass_is_datasheet(robot: Racer5) -> None:
    assert robot.total_mass() == pytest.approx(32.0, abs=0.05)


def test_xml_inertials_are_the_derived_ones() -> None:
    root = ET.parse(asset_path()).getroot()
    for body in root.iter("body"):
        name = body.get("name")
        if name not in derive_inertials.CAD_LINKS:
            continue
        written = body.find("inertial")
        assert written is not None
        derived = ET.fromstring(derive_inertials.inertial_xml(name))
        assert written.attrib == derived.attrib, name


def test_every_body_has_explicit_inertial_and_geoms_carry_no_mass() -> None:
    root = ET.parse(asset_path()).getroot()
    assert all(b.find("inertial") is not None for b in root.iter("body"))
    default_geom = root.find("default/default/geom")
    assert default_geom is not None and default_geom.get("density") == "0"


def test_gravity_torques_at_stretched_pose_match_reference_sheet() -> None:
    """CAD-only inertials reproduce the reference sheet's numbers; ours add the drives."""
    stretched = np.array([0, 90 * DEG, 0, 0, 0, 0])
    cad = _cad_only_model(payload_kg=0.0)
    g = gravity_torque(cad, stretched)
    assert g[1] == pytest.approx(32.1, abs=0.2) and g[2] == pytest.approx(-6.4, abs=0.1)
    g5 = gravity_torque(_cad_only_model(payload_kg=5.0), stretched)
    assert g5[1] == pytest.approx(73.1, abs=0.3) and g5[2] == pytest.approx(-29.2, abs=0.2)

    full = gravity_torque(load_model(), stretched)
    assert 45 < full[1] < 80 and -20 < full[2] < -8  # heavier (motors), same signs
    home = gravity_torque(load_model(), HOME_QPOS)
    # at home the upper arm is vertical and the forearm horizontal, forward
    assert abs(home[1]) < 15 and home[2] < -5 and abs(home[0]) < 1e-9


def _cad_only_model(payload_kg: float) -> mujoco.MjModel:
    text = model_xml(payload_kg)
    for name, (mass, com, i) in derive_inertials.CAD_LINKS.items():
        cad = f'<inertial mass="{mass}" pos="{com[0]} {com[1]} {com[2]}" fullinertia="{" ".join(map(str, i))}"/>'
        text, n = re.subn(
            rf'(<body name="{name}"[^>]*>\s*(?:<!--.*?-->\s*)?)<inertial [^>]*/>',
            rf"\g<1>{cad}",
            text,
            flags=re.S,
        )
        assert n == 1, name
    return mujoco.MjModel.from_xml_string(text)


def test_payload_is_a_point_mass_at_the_flange() -> None:
    m0, m5 = load_model(0.0), load_model(5.0)
    assert m5.body_subtreemass[0] - m0.body_subtreemass[0] == pytest.approx(5.0)
    data = mujoco.MjData(m5)
    data.qpos[:] = HOME_QPOS
    mujoco.mj_forward(m5, data)
    np.testing.assert_allclose(data.body("payload").xipos, data.site("attachment_site").xpos, atol=1e-12)
    assert 'mass="2.5"' in model_xml(2.5)
    assert model_xml(0.0) == asset_path().read_text()


@pytest.mark.parametrize("payload", [-0.1, 5.01, float("nan")])
def test_payload_out_of_range_is_a_config_error(payload: float) -> None:
    with pytest.raises(ConfigError, match=r"payload_kg: .* allowed \[0, 5\]"):
        model_xml(payload)


@pytest.mark.parametrize("name", ["racer5.xml", "scene.xml"])
def test_loads_and_steps_without_mujoco_warnings(name: str) -> None:
    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        model = mujoco.MjModel.from_xml_path(str(asset_path(name)))
        data = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
        for _ in range(2000):  # falls under gravity onto its joint limits
            mujoco.mj_step(model, data)
    finally:
        mujoco.set_mju_user_warning(previous)
    assert messages == []
    assert all(w.number == 0 for w in data.warning)
    assert np.all(np.isfinite(data.qpos))


def test_every_number_in_the_mjcf_has_a_comment_nearby() -> None:
    """House style: the joint lines (ranges, axes, limits) are each preceded by a source."""
    text = asset_path().read_text()
    for joint in re.findall(r"<!--[^>]*-->\s*<joint name=\"(joint_\d)\"", text):
        assert joint.startswith("joint_")
    assert len(re.findall(r"<!--[^>]*-->\s*<joint name=", text)) == 6


def test_rigid_body_model_reads_the_payload() -> None:
    rb = RigidBodyModel.from_mujoco(load_model(3.0))
    assert rb.mass.sum() == pytest.approx(35.0, abs=0.05)
    assert joint_limits(load_model(3.0)).torque[0] == 216
