"""Any MJCF serial arm made ready for the sweep: ``racer5 sweep --robot ARM.xml``.

:func:`prepare_arm` reads a user's MJCF and returns the exact model the sweep simulates, as one
self-contained MJCF text (it is stored in the log, so the truth and the physics baselines use
the very model that made the data). What it changes, and says it changed:

* **one motor per joint**, gear 1, ``ctrlrange`` = the joint's torque limit: the drive model
  (deadzone, saturation) and the servo act on joint torque. The arm's own actuators give the
  torque limit where the config's ``limits.torque`` does not (a motor's ``ctrlrange`` x gear, a
  ``forcerange``, or the joint's ``actuatorfrcrange``), and are then replaced;
* **joint friction moves into the effects model**: MJCF ``damping`` and ``frictionloss`` become
  the defaults of ``effects.friction.viscous`` and the Coulomb levels, and are zeroed in the
  model (the truth decomposes every torque, so friction lives in one place);
* **contacts off**, Euler integrator, no sensors or keyframes but ``home``: the sweep is
  free-space motion whose every force the rigid-body truth explains;
* **limits** as custom numerics ``racer5/max_joint_speed`` / ``racer5/max_joint_acceleration``
  (rad/s, rad/s^2), from the config's ``limits`` where given, else from the MJCF's own numerics;
* **mesh geoms and textures dropped** (the log holds one text, not mesh files), refused where a
  body takes its inertia from a mesh (give it an ``<inertial>``).

Refused with one line: a joint that is not a hinge, a joint without a range, joint stiffness,
tendons, equality constraints, a joint without a torque/speed/acceleration limit anywhere.
Numbers pass through ``MjSpec.to_xml`` (6 significant digits); the stored text is what is
simulated, so the truth stays exact for it.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from racer5.config import ConfigError

SPEED_NUMERIC = "racer5/max_joint_speed"
ACCELERATION_NUMERIC = "racer5/max_joint_acceleration"


class RobotError(ConfigError):
    """An MJCF cannot be swept or described as given. The message is one line,
    ``robot: WHERE: REASON``; ``reason`` is its last part, for a caller that names the file its own way."""

    def __init__(self, where: str, reason: str | None = None) -> None:
        # one argument: the whole message (an exception unpickled from a worker is rebuilt so)
        super().__init__(where if reason is None else f"robot: {where}: {reason}")
        self.reason = reason if reason is not None else where.split(": ", 2)[-1]


@dataclass(frozen=True)
class ArmInfo:
    """What the sweep config needs to know of an arm before it is prepared (SI units)."""

    path: str
    joint_names: tuple[str, ...]
    position_lower: np.ndarray
    position_upper: np.ndarray
    torque: np.ndarray  # NaN where the MJCF gives no limit
    speed: np.ndarray  # NaN where the MJCF gives none
    acceleration: np.ndarray
    damping: np.ndarray  # the MJCF's joint damping, N m s/rad
    frictionloss: np.ndarray  # the MJCF's dry friction, N m


@dataclass(frozen=True)
class PreparedArm:
    info: ArmInfo
    xml: str  # the exact MJCF the sweep simulates and stores
    notes: tuple[str, ...] = field(default_factory=tuple)


def _fail(path: str, message: str) -> RobotError:
    return RobotError(path, message)


def _spec(path: str) -> mujoco.MjSpec:
    p = Path(path)
    if not p.is_file():
        raise _fail(path, "no such MJCF file" if not p.exists() else "not a file")
    try:
        return mujoco.MjSpec.from_file(str(p))
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "invalid"
        raise _fail(path, f"not a loadable MJCF ({first[:160]})") from None


def _compile(spec: mujoco.MjSpec, path: str) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "invalid"
        raise _fail(path, f"does not compile ({first[:160]})") from None


def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, i: int, prefix: str) -> str:
    return mujoco.mj_id2name(model, obj, i) or f"{prefix}_{i + 1}"


def check_structure(model: mujoco.MjModel, path: str, names: Sequence[str]) -> None:
    """Refuse (one line naming the joint) what racer5's truth and physics models do not cover: a joint
    that is not a hinge or has no range, a joint spring, tendons, equality constraints."""
    if model.njnt == 0:
        raise _fail(path, "has no joints")
    for j in range(model.njnt):
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            kind = mujoco.mjtJoint(model.jnt_type[j]).name.removeprefix("mjJNT_").lower()
            raise _fail(path, f"joint {names[j]!r} is a {kind} joint; racer5 models hinge joints only")
        if not model.jnt_limited[j]:
            raise _fail(path, f'joint {names[j]!r} has no range; give it range="LO HI"')
        if model.jnt_stiffness[j] != 0:
            raise _fail(path, f"joint {names[j]!r} has stiffness {model.jnt_stiffness[j]:g}; springs are not modelled")
    if model.ntendon:
        raise _fail(path, f"has {model.ntendon} tendon(s); racer5's truth covers joints, not tendons")
    if model.neq:
        raise _fail(path, f"has {model.neq} equality constraint(s); racer5's truth does not model them")


def _torque_limits(model: mujoco.MjModel) -> np.ndarray:
    """Per joint, the tightest torque limit the MJCF states (NaN where none)."""
    limit = np.full(model.njnt, np.inf)
    for j in range(model.njnt):
        if model.jnt_actfrclimited[j]:
            limit[j] = min(limit[j], float(np.max(np.abs(model.jnt_actfrcrange[j]))))
    for a in range(model.nu):
        if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            continue
        j, gear = int(model.actuator_trnid[a, 0]), abs(float(model.actuator_gear[a, 0]))
        if model.actuator_forcelimited[a]:
            limit[j] = min(limit[j], float(np.max(np.abs(model.actuator_forcerange[a]))) * gear)
        motor = (
            model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
            and model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE
            and model.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
        )
        if motor and model.actuator_ctrllimited[a]:
            gain = abs(float(model.actuator_gainprm[a, 0]))
            limit[j] = min(limit[j], float(np.max(np.abs(model.actuator_ctrlrange[a]))) * gain * gear)
    return np.where(np.isfinite(limit) & (limit > 0), limit, np.nan)


def _numeric(model: mujoco.MjModel, name: str, n: int) -> np.ndarray:
    try:
        data = np.array(model.numeric(name).data, dtype=float)
    except KeyError:
        return np.full(n, np.nan)
    return data if len(data) == n else np.full(n, np.nan)


def vertical_base(model: mujoco.MjModel) -> bool:
    """Whether every joint rides on the first and it turns about gravity's axis: then no torque
    depends on its angle (the Racer-5's q1), and the learner leaves it out of the inputs."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    root = int(model.jnt_bodyid[0])
    g = np.asarray(model.opt.gravity, dtype=float)
    if not np.any(g):
        return False
    for j in range(1, model.njnt):  # every other joint rides on the first (a serial arm, not a tree)
        b = int(model.jnt_bodyid[j])
        while b not in (root, 0):
            b = int(model.body_parentid[b])
        if b != root:
            return False
    axis = data.xaxis[0]
    return bool(np.linalg.norm(np.cross(axis, g / np.linalg.norm(g))) < 1e-9)


@functools.lru_cache(maxsize=16)
def _inspect(path: str, stamp: tuple[int, int]) -> ArmInfo:
    spec = _spec(path)
    model = _compile(spec, path)
    names = tuple(_name(model, mujoco.mjtObj.mjOBJ_JOINT, j, "joint") for j in range(model.njnt))
    check_structure(model, path, names)
    if len(set(names)) != len(names):
        raise _fail(path, f"joint names repeat: {', '.join(names)}")
    return ArmInfo(
        path=path,
        joint_names=names,
        position_lower=model.jnt_range[:, 0].copy(),
        position_upper=model.jnt_range[:, 1].copy(),
        torque=_torque_limits(model),
        speed=_numeric(model, SPEED_NUMERIC, model.njnt),
        acceleration=_numeric(model, ACCELERATION_NUMERIC, model.njnt),
        damping=model.dof_damping.copy(),
        frictionloss=model.dof_frictionloss.copy(),
    )


def _stamp(path: str) -> tuple[int, int]:
    try:
        st = os.stat(path)
    except OSError:
        return (0, 0)
    return (st.st_mtime_ns, st.st_size)


def inspect_arm(path: str | Path) -> ArmInfo:
    """Joint names, ranges and the limits an MJCF states (read once per file version)."""
    return _inspect(str(path), _stamp(str(path)))


def resolve_limits(
    info: ArmInfo,
    speed: Sequence[float] | np.ndarray | None = None,
    acceleration: Sequence[float] | np.ndarray | None = None,
    torque: Sequence[float] | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed, acceleration and torque limits: the config's where given, else the MJCF's; missing is an error."""
    out = []
    for label, given, stated, where in (
        ("speed", speed, info.speed, f'<numeric name="{SPEED_NUMERIC}" data="..."/> in the MJCF'),
        ("acceleration", acceleration, info.acceleration, f'<numeric name="{ACCELERATION_NUMERIC}" data="..."/>'),
        ("torque", torque, info.torque, "a ctrlrange on the joint's motor or an actuatorfrcrange"),
    ):
        values = np.array(given, dtype=float) if given is not None else stated
        missing = [info.joint_names[j] for j in range(len(values)) if not np.isfinite(values[j]) or values[j] <= 0]
        if missing:
            raise _fail(
                info.path,
                f"no {label} limit for joint {missing[0]!r}"
                + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else "")
                + f"; give limits.{label} in the sweep config or {where}",
            )
        out.append(values)
    return out[0], out[1], out[2]


def _strip(spec: mujoco.MjSpec, info: ArmInfo, notes: list[str]) -> None:
    """Drop what the sweep replaces or does not model: actuators, sensors, keyframes but ``home``,
    and the joints' own damping and dry friction (they move into the effects model)."""
    if spec.actuators:
        notes.append(f"its {len(spec.actuators)} actuator(s) replaced by one torque motor per joint")
    for a in list(spec.actuators):
        spec.delete(a)
    for s in list(spec.sensors):
        spec.delete(s)
    for k in list(spec.keys):
        if k.name != "home":
            spec.delete(k)
    if np.any(info.damping) or np.any(info.frictionloss):
        notes.append("its joint damping/frictionloss moved into effects.friction (viscous/Coulomb defaults)")
    for joint in spec.joints:
        joint.damping = np.zeros_like(np.asarray(joint.damping, dtype=float))
        joint.frictionloss = 0.0


def _drop_meshes(spec: mujoco.MjSpec, path: str, notes: list[str]) -> None:
    """Drop mesh geoms, meshes and textures (the log holds one text); refused where a body takes
    its inertia from a mesh."""
    meshes = [g for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH]
    mode = spec.compiler.inertiafromgeom
    for g in meshes:
        if mode == mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_TRUE or (
            mode == mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_AUTO and not g.parent.explicitinertial
        ):
            raise _fail(path, f"body {g.parent.name!r} takes its inertia from mesh geoms; give it an <inertial>")
    for g in meshes:
        spec.delete(g)
    for m in list(spec.meshes):
        spec.delete(m)
    for t in list(spec.textures):
        spec.delete(t)
    for m in spec.materials:
        m.textures = [""] * len(m.textures)
    if meshes:
        notes.append(f"{len(meshes)} mesh geom(s) dropped (visual; inertia from the inertials)")


def _add_drive(
    spec: mujoco.MjSpec,
    info: ArmInfo,
    speed: tuple[float, ...],
    acceleration: tuple[float, ...],
    torque: tuple[float, ...],
) -> None:
    """The limits as numerics, one torque motor per joint, the Euler integrator, contacts off,
    and the ``home`` key (the MJCF's, clipped inside the range; else the zero pose, clipped)."""
    for numeric_name, values in ((SPEED_NUMERIC, speed), (ACCELERATION_NUMERIC, acceleration)):
        existing = [x for x in spec.numerics if x.name == numeric_name]
        for x in existing:
            spec.delete(x)
        spec.add_numeric(name=numeric_name, data=list(values))
    n = len(info.joint_names)
    for j in range(n):
        spec.add_actuator(
            name=f"racer5_motor_{j + 1}",
            target=info.joint_names[j],
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            ctrlrange=[-torque[j], torque[j]],
            gear=[1, 0, 0, 0, 0, 0],
        )
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    homes = [k for k in spec.keys if k.name == "home"]
    lo, hi = info.position_lower, info.position_upper
    if homes:
        home = np.asarray(homes[0].qpos, dtype=float)
        spec.delete(homes[0])
        if len(home) != n:
            home = np.zeros(n)
    else:
        home = np.zeros(n)
    home = np.clip(home, lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))
    spec.add_key(name="home", qpos=list(home))


def _check_inertials(model: mujoco.MjModel, original: mujoco.MjModel, path: str) -> None:
    """Every body's mass and inertia as the MJCF gave them (a mesh-derived inertia would change)."""
    for b in range(1, model.nbody):
        same = np.allclose(
            [model.body_mass[b], *model.body_inertia[b], *model.body_ipos[b]],
            [original.body_mass[b], *original.body_inertia[b], *original.body_ipos[b]],
            rtol=1e-5,
            atol=1e-9,
        )
        if not same:
            body = _name(original, mujoco.mjtObj.mjOBJ_BODY, b, "body")
            raise _fail(path, f"body {body!r} takes its inertia from mesh geoms; give it an <inertial>")


@functools.lru_cache(maxsize=16)
def _prepare(
    path: str,
    stamp: tuple[int, int],
    speed: tuple[float, ...],
    acceleration: tuple[float, ...],
    torque: tuple[float, ...],
) -> PreparedArm:
    info = _inspect(path, stamp)
    spec = _spec(path)
    original = _compile(spec, path)
    notes: list[str] = []
    _strip(spec, info, notes)
    _drop_meshes(spec, path, notes)
    _add_drive(spec, info, speed, acceleration, torque)
    try:
        xml = spec.to_xml()
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "invalid"
        raise _fail(path, f"is not self-contained once prepared ({first[:160]}); inline its assets") from None
    _check_inertials(model, original, path)
    notes.append("contacts off, Euler integrator")
    return PreparedArm(info, xml, tuple(notes))


def prepare_arm(
    path: str | Path,
    speed: Sequence[float] | np.ndarray | None = None,
    acceleration: Sequence[float] | np.ndarray | None = None,
    torque: Sequence[float] | np.ndarray | None = None,
) -> PreparedArm:
    """The MJCF at ``path`` as the exact model a sweep simulates (see the module's docstring)."""
    info = inspect_arm(path)
    v, a, t = resolve_limits(info, speed, acceleration, torque)
    return _prepare(str(path), _stamp(str(path)), tuple(map(float, v)), tuple(map(float, a)), tuple(map(float, t)))
