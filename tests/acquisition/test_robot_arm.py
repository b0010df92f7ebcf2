"""Any MJCF serial arm through the protocol: racer5 sweep --robot ARM.xml (tests/assets arms)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import mujoco
import numpy as np
import pytest

from racer5.acquisition.config import load_config
from racer5.acquisition.log import read_log
from racer5.acquisition.runner import run_sweep
from racer5.cli import main
from racer5.config import ConfigError
from racer5.sim.arm import prepare_arm

ASSETS = Path(__file__).resolve().parents[1] / "assets"
ARM3, ARM7 = str(ASSETS / "arm3.xml"), str(ASSETS / "arm7.xml")
LIMITS3 = {"speed": 2.0, "acceleration": 10.0, "torque": [120.0, 60.0, 30.0]}
LIMITS7 = {"speed": 3.0, "acceleration": 12.0, "torque": [150.0, 150.0, 60.0, 60.0, 20.0, 20.0, 10.0]}


def _toml(path: Path, body: str) -> Path:
    path.write_text(body)
    return path


@pytest.fixture(scope="module")
def arm3_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("arm") / "arm3.h5"
    config = load_config(preset="smoke", robot=ARM3, limits=LIMITS3, speed_levels=[0.25, 0.5], configurations=2)
    run_sweep(config, out, progress=False)
    return out


def test_an_arm_config_is_derived_from_the_arm_where_the_file_is_silent() -> None:
    config = load_config(robot=ARM7, limits=LIMITS7)
    assert config.joint_names == ("j1", "j2", "j3", "j4", "j5", "j6", "j7")
    assert config.joint_groups == tuple((j,) for j in range(1, 8))  # one group per joint
    lo, hi, m = -170.0, 170.0, 1 / 6 + 0.01  # the demo's 3 points, room for --offset-grid's half step
    for name in config.joint_names:
        g = config.grid[name]
        assert (g.initial, g.final) == (round(lo + m * 340, 1), round(hi - m * 340, 1))
        assert g.step == round((g.final - g.initial) / 2, 1) and g.final + g.step / 2 <= hi
    from racer5.acquisition.config import offset_grid

    shifted = offset_grid(config)  # a test sweep of unseen configurations fits the derived grid
    shifted.validate_against_robot()
    assert shifted.grid["j1"].initial == config.grid["j1"].initial + config.grid["j1"].step / 2
    assert config.limits.torque == tuple(LIMITS7["torque"])
    assert config.effects.friction.coulomb_positive == tuple(0.02 * t for t in LIMITS7["torque"])  # 2% of the limit
    assert config.effects.deadzone.threshold == pytest.approx([0.25 * 0.02 * t for t in LIMITS7["torque"]])
    assert config.controller.gain_schedule and not load_config().controller.gain_schedule
    assert config.dropped_inputs() == ["q1"]  # j1 turns about gravity's axis
    assert load_config(robot=ARM3, limits=LIMITS3).dropped_inputs() == []  # arm3's j1 is horizontal
    assert load_config().dropped_inputs() == ["q1"]  # the Racer-5, by the same rule


def test_a_config_file_overrides_by_the_arms_joint_names(tmp_path: Path) -> None:
    path = _toml(
        tmp_path / "arm.toml",
        f"""
robot = "{ARM3}"
speed_levels = [0.3]
[limits]
speed = [2.0, 2.5, 3.0]
acceleration = 10.0
torque = [120, 60, 30]
[grid.j2]
initial = -30
final = 30
step = 30
[effects.friction]
viscous = {{j3 = 0.5}}
""",
    )
    config = load_config(path)
    assert config.grid["j2"].initial == -30 and config.grid["j1"].initial == -109.9  # derived: 17.7% inside
    assert config.limits.speed == (2.0, 2.5, 3.0)
    derived = load_config(robot=ARM3, limits={**LIMITS3, "speed": [2.0, 2.5, 3.0]}).effects.friction.viscous
    assert config.effects.friction.viscous == (*derived[:2], 0.5)
    # the resolved config round-trips through the log's JSON (its grid in the arm's joint order)
    from racer5.acquisition.config import config_from_json

    again = config_from_json(config.to_json())
    assert again == config and list(again.grid) == ["j1", "j2", "j3"]


def test_the_sweep_of_an_arm_is_exact_against_mujoco(arm3_log: Path) -> None:
    """Every logged rigid-body torque is MuJoCo's inverse dynamics of the stored model."""
    log = read_log(arm3_log)
    assert log.joint_names == ["j1", "j2", "j3"] and json.loads(log.attrs["drop_inputs"]) == []
    model = mujoco.MjModel.from_xml_string(log.attrs["mjcf"])
    data = mujoco.MjData(model)
    q, qd, qdd = log["truth/q"], log["truth/qd"], log["truth/qdd"]
    rigid = log["truth/tau_inertial"] + log["truth/tau_coriolis"] + log["truth/tau_gravity"]
    rows = np.linspace(0, len(q) - 1, 200).astype(int)
    worst = 0.0
    for r in rows:
        data.qpos[:], data.qvel[:], data.qacc[:] = q[r], qd[r], qdd[r]
        mujoco.mj_inverse(model, data)
        worst = max(worst, float(np.abs(data.qfrc_inverse - rigid[r]).max()))
    assert worst < 1e-6 * (1 + np.abs(rigid).max())
    total = sum(
        log[f"truth/tau_{p}"] for p in ("inertial", "coriolis", "gravity", "friction", "deadzone", "saturation")
    )
    np.testing.assert_allclose(total, log["truth/tau"], atol=1e-9)
    # the protocol on the arm: one joint moves at a time, every speed level reached, settled
    assert set(np.unique(log["moving_joint"])) <= {-1, 0, 1, 2}
    config = json.loads(log.attrs["config"])
    speed = np.array(config["limits"]["speed"])
    for level, fraction in enumerate(config["speed_levels"]):
        for j in range(3):
            rows = (log["moving_joint"] == j) & (log["speed_level"] == level)
            assert np.abs(log["truth/qd"][rows, j]).max() / speed[j] == pytest.approx(fraction, rel=0.02)
    ends = np.flatnonzero(np.diff(log["episode"]) != 0)
    assert np.abs(log["truth/q"][ends] - log["reference/q"][ends]).max() < 1e-3


def test_an_arm_sweep_is_the_same_for_any_worker_count(tmp_path: Path) -> None:
    config = load_config(preset="smoke", robot=ARM3, limits=LIMITS3, speed_levels=[0.5], batch_size=1)
    run_sweep(config, tmp_path / "one.h5", progress=False)
    run_sweep(config, tmp_path / "two.h5", workers=2, progress=False)
    with h5py.File(tmp_path / "one.h5") as a, h5py.File(tmp_path / "two.h5") as b:
        for name in ("tau", "q", "truth/tau", "truth/tau_friction"):
            assert np.array_equal(a[name][()], b[name][()]), name


def test_the_cli_sweeps_an_arm_and_the_learner_trains_on_it(tmp_path: Path, arm3_log: Path, capsys) -> None:
    # rotor_inertia: with the file's armature (0.05..0.007 kg m^2) j1 and j3, two aligned vertical axes,
    # counter-rotate at 250 Hz while j2 moves near upright (peak qdd 23x the command): the sweep's
    # fidelity check fails it (exit 3); 0.1 kg m^2 on every joint is clean
    config = _toml(tmp_path / "arm7.toml", "speed_levels = [0.4]\nconfigurations = 1\nrotor_inertia = 0.1\n[limits]\n"
                   f"speed = 3.0\nacceleration = 12.0\ntorque = {LIMITS7['torque']}\n")  # fmt: skip
    out = tmp_path / "arm7.h5"
    assert main(["sweep", "--robot", ARM7, "--config", str(config), "--preset", "smoke", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "robot: " in err and "7 joints (j1, j2, j3, j4, j5, j6, j7)" in err and "contacts off" in err
    log = read_log(out)
    assert log["tau"].shape[1] == 7 and json.loads(log.attrs["drop_inputs"]) == ["q1"]
    model_dir = tmp_path / "model"
    assert main(["train", "--data", str(arm3_log), "--arch", "cascade", "--epochs", "2", "--out", str(model_dir),
                 "--quiet"]) == 0  # fmt: skip
    assert main(["predict", "--model", str(model_dir), "--data", str(arm3_log), "--out", str(tmp_path / "p.h5"),
                 "--json"]) == 0  # fmt: skip
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(report["nmse_truth"]) == {"tau1", "tau2", "tau3"} and report["finite"]
    assert all(0 < v < 1.5 for v in report["nmse_truth"].values())  # 2 epochs: learning, not yet good


def test_mesh_geoms_of_a_body_with_an_inertial_are_dropped(tmp_path: Path) -> None:
    (tmp_path / "box.obj").write_text("v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    text = Path(ARM3).read_text().replace("<worldbody>", '<asset><mesh name="m" file="box.obj"/></asset><worldbody>')
    text = text.replace('<geom type="capsule" fromto="0 0 0 0 0 0.400"', '<geom type="mesh" mesh="m" pos="0 0 0"')
    arm = tmp_path / "arm.xml"
    arm.write_text(text)
    prepared = prepare_arm(arm, [2.0] * 3, [10.0] * 3, [120.0, 60.0, 30.0])
    assert any("1 mesh geom(s) dropped" in n for n in prepared.notes) and "<mesh" not in prepared.xml
    original = mujoco.MjModel.from_xml_path(str(arm))
    model = mujoco.MjModel.from_xml_string(prepared.xml)  # self-contained: no mesh file needed
    np.testing.assert_allclose(model.body_mass, original.body_mass)
    np.testing.assert_allclose(model.body_inertia, original.body_inertia, rtol=1e-5)
    assert model.nu == 3 and list(model.actuator_ctrlrange[:, 1]) == [120.0, 60.0, 30.0]
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT


_NO_RANGE = ('range="-170 170" armature="0.0250"', 'armature="0.0250"')
_SLIDE = ('type="hinge" axis="1 0 0"', 'type="slide" axis="1 0 0"')
_SPRING = ('damping="0"/>', 'damping="0" stiffness="3"/>')
_TENDON = ("</worldbody>", "</worldbody><tendon><fixed name='t'><joint joint='j1' coef='1'/></fixed></tendon>")
_MESH_ONLY = ('<inertial pos="0 0 0.200" mass="3.0" diaginertia="0.04100 0.04100 0.00850"/>', "")
_MESH_GEOM = ('<geom type="capsule" fromto="0 0 0 0 0 0.400"', '<geom type="mesh" mesh="m"')
BROKEN_ARMS = {
    "no range": ([_NO_RANGE], "joint 'j2' has no range"),
    "slide": ([_SLIDE], "'j1' is a slide joint"),
    "spring": ([_SPRING], "springs are not modelled"),
    "tendon": ([_TENDON], "tendon"),
    "mesh inertia": ([_MESH_ONLY, _MESH_GEOM], "body 'link2' takes its inertia from mesh geoms"),
}


@pytest.mark.parametrize("case", [*BROKEN_ARMS, "not mjcf"])
def test_an_arm_that_cannot_be_swept_is_one_line(tmp_path: Path, case: str) -> None:
    edits, expected = BROKEN_ARMS.get(case, ([], "not a loadable MJCF"))
    text = Path(ARM3).read_text() if case != "not mjcf" else "<mujoco><worldbody>"
    for old, new in edits:
        text = text.replace(old, new, 1)
    if 'mesh="m"' in text:
        (tmp_path / "box.obj").write_text(
            "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
        )
        text = text.replace("<worldbody>", '<asset><mesh name="m" file="box.obj"/></asset><worldbody>')
    arm = tmp_path / "arm.xml"
    arm.write_text(text)
    with pytest.raises(ConfigError, match="^robot: .*" + expected.replace("(", r"\(")) as info:
        prepare_arm(arm, LIMITS3["speed"] and [2.0] * 3, [10.0] * 3, [120.0, 60.0, 30.0])
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    "kwargs, expected",
    [
        (
            {},
            "robot: .*arm3.xml: 2 problems: \\(1\\) no speed limit for joint 'j1' \\(and 2 more\\); give "
            "limits.speed in the sweep config .*\\(2\\) no acceleration limit for joint 'j1' \\(and 2 more\\)",
        ),
        ({"limits": {**LIMITS3, "torque": [1.0, 2.0]}}, "limits.torque: expected 3 per-joint values, got 2"),
        ({"limits": LIMITS3, "payload_kg": 1.0}, "payload_kg: only the Racer-5's model has a payload body"),
        (
            {"limits": LIMITS3, "grid": {"joint_1": {"initial": 0}}},
            "grid.joint_1: unknown joint; joints are j1, j2, j3",
        ),
        ({"limits": LIMITS3, "joint_groups": [[1, 2, 3, 4]]}, "joint_groups: .* must use each joint 1..3 exactly once"),
        ({"limits": LIMITS3, "effects": {"friction": {"viscous": [1.0] * 6}}}, "effects.friction.viscous: expected 3"),
        ({"limits": LIMITS3, "grid": {"j1": {"initial": -175}}}, "grid.j1: -175 deg is outside the joint range"),
    ],
)
def test_a_wrong_arm_config_is_one_line(kwargs: dict, expected: str) -> None:
    with pytest.raises(ConfigError, match=expected) as info:
        load_config(robot=ARM3, **kwargs)
    assert "\n" not in str(info.value)


def test_the_cli_refuses_a_missing_arm_with_one_line(tmp_path: Path, capsys) -> None:
    assert main(["sweep", "--robot", str(tmp_path / "none.xml"), "--out", str(tmp_path / "x.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("none.xml: no such MJCF file") and "\n" not in err
    assert not (tmp_path / "x.h5").exists()
