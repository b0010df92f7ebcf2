"""A payload at the flange: a rigid body with mass, centre of mass and inertia, and its torque.

The Racer-5's MJCF has a ``payload`` body at the flange face (``assets/racer5.xml``), welded to link
6 with the flange's axes. A :class:`Payload` sets its inertial: ``mass_kg``, ``com_m`` (x, y, z in the
flange frame, m) and ``inertia`` (Ixx, Iyy, Izz, Ixy, Ixz, Iyz about the centre of mass, flange axes,
kg m^2; None: a point mass, as racer5 0.2 modelled every payload). A log made with one stores the
edited MJCF (its ``mjcf`` attribute), so the oracle stays exact.

Rigid-body torques are linear in every body's inertial parameters, so the torque a payload adds to
any arm model is the inverse dynamics of that payload alone on the arm's kinematics
(:func:`payload_torque`): what ``predict --payload-kg`` adds to a physics model, a Lagrangian model
or a hybrid's prior, and the regressor ``adapt`` fits the payload's ten parameters with.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from racer5.config import ConfigError

MAX_PAYLOAD_KG = 5.0  # datasheet maximum wrist payload
MAX_COM_M = 0.5  # m from the flange: beyond it no tool of this arm's class puts its centre of mass
MIN_MOMENT = 1e-12  # kg m^2: a rigid body's smallest principal moment MuJoCo compiles (a point mass: none given)
POINT_RADIUS_M = 0.001  # a point payload's inertia is a sphere of this radius (MuJoCo needs one > 0)
PAYLOAD_BODY = "payload"
_PAYLOAD_INERTIAL = re.compile(r'(<body name="payload"[^>]*>\s*)<inertial [^>]*/>')


@dataclass(frozen=True)
class Payload:
    mass_kg: float = 0.0
    com_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia: tuple[float, float, float, float, float, float] | None = None  # about the CoM; None: a point

    def __post_init__(self) -> None:
        if not (isinstance(self.mass_kg, int | float) and 0.0 <= self.mass_kg <= MAX_PAYLOAD_KG):
            raise ConfigError(f"payload_kg: {self.mass_kg!r} is out of range, allowed [0, {MAX_PAYLOAD_KG:g}]")
        com = tuple(float(v) for v in self.com_m)
        if len(com) != 3 or not all(math.isfinite(v) for v in com) or np.linalg.norm(com) > MAX_COM_M:
            raise ConfigError(f"payload_com_m: {list(self.com_m)} must be 3 finite numbers within {MAX_COM_M:g} m")
        object.__setattr__(self, "com_m", com)
        if self.inertia is not None:
            values = tuple(float(v) for v in self.inertia)
            if len(values) != 6 or not all(math.isfinite(v) for v in values):
                raise ConfigError(f"payload_inertia: {list(self.inertia)} must be 6 finite numbers "
                                  "(Ixx Iyy Izz Ixy Ixz Iyz, kg m^2)")  # fmt: skip
            object.__setattr__(self, "inertia", values)
            if self.mass_kg <= 0.0:
                raise ConfigError(f"payload_inertia: {list(values)} is given for a payload of {self.mass_kg:g} kg: "
                                  "an inertia needs a payload_kg above 0")  # fmt: skip
            why = physical_inertia_problem(self.inertia_matrix())
            if why:
                raise ConfigError(f"payload_inertia: {list(values)} is not a rigid body's ({why})")
            largest = float(np.linalg.eigvalsh(self.inertia_matrix())[-1])
            if largest > self.mass_kg * MAX_COM_M**2:  # its mass all at MAX_COM_M from the CoM, at most
                raise ConfigError(
                    f"payload_inertia: a principal moment of {largest:.3g} kg m^2 for {self.mass_kg:g} kg is a body "
                    f"reaching beyond {MAX_COM_M:g} m from its centre of mass "
                    f"(at most {self.mass_kg * MAX_COM_M**2:.3g})"
                )

    def inertia_matrix(self) -> np.ndarray:
        """(3, 3) inertia about the centre of mass, flange axes."""
        if self.inertia is None:
            return np.eye(3) * 0.4 * self.mass_kg * POINT_RADIUS_M**2
        xx, yy, zz, xy, xz, yz = self.inertia
        return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])

    def parameters(self) -> np.ndarray:
        """The ten standard parameters (mass, first moments m c, inertia about the flange origin:
        xx xy xz yy yz zz), in :mod:`racer5.sim.regressor`'s order."""
        m, c = self.mass_kg, np.asarray(self.com_m)
        origin = self.inertia_matrix() + m * (c @ c * np.eye(3) - np.outer(c, c))
        return np.array([m, *(m * c), *(origin[a, b] for a, b in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))])

    @classmethod
    def from_parameters(cls, p: np.ndarray) -> Payload:
        """The payload with standard parameters ``p`` (mass > 0)."""
        m = float(p[0])
        c = np.asarray(p[1:4]) / m
        origin = np.zeros((3, 3))
        for v, (a, b) in zip(p[4:], ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), strict=True):
            origin[a, b] = origin[b, a] = v
        i = origin - m * (c @ c * np.eye(3) - np.outer(c, c))  # about the centre of mass
        moments = (i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2])
        return cls(m, (float(c[0]), float(c[1]), float(c[2])), tuple(float(v) for v in moments))  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, object]:
        return {"payload_kg": self.mass_kg, "payload_com_m": list(self.com_m),
                "payload_inertia": None if self.inertia is None else list(self.inertia)}  # fmt: skip


def physical_inertia_problem(inertia: np.ndarray, tol: float = 1e-12) -> str:
    """Why a (3, 3) inertia about a centre of mass is not a rigid body's ("" where it is): symmetric,
    positive semi-definite, its principal moments obeying the triangle inequality."""
    if not np.allclose(inertia, inertia.T):
        return "not symmetric"
    moments = np.linalg.eigvalsh(inertia)
    if moments.min() < -tol:
        return f"a principal moment is negative ({moments.min():.3g} kg m^2)"
    if moments.min() <= MIN_MOMENT:
        return f"a principal moment is zero ({moments.min():.3g} kg m^2; MuJoCo needs every one above {MIN_MOMENT:g})"
    a, b, c = np.sort(moments)
    if a + b < c - tol * max(1.0, c):
        return f"its principal moments {a:.3g}, {b:.3g}, {c:.3g} break the triangle inequality"
    return ""


def with_payload(xml: str, payload: Payload) -> str:
    """The MJCF text with its ``payload`` body's inertial set (the text edited, not re-serialised:
    MjSpec.to_xml rounds numbers to 6 digits and drops comments)."""
    if payload.mass_kg == 0.0:
        return xml  # the file's own massless payload body
    pos = "0 0 0" if payload.com_m == (0.0, 0.0, 0.0) else " ".join(repr(v) for v in payload.com_m)
    if payload.inertia is None:  # a point mass, written as racer5 0.2 wrote it
        i = 0.4 * payload.mass_kg * POINT_RADIUS_M**2
        new = f'<inertial mass="{payload.mass_kg!r}" pos="{pos}" diaginertia="{i!r} {i!r} {i!r}"/>'
    else:
        full = " ".join(repr(v) for v in payload.inertia[:3]) + " " + " ".join(repr(v) for v in payload.inertia[3:])
        new = f'<inertial mass="{payload.mass_kg!r}" pos="{pos}" fullinertia="{full}"/>'
    return _set_inertial(xml, new)


def without_payload(xml: str) -> str:
    """The MJCF text with its ``payload`` body massless (the arm's kinematics and links alone)."""
    return _set_inertial(xml, '<inertial mass="0" pos="0 0 0" diaginertia="0 0 0"/>')


def _set_inertial(xml: str, inertial: str) -> str:
    edited, count = _PAYLOAD_INERTIAL.subn(lambda m: m.group(1) + inertial, xml)
    if count != 1:
        raise ConfigError("payload: the robot's MJCF has no body named 'payload' with an inertial to set")
    return edited


def payload_alone(rigid: object, body: int, payload: Payload) -> object:
    """``rigid`` (a :class:`racer5.sim.dynamics.RigidBodyModel`) with every body massless but ``body``,
    which carries the payload, and no rotor inertia: the payload's own dynamics on the arm's kinematics
    (its ``inverse`` is the torque the payload adds, its ``torques`` that torque's parts)."""
    from racer5.sim.dynamics import RigidBodyModel

    assert isinstance(rigid, RigidBodyModel)
    mass, com, inertia = np.zeros_like(rigid.mass), np.zeros_like(rigid.com), np.zeros_like(rigid.inertia)
    mass[body], com[body], inertia[body] = payload.mass_kg, payload.com_m, payload.inertia_matrix()
    return replace(rigid, mass=mass, com=com, inertia=inertia, armature=np.zeros(rigid.nv))


def payload_torque(
    rigid: object, body: int, payload: Payload, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
) -> np.ndarray:
    """(N, nv) joint torque the payload alone adds (inertia, Coriolis, gravity) on the arm's kinematics."""
    return payload_alone(rigid, body, payload).inverse(q, qd, qdd)  # type: ignore[attr-defined, no-any-return]


def payload_body(xml: Any) -> int:
    """The body index of the payload body of an MJCF (its text, or the compiled ``mujoco.MjModel``);
    ConfigError where it has none."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(xml) if isinstance(xml, str) else xml
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, PAYLOAD_BODY)
    if b < 0:
        raise ConfigError("payload: the robot's MJCF has no body named 'payload'")
    return int(b)
