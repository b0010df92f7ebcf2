"""The Racer-5 model: loading (with payload), named joints, joint groups, limits, joint inertias, a guard."""

from __future__ import annotations

import importlib.resources
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np

from racer5.config import JOINT_NAMES, ConfigError
from racer5.errors import UserError
from racer5.sim.payload import MAX_PAYLOAD_KG, PAYLOAD_BODY, Payload, with_payload  # noqa: F401 (re-exported)

FLANGE_SITE = "attachment_site"

# The paper's joint groups, 0-based: (a) joint 1; (b) joints 2, 3; (c) joints 4, 5, 6.
DEFAULT_JOINT_GROUPS: tuple[tuple[int, ...], ...] = ((0,), (1, 2), (3, 4, 5))

HOME_QPOS = np.array([0.0, 0.0, -np.pi / 2, 0.0, np.pi / 2, 0.0])


class SimulationDiverged(UserError, RuntimeError):
    """The physics produced NaN/inf or left its plausible envelope."""


def asset_path(name: str = "racer5.xml") -> Path:
    """Path of a file in the packaged ``assets/`` folder."""
    return Path(str(importlib.resources.files("racer5.assets") / name))


def model_xml(payload: float | Payload = 0.0) -> str:
    """The exact MJCF of the robot with a payload at the flange (kg: a point mass at the flange face;
    a :class:`~racer5.sim.payload.Payload`: its mass, centre of mass and inertia), as one XML string.

    A point mass's rotational inertia about its own centre is zero in principle; MuJoCo needs a
    positive one, so it gets that of a 1 mm sphere (4e-7 * m kg m^2, negligible beside the wrist's
    1e-2 kg m^2 of armature).
    """
    if not isinstance(payload, Payload):
        if not 0.0 <= payload <= MAX_PAYLOAD_KG:
            raise ConfigError(f"payload_kg: {payload:g} is out of range, allowed [0, {MAX_PAYLOAD_KG:g}]")
        payload = Payload(float(payload))
    return with_payload(asset_path().read_text(), payload)


def load_model(payload_kg: float = 0.0, xml: str | None = None) -> mujoco.MjModel:
    """Compile the Racer-5 (from ``xml`` if given, e.g. a log's ``mjcf`` attribute)."""
    return mujoco.MjModel.from_xml_string(xml if xml is not None else model_xml(payload_kg))


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits in SI units (rad, rad/s, rad/s^2, N m), arrays of shape (6,)."""

    position_lower: np.ndarray
    position_upper: np.ndarray
    speed: np.ndarray
    acceleration: np.ndarray
    torque: np.ndarray


def joint_limits(model: mujoco.MjModel) -> JointLimits:
    """Limits as the MJCF states them (ranges, custom speed/acceleration numerics, torque).

    The model is the Racer-5's or an arm prepared by :func:`racer5.sim.arm.prepare_arm` (one
    motor per joint, the speed and acceleration numerics set).
    """
    n = model.nv
    rng = model.jnt_range[:n]
    torque = model.actuator_ctrlrange[:n, 1].copy()
    limited = model.jnt_actfrclimited[:n].astype(bool)
    torque[limited] = np.minimum(torque[limited], model.jnt_actfrcrange[:n, 1][limited])
    return JointLimits(
        position_lower=rng[:, 0].copy(),
        position_upper=rng[:, 1].copy(),
        speed=_numeric(model, "racer5/max_joint_speed"),
        acceleration=_numeric(model, "racer5/max_joint_acceleration"),
        torque=torque,
    )


def _numeric(model: mujoco.MjModel, name: str) -> np.ndarray:
    try:
        return np.array(model.numeric(name).data, dtype=float)
    except KeyError:
        raise ConfigError(
            f"the model has no <numeric name={name!r}>: prepare an arm with racer5 sweep --robot"
        ) from None


def home_pose(model: mujoco.MjModel) -> np.ndarray:
    """The ``home`` keyframe's pose (the range's centre where the model has none)."""
    try:
        return model.key("home").qpos.copy()
    except KeyError:
        return 0.5 * (model.jnt_range[:, 0] + model.jnt_range[:, 1])


def joint_inertia(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """Diagonal of the joint-space inertia matrix M(q), armature included."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    return np.diag(full).copy()


def max_joint_inertia(model: mujoco.MjModel) -> np.ndarray:
    """The largest joint inertia over the poses of :func:`min_joint_inertia`."""
    return np.max([joint_inertia(model, p) for p in _extreme_poses(model)], axis=0)


def _extreme_poses(model: mujoco.MjModel) -> list[np.ndarray]:
    lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
    home = home_pose(model)
    poses = [np.clip(np.zeros(model.nv), lo, hi), home]
    for j in range(model.nv):
        for end in (lo[j], hi[j]):
            pose = home.copy()
            pose[j] = end
            poses.append(pose)
    return poses


def min_joint_inertia(model: mujoco.MjModel) -> np.ndarray:
    """The smallest joint inertia over a few extreme poses.

    The poses: straight (clipped into the range), home, and home with each joint at either end
    of its range (for the Racer-5 this includes the elbow folded, its lightest wrist).
    """
    return np.min([joint_inertia(model, p) for p in _extreme_poses(model)], axis=0)


def joint_names_of(model: mujoco.MjModel) -> tuple[str, ...]:
    return tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint_{j + 1}" for j in range(model.njnt))


class Robot:
    """An arm: one MjModel and MjData with named joints, limits and a divergence guard (the
    Simulator holds one; nothing else loads the model for simulation). ``xml`` is the Racer-5's
    or an arm prepared by :func:`racer5.sim.arm.prepare_arm`.
    """

    def __init__(self, xml: str) -> None:
        self.xml = xml
        self.model = load_model(xml=self.xml)
        self.data = mujoco.MjData(self.model)
        if self.model.nu != self.model.nv or self.model.njnt != self.model.nv:
            raise ConfigError(f"model has {self.model.nv} dofs, {self.model.njnt} joints, {self.model.nu} motors: "
                              "one hinge and one motor per joint expected")  # fmt: skip
        self.joint_names = joint_names_of(self.model)

    @property
    def n_joints(self) -> int:
        return int(self.model.nv)

    @cached_property
    def limits(self) -> JointLimits:
        return joint_limits(self.model)

    @property
    def home(self) -> np.ndarray:
        return home_pose(self.model)

    def joint_index(self, name: str) -> int:
        if name not in self.joint_names:
            raise KeyError(f"unknown joint {name!r}; joints are {', '.join(self.joint_names)}")
        return self.joint_names.index(name)

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> None:
        """Set positions (and velocities) and recompute kinematics."""
        self.data.qpos[:] = qpos
        self.data.qvel[:] = 0.0 if qvel is None else qvel
        mujoco.mj_forward(self.model, self.data)

    def check(self) -> None:
        """Raise SimulationDiverged if the state is not finite or MuJoCo flagged instability."""
        check_finite(self.data.qpos, self.data.qvel, self.data.qacc, time=float(self.data.time))
        bad = self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number
        if bad:
            raise SimulationDiverged(f"MuJoCo reported a bad qacc at t={self.data.time:.4f} s")


class Racer5(Robot):
    """The Racer-5-0.80, with a payload at the flange.

    >>> robot = Racer5()
    >>> robot.set_state(HOME_QPOS)
    >>> robot.flange_position().round(5).tolist()
    [0.43594, 0.0, 0.705]
    """

    def __init__(self, payload_kg: float | Payload = 0.0, xml: str | None = None) -> None:
        super().__init__(xml if xml is not None else model_xml(payload_kg))
        if self.model.nv != len(JOINT_NAMES):
            raise ConfigError(f"model has {self.model.nv} joints, expected {len(JOINT_NAMES)}")

    def flange_position(self) -> np.ndarray:
        return self.data.site(FLANGE_SITE).xpos.copy()

    def total_mass(self) -> float:
        """Mass of the robot including the base (and the payload, if any), kg."""
        return float(self.model.body_subtreemass[0])


def check_finite(*arrays: np.ndarray, time: float | None = None) -> None:
    """Raise SimulationDiverged if any array holds NaN or inf."""
    for a in arrays:
        if not np.all(np.isfinite(a)):
            at = "" if time is None else f" at t={time:.4f} s"
            raise SimulationDiverged(f"simulation diverged{at}: non-finite state")
