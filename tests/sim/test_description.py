"""One robot description for every command: the Racer-5's, a user's MJCF, a log's, with one set of checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from racer5.sim.arm import RobotError, prepare_arm
from racer5.sim.description import describe_robot
from racer5.sim.robot import model_xml

ASSETS = Path(__file__).resolve().parents[1] / "assets"
TENDON = ("</worldbody>", "</worldbody><tendon><fixed name='t'><joint joint='j1' coef='1'/></fixed></tendon>")


def test_the_racer5_is_described_as_the_paper_has_it() -> None:
    d = describe_robot()
    assert d.name == "racer5" and d.n_joints == 6 and d.joint_names[0] == "joint_1"
    assert d.groups == ((0,), (1, 2), (3, 4, 5)) and d.groups_1based == [[1], [2, 3], [4, 5, 6]]
    assert d.payload_body == "payload" and d.vertical_base and d.dropped_inputs() == ("q1",)
    assert d.mjcf == model_xml() and describe_robot(text=model_xml(2.0)).groups == d.groups


def test_an_arm_gets_one_group_per_joint_and_its_own_base_rule() -> None:
    d = describe_robot(ASSETS / "arm7.xml")
    assert d.name == "arm7" and d.n_joints == 7 and d.groups == tuple((j,) for j in range(7))
    assert d.payload_body is None and d.vertical_base == (d.dropped_inputs() == ("q1",))
    assert (d.position_lower < d.position_upper).all()


def test_import_and_sweep_refuse_the_same_arm_with_the_same_words(tmp_path: Path) -> None:
    """The MJCF checks are one set: an arm with a tendon was imported and refused by the sweep."""
    from racer5.acquisition.importer import _robot
    from racer5.acquisition.sources import ImportError_

    arm = tmp_path / "arm.xml"
    arm.write_text((ASSETS / "arm3.xml").read_text().replace(*TENDON, 1))
    with pytest.raises(RobotError, match="tendon") as swept:
        prepare_arm(arm, [2.0] * 3, [10.0] * 3, [120.0, 60.0, 30.0])
    with pytest.raises(ImportError_, match=r"^--mjcf: .*tendon") as imported:
        _robot(str(arm), 3)
    assert str(swept.value).removeprefix("robot: ") == str(imported.value).removeprefix("--mjcf: ")
    with pytest.raises(RobotError, match="no such MJCF file"):
        describe_robot(tmp_path / "missing.xml")


def test_the_stated_limits_are_those_the_simulator_uses() -> None:
    from racer5.sim.robot import joint_limits, load_model

    d, limits = describe_robot(), joint_limits(load_model())
    for name in ("speed", "acceleration", "torque", "position_lower", "position_upper"):
        np.testing.assert_array_equal(getattr(d, name), getattr(limits, name), err_msg=name)
    arm = describe_robot(ASSETS / "arm3.xml")
    assert arm.speed.shape == (3,)  # NaN where the MJCF states no limit (a sweep config gives it)
