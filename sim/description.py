"""One robot description: what every command needs to know of an arm, made in one place.

:func:`describe_robot` reads the packaged Racer-5 (``"racer5"``), a user's MJCF file, or a log's
stored MJCF text, checks it once (:func:`racer5.sim.arm.check_structure`: hinge joints with
ranges, no springs, tendons or equality constraints: what racer5's truth and physics models
cover) and returns a :class:`RobotDescription`: the joint names, the joint groups, the limits
the MJCF states (ranges, speed, acceleration, torque), the payload body, and whether the first
joint turns about gravity (then no torque depends on its angle and the learner leaves ``q1`` out
of its inputs).

``racer5 import --mjcf`` and ``racer5 sweep --robot`` both go through it (a sweep then prepares
the arm further: :func:`racer5.sim.arm.prepare_arm`), so an MJCF one accepts the other does too.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from racer5.sim.arm import (
    ACCELERATION_NUMERIC,
    SPEED_NUMERIC,
    RobotError,
    _numeric,
    _torque_limits,
    check_structure,
    vertical_base,
    without_meshes,
)
from racer5.sim.robot import DEFAULT_JOINT_GROUPS, PAYLOAD_BODY, joint_names_of, model_xml

RACER5 = "racer5"  # the packaged robot's name wherever a robot is named


@dataclass(frozen=True)
class RobotDescription:
    name: str  # "racer5", else the MJCF's model name (or its file's stem)
    mjcf: str  # the exact MJCF text (self-contained)
    joint_names: tuple[str, ...]
    groups: tuple[tuple[int, ...], ...]  # 0-based: the paper's on the Racer-5, else one group per joint
    position_lower: np.ndarray  # rad, per joint
    position_upper: np.ndarray
    speed: np.ndarray  # rad/s, the MJCF's racer5/max_joint_speed numeric (NaN where it states none)
    acceleration: np.ndarray  # rad/s^2, racer5/max_joint_acceleration (NaN where none)
    torque: np.ndarray  # N m, the tightest its actuators or joints state (NaN where none)
    payload_body: str | None  # the body a payload is set on (the Racer-5's flange), if the MJCF has one
    vertical_base: bool  # the first joint turns about gravity, every other joint rides on it

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def groups_1based(self) -> list[list[int]]:
        """The groups as a log and a sweep config write them (the paper's joint numbers)."""
        return [[j + 1 for j in g] for g in self.groups]

    def dropped_inputs(self) -> tuple[str, ...]:
        """The inputs no torque depends on: ``q1`` where the first joint turns about gravity."""
        return ("q1",) if self.vertical_base else ()


def _model_name(text: str) -> str:
    m = re.search(r"<mujoco[^>]*\bmodel\s*=\s*\"([^\"]*)\"", text)
    return m.group(1) if m else ""


def _read(source: str | Path) -> tuple[str, str]:
    """(the MJCF text, where it came from) of ``"racer5"`` or a file."""
    p = Path(source)
    if str(source) == RACER5 and not p.is_file():
        return model_xml(), RACER5
    try:
        return p.read_text(encoding="utf-8"), str(p)
    except FileNotFoundError:
        raise RobotError(str(p), "no such MJCF file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotError(str(p), f"cannot read ({getattr(exc, 'strerror', None) or 'not UTF-8 text'})") from None


def describe_robot(source: str | Path = RACER5, *, text: str | None = None) -> RobotDescription:
    """The description of the packaged Racer-5 (``"racer5"``), an MJCF file, or the MJCF ``text``
    (a log's); raises :class:`RobotError` with one line where the MJCF does not load, is not
    self-contained, or has what racer5 does not model."""
    where = "the log's MJCF" if text is not None else str(source)
    if text is None:
        text, where = _read(source)
        if where != RACER5:  # a model collection's file: its mesh geoms dropped, their files need not be here
            text = without_meshes(where) or text
    try:
        model = mujoco.MjModel.from_xml_string(text)
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "invalid"
        raise RobotError(where, f"not a self-contained MJCF ({first[:120]})") from None
    names = joint_names_of(model)
    check_structure(model, where, names)
    name = _model_name(text) or (Path(where).stem if where != RACER5 else RACER5)
    racer5 = name == RACER5 and model.njnt == sum(len(g) for g in DEFAULT_JOINT_GROUPS)
    groups = DEFAULT_JOINT_GROUPS if racer5 else None
    payload = PAYLOAD_BODY if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, PAYLOAD_BODY) >= 0 else None
    return RobotDescription(
        name=name,
        mjcf=text,
        joint_names=tuple(names),
        groups=groups if groups is not None else tuple((j,) for j in range(model.njnt)),
        position_lower=model.jnt_range[:, 0].copy(),
        position_upper=model.jnt_range[:, 1].copy(),
        speed=_numeric(model, SPEED_NUMERIC, model.njnt),
        acceleration=_numeric(model, ACCELERATION_NUMERIC, model.njnt),
        torque=_torque_limits(model),
        payload_body=payload,
        vertical_base=vertical_base(model),
    )
