"""Any MJCF serial arm made ready for the sweep: ``racer5 sweep --robot ARM.xml``.

:func:`prepare_arm` reads a user's MJCF, as a public model collection ships it, and returns the
exact model the sweep simulates, as one self-contained MJCF text (it is stored in the log, so the
truth and the physics baselines use the very model that made the data). What it changes, and
says it changed:

* **mesh assets dropped with their geoms** before anything is compiled (the log holds one text,
  not mesh files; a file whose mesh files are absent compiles), refused where a body takes its
  inertia from a mesh (give it an ``<inertial>``); where a link is left with no visible geom,
  **stand-in capsules** from its frame to its children's (massless, no contacts) so a replay
  shows the arm;
* **``strip_joints``** (the sweep config's list, e.g. a gripper's fingers): those joints removed
  with the actuators, tendons and equality constraints attached only to them; their bodies stay,
  welded to their parents, as rigid mass;
* **one motor per joint**, exactly a gain-1 torque motor whatever the file's defaults (its own
  default class ``racer5_motor``, every attribute explicit, checked on the compiled model),
  ``ctrlrange`` = the joint's torque limit: the drive model (deadzone, saturation) and the servo
  act on joint torque. The arm's own actuators give the torque limit where the config's
  ``limits.torque`` does not (a motor's ``ctrlrange`` x gear, a ``forcerange``, or the joint's
  ``actuatorfrcrange``), and are then replaced;
* **rotor inertia**: a joint whose file has no ``armature`` gets :data:`ROTOR_INERTIA_S2` x its
  torque limit (kg m^2), the config's ``rotor_inertia`` where given. Why: a geared drive's rotor
  dominates a real wrist's inertia, and without it a light link under a stiff servo at a 2 ms
  explicit step chatters at the Nyquist frequency (the KUKA iiwa file: 4 of 8 episodes, qdd 597
  rad/s^2 against a limit of 8) -- the sweep would log a robot no drive resembles;
* **joint friction moves into the effects model**: MJCF ``damping`` and ``frictionloss`` become
  the defaults of ``effects.friction.viscous`` and the Coulomb levels, and are zeroed in the
  model (the truth decomposes every torque, so friction lives in one place). A public file's
  damping is often servo tuning, not friction: the sweep's feasibility check says so;
* **contacts off**, Euler integrator, no sensors or keyframes but ``home`` (the file's, by joint
  name, clipped inside the ranges): the sweep is free-space motion whose every force the
  rigid-body truth explains;
* **limits** as custom numerics ``racer5/max_joint_speed`` / ``racer5/max_joint_acceleration``
  (rad/s, rad/s^2), from the config's ``limits`` where given, else from the MJCF's own numerics.

Refused in **one** error listing every problem of the file (each naming its element): a joint
that is not a hinge, a joint without a range, joint stiffness, tendons or equality constraints
not only on stripped joints, a body whose inertia comes from a mesh, an unknown
``strip_joints`` name, repeated joint names. Numbers pass through ``MjSpec.to_xml`` (6
significant digits); the stored text is what is simulated, so the truth stays exact for it.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from racer5.config import ConfigError

SPEED_NUMERIC = "racer5/max_joint_speed"
ACCELERATION_NUMERIC = "racer5/max_joint_acceleration"
MOTOR_CLASS = "racer5_motor"
STAND_IN_PREFIX = "racer5_link_"
# rotor inertia where a file has none: this x the joint's torque limit (kg m^2 per N m, i.e. s^2):
# the limit torque accelerates the rotor alone at 1000 rad/s^2, a geared drive's order of magnitude
ROTOR_INERTIA_S2 = 1e-3


class RobotError(ConfigError):
    """An MJCF cannot be swept or described as given. The message is one line,
    ``robot: WHERE: REASON``; ``reason`` is its last part, for a caller that names the file its own way."""

    def __init__(self, where: str, reason: str | None = None) -> None:
        # one argument: the whole message (an exception unpickled from a worker is rebuilt so)
        super().__init__(where if reason is None else f"robot: {where}: {reason}")
        self.reason = reason if reason is not None else where.split(": ", 2)[-1]
        self.problems: list[str] = [self.reason]  # each problem (a refusal may list several)
        self.model: mujoco.MjModel | None = None  # the file compiled, where it compiled despite them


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
    armature: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the MJCF's rotor inertia, kg m^2
    strip_joints: tuple[str, ...] = ()
    home: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the file's home key by kept joint (NaN: none)


@dataclass(frozen=True)
class PreparedArm:
    info: ArmInfo
    xml: str  # the exact MJCF the sweep simulates and stores
    notes: tuple[str, ...] = field(default_factory=tuple)
    rotor_inertia: np.ndarray = field(default_factory=lambda: np.zeros(0))  # kg m^2, as simulated


def _fail(path: str, message: str) -> RobotError:
    return RobotError(path, message)


def refusal(path: str, problems: Sequence[str], model: mujoco.MjModel | None = None) -> RobotError:
    """Every problem of a file in one line, ``problems`` kept on the error (and the compiled model,
    so a caller can add what else is missing: :func:`limit_problems`)."""
    if len(problems) == 1:
        exc = _fail(path, problems[0])
    else:
        exc = _fail(path, f"{len(problems)} problems: " + "; ".join(f"({i + 1}) {p}" for i, p in enumerate(problems)))
    exc.problems, exc.model = list(problems), model
    return exc


def _refuse(path: str, problems: list[str], model: mujoco.MjModel | None = None) -> None:
    """Raise :func:`refusal` where there is a problem."""
    if problems:
        raise refusal(path, problems, model)


def _spec(path: str) -> mujoco.MjSpec:
    p = Path(path)
    if not p.is_file():
        raise _fail(path, "no such MJCF file" if not p.exists() else "not a file")
    try:
        return mujoco.MjSpec.from_file(str(p))
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "invalid"
        raise _fail(path, f"not a loadable MJCF ({first[:160]})") from None


def _compile(spec: mujoco.MjSpec, path: str, problems: Sequence[str] = ()) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "invalid"
        _refuse(path, [*problems, f"does not compile ({first[:160]})"])
        raise AssertionError("unreachable") from None


def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, i: int, prefix: str) -> str:
    return mujoco.mj_id2name(model, obj, i) or f"{prefix}_{i + 1}"


def structure_problems(model: mujoco.MjModel, names: Sequence[str]) -> list[str]:
    """What racer5's truth and physics models do not cover, each naming its element: a joint that
    is not a hinge or has no range, a joint spring, tendons, equality constraints."""
    problems = []
    if model.njnt == 0:
        problems.append("has no joints")
    others = [j for j in range(model.njnt) if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE]
    for j in others:
        kind = mujoco.mjtJoint(model.jnt_type[j]).name.removeprefix("mjJNT_").lower()
        problems.append(f"joint {names[j]!r} is a {kind} joint; racer5 models hinge joints only")
    for j in range(model.njnt):
        if j not in others and not model.jnt_limited[j]:
            problems.append(f'joint {names[j]!r} has no range; give it range="LO HI"')
        if model.jnt_stiffness[j] != 0:
            problems.append(f"joint {names[j]!r} has stiffness {model.jnt_stiffness[j]:g}; springs are not modelled")
    for t in range(model.ntendon):
        name = _name(model, mujoco.mjtObj.mjOBJ_TENDON, t, "tendon")
        problems.append(f"tendon {name!r}: racer5's truth covers joints, not tendons (strip the joints it couples)")
    for e in range(model.neq):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_EQUALITY, e) or f"#{e + 1}"
        problems.append(f"equality constraint {name}: racer5's truth does not model them (strip the joints it ties)")
    if len(set(names)) != len(names):
        problems.append(f"joint names repeat: {', '.join(names)}")
    coupled = {names[j] for j in range(model.njnt) if j not in kept_joints(model)}
    if coupled:
        listed = ", ".join(f'"{n}"' for n in names if n in coupled)
        problems.append(
            "to sweep without them (a gripper's fingers, a floating base), put in the sweep config: "
            f"strip_joints = [{listed}]"
        )
    return problems


def kept_joints(model: mujoco.MjModel) -> list[int]:
    """The joints a sweep would keep: hinges not coupled by a tendon or an equality constraint
    (the others are a gripper's or a tool's: ``strip_joints``)."""
    coupled = {j for j in range(model.njnt) if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE}
    for t in range(model.ntendon):
        adr, num = model.tendon_adr[t], model.tendon_num[t]
        coupled |= {int(model.wrap_objid[w]) for w in range(adr, adr + num)
                    if model.wrap_type[w] == mujoco.mjtWrap.mjWRAP_JOINT}  # fmt: skip
    for e in range(model.neq):
        if model.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT:
            coupled |= {int(i) for i in (model.eq_obj1id[e], model.eq_obj2id[e]) if i >= 0}
    return [j for j in range(model.njnt) if j not in coupled]


def check_structure(model: mujoco.MjModel, path: str, names: Sequence[str]) -> None:
    """Refuse, in one line listing every problem, what :func:`structure_problems` finds."""
    _refuse(path, structure_problems(model, names))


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


_QPOS_SIZE = {mujoco.mjtJoint.mjJNT_FREE: 7, mujoco.mjtJoint.mjJNT_BALL: 4}


def _home_by_joint(spec: mujoco.MjSpec) -> dict[str, float]:
    """The file's ``home`` key by joint name (hinge and slide joints; empty where it has none or
    its length does not fit the file's joints)."""
    homes = [k for k in spec.keys if k.name == "home"]
    if not homes:
        return {}
    qpos = np.asarray(homes[0].qpos, dtype=float)
    out, adr = {}, 0
    for joint in spec.joints:
        size = _QPOS_SIZE.get(joint.type, 1)
        if size == 1 and adr < len(qpos):
            out[joint.name] = float(qpos[adr])
        adr += size
    return out if adr == len(qpos) else {}


def _clean(spec: mujoco.MjSpec, strip: Sequence[str], problems: list[str], notes: list[str]) -> None:
    """Before anything is compiled: mesh geoms and assets dropped (their files may be absent), and
    the ``strip`` joints removed with what is attached only to them. Problems are appended."""
    _drop_meshes(spec, problems, notes)
    _strip_joints(spec, strip, problems, notes)


def _drop_meshes(spec: mujoco.MjSpec, problems: list[str], notes: list[str]) -> None:
    """Drop mesh geoms, meshes, height fields, skins and textures (the log holds one text); a
    problem where a body takes its inertia from a mesh."""
    # a geom of a mesh, or a primitive fitted to one (mesh="..." without type="mesh"): both need its file
    meshes = [g for g in spec.geoms if g.type in (mujoco.mjtGeom.mjGEOM_MESH, mujoco.mjtGeom.mjGEOM_SDF) or g.meshname]
    mode = spec.compiler.inertiafromgeom
    seen = set()
    for g in meshes:
        if mode == mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_TRUE or (
            mode == mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_AUTO and not g.parent.explicitinertial
        ):
            if g.parent.name not in seen and g.density != 0:
                seen.add(g.parent.name)
                problems.append(f"body {g.parent.name!r} takes its inertia from mesh geoms; give it an <inertial>")
    for g in meshes:
        spec.delete(g)
    for kind in (spec.meshes, spec.hfields, spec.skins, spec.textures):
        for m in list(kind):
            spec.delete(m)
    for g in [g for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_HFIELD]:
        spec.delete(g)
    for m in spec.materials:
        m.textures = [""] * len(m.textures)
    if meshes:
        notes.append(f"{len(meshes)} mesh geom(s) dropped with their mesh assets (inertia from the inertials)")


def without_meshes(path: str) -> str | None:
    """The MJCF at ``path`` with its mesh assets dropped with their geoms (their files may be
    absent), as one text; None where it has none. Refused (one line, every body listed) where a
    body takes its inertia from a mesh."""
    spec = _spec(path)
    if not spec.meshes and not any(g.type == mujoco.mjtGeom.mjGEOM_MESH or g.meshname for g in spec.geoms):
        return None
    problems: list[str] = []
    _drop_meshes(spec, problems, [])
    _refuse(path, problems)
    return spec.to_xml()


def _strip_joints(spec: mujoco.MjSpec, strip: Sequence[str], problems: list[str], notes: list[str]) -> None:
    """Remove the ``strip`` joints, the actuators on them, and the tendons and equality
    constraints attached only to them (one attached to a kept joint too is a problem)."""
    if not strip:
        return
    names = {j.name for j in spec.joints}
    unknown = [s for s in strip if s not in names]
    for s in unknown:
        problems.append(f"strip_joints: {s!r} is not a joint of the file (joints: {', '.join(sorted(names))})")
    gone = set(strip) - set(unknown)
    tendons = set()
    for t in list(spec.tendons):
        joints = {w.target.name for w in t.path if w.type == mujoco.mjtWrap.mjWRAP_JOINT}
        if joints and joints <= gone:
            tendons.add(t.name)
            spec.delete(t)
        elif joints & gone:
            problems.append(f"tendon {t.name!r} couples stripped joints with kept ones ({', '.join(sorted(joints))})")
    equalities = 0
    for e in list(spec.equalities):
        if e.type == mujoco.mjtEq.mjEQ_JOINT:
            tied = {x for x in (e.name1, e.name2) if x}
            if tied <= gone:
                spec.delete(e)
                equalities += 1
            elif tied & gone:
                problems.append(f"equality {e.name or '(unnamed)'!r} ties a stripped joint to a kept one")
        elif e.type == mujoco.mjtEq.mjEQ_TENDON and {e.name1, e.name2} - {""} <= tendons:
            spec.delete(e)
            equalities += 1
    actuators = 0
    for a in list(spec.actuators):
        if a.target in gone or a.target in tendons:
            spec.delete(a)
            actuators += 1
    for j in list(spec.joints):
        if j.name in gone:
            spec.delete(j)
    if gone:
        notes.append(
            f"stripped {len(gone)} joint(s) ({', '.join(s for s in strip if s in gone)}; their bodies kept as rigid "
            f"mass) with {actuators} actuator(s), {len(tendons)} tendon(s), {equalities} equality constraint(s)"
        )


def _read_arm(path: str, strip: tuple[str, ...]) -> tuple[mujoco.MjSpec, mujoco.MjModel, list[str], dict[str, float]]:
    """The file cleaned (meshes, ``strip``), compiled and checked: one refusal for every problem."""
    spec = _spec(path)
    home = _home_by_joint(spec)
    problems: list[str] = []
    notes: list[str] = []
    _clean(spec, strip, problems, notes)
    for k in list(spec.keys):  # a key sized for the file's joints does not fit once joints are stripped
        spec.delete(k)
    for sensor in list(spec.sensors):  # dropped anyway (the log's sensors are racer5's); one may name a stripped joint
        spec.delete(sensor)
    model = _compile(spec, path, problems)
    names = [_name(model, mujoco.mjtObj.mjOBJ_JOINT, j, "joint") for j in range(model.njnt)]
    _refuse(path, [*problems, *structure_problems(model, names)], model)
    return spec, model, notes, home


@functools.lru_cache(maxsize=16)
def _inspect(path: str, stamp: tuple[int, int], strip: tuple[str, ...] = ()) -> ArmInfo:
    _, model, _, home = _read_arm(path, strip)
    return _info_of(model, path, strip, home)


def _info_of(
    model: mujoco.MjModel, path: str, strip: tuple[str, ...] = (), home: dict[str, float] | None = None
) -> ArmInfo:
    names = tuple(_name(model, mujoco.mjtObj.mjOBJ_JOINT, j, "joint") for j in range(model.njnt))
    home = home or {}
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
        armature=model.dof_armature.copy(),
        strip_joints=strip,
        home=np.array([home.get(n, np.nan) for n in names]),
    )


def _stamp(path: str) -> tuple[int, int]:
    try:
        st = os.stat(path)
    except OSError:
        return (0, 0)
    return (st.st_mtime_ns, st.st_size)


def inspect_arm(path: str | Path, strip_joints: Sequence[str] = ()) -> ArmInfo:
    """Joint names, ranges and the limits an MJCF states, ``strip_joints`` removed (read once per
    file version)."""
    return _inspect(str(path), _stamp(str(path)), tuple(strip_joints))


def resolve_limits(
    info: ArmInfo,
    speed: Sequence[float] | np.ndarray | None = None,
    acceleration: Sequence[float] | np.ndarray | None = None,
    torque: Sequence[float] | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed, acceleration and torque limits: the config's where given, else the MJCF's; every
    missing one is listed in one error."""
    out, problems = [], []
    for label, given, stated, where in (
        ("speed", speed, info.speed, f'<numeric name="{SPEED_NUMERIC}" data="..."/> in the MJCF'),
        ("acceleration", acceleration, info.acceleration, f'<numeric name="{ACCELERATION_NUMERIC}" data="..."/>'),
        ("torque", torque, info.torque, "a ctrlrange on the joint's motor or an actuatorfrcrange"),
    ):
        n = len(info.joint_names)
        values = np.broadcast_to(np.asarray(given, dtype=float), (n,)).copy() if given is not None else stated
        missing = [info.joint_names[j] for j in range(len(values)) if not np.isfinite(values[j]) or values[j] <= 0]
        if missing:
            problems.append(
                f"no {label} limit for joint {missing[0]!r}"
                + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else "")
                + f"; give limits.{label} in the sweep config (the datasheet's) or {where}"
            )
        out.append(values)
    _refuse(info.path, problems)
    return out[0], out[1], out[2]


def limit_problems(exc: RobotError, limits: dict[str, Any]) -> list[str]:
    """The limits missing besides the problems ``exc`` refused its file for (where the file
    compiled), so one refusal lists them all: for the joints a sweep would keep
    (:func:`kept_joints`). ``limits``: the config's, parsed for those joints (or None)."""
    if exc.model is None:
        return []
    kept = kept_joints(exc.model)
    full = _info_of(exc.model, "-")
    per_joint = lambda a: a[kept] if len(a) == exc.model.njnt else np.full(len(kept), np.nan)  # noqa: E731
    info = replace(
        full, joint_names=tuple(full.joint_names[j] for j in kept), position_lower=full.position_lower[kept],
        position_upper=full.position_upper[kept], torque=full.torque[kept], speed=per_joint(full.speed),
        acceleration=per_joint(full.acceleration), damping=full.damping[kept], frictionloss=full.frictionloss[kept],
    )  # fmt: skip
    try:
        resolve_limits(info, limits.get("speed"), limits.get("acceleration"), limits.get("torque"))
    except RobotError as more:
        return more.problems
    except (ValueError, IndexError):  # the config's values do not fit the kept joints: said once the file is fixed
        return []
    return []


def rotor_inertia(info: ArmInfo, torque: Sequence[float], given: Sequence[float] | None = None) -> np.ndarray:
    """Per joint, kg m^2: ``given`` (the config's ``rotor_inertia``), else the file's armature, else
    :data:`ROTOR_INERTIA_S2` x the torque limit where the file has none."""
    if given is not None:
        return np.asarray(given, dtype=float)
    return np.where(info.armature > 0, info.armature, ROTOR_INERTIA_S2 * np.asarray(torque, dtype=float))


def _strip(spec: mujoco.MjSpec, info: ArmInfo, notes: list[str]) -> None:
    """Drop what the sweep replaces or does not model: actuators, sensors, keyframes, and the
    joints' own damping and dry friction (they move into the effects model)."""
    if spec.actuators:
        notes.append(f"its {len(spec.actuators)} actuator(s) replaced by one gain-1 torque motor per joint")
    for a in list(spec.actuators):
        spec.delete(a)
    for s in list(spec.sensors):
        spec.delete(s)
    for k in list(spec.keys):
        spec.delete(k)
    if np.any(info.damping) or np.any(info.frictionloss):
        notes.append("its joint damping/frictionloss moved into effects.friction (viscous/Coulomb defaults)")
    for joint in spec.joints:
        joint.damping = np.zeros_like(np.asarray(joint.damping, dtype=float))
        joint.frictionloss = 0.0


def _set_armature(spec: mujoco.MjSpec, info: ArmInfo, armature: np.ndarray, given: bool, notes: list[str]) -> None:
    by_name = {j.name: j for j in spec.joints}
    changed = []
    for name, value, stated in zip(info.joint_names, armature, info.armature, strict=True):
        if not np.isclose(value, stated, rtol=1e-9, atol=0):
            by_name[name].armature = float(value)
            changed.append(f"{name} {value:.3g}")
    if changed:
        why = (
            "the config's rotor_inertia"
            if given
            else f"the file has none: {ROTOR_INERTIA_S2:g} s^2 x the torque limit; the config's rotor_inertia sets it"
        )
        notes.append(f"rotor inertia (armature, kg m^2) {', '.join(changed)} ({why})")


def _motor_settings(act: mujoco.MjsActuator | mujoco.MjsDefault, torque: float | None = None) -> None:
    """Exactly a gain-1 torque motor: every attribute a default class could set, explicit."""
    a = act.actuator if isinstance(act, mujoco.MjsDefault) else act
    a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    a.gainprm = np.r_[1.0, np.zeros(len(a.gainprm) - 1)]
    a.biastype = mujoco.mjtBias.mjBIAS_NONE
    a.biasprm = np.zeros(len(a.biasprm))
    a.dyntype = mujoco.mjtDyn.mjDYN_NONE
    a.dynprm = np.r_[1.0, np.zeros(len(a.dynprm) - 1)]
    a.gear = [1, 0, 0, 0, 0, 0]
    a.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
    a.actlimited = mujoco.mjtLimited.mjLIMITED_FALSE
    a.actdim = -1
    a.actearly = 0
    a.trntype = mujoco.mjtTrn.mjTRN_JOINT
    if torque is not None:
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.ctrlrange = [-torque, torque]


def _add_drive(
    spec: mujoco.MjSpec,
    info: ArmInfo,
    speed: tuple[float, ...],
    acceleration: tuple[float, ...],
    torque: tuple[float, ...],
) -> None:
    """The limits as numerics, one gain-1 torque motor per joint in its own class, the Euler
    integrator, contacts off, and the ``home`` key (the file's by joint name, clipped inside the
    range; else the zero pose, clipped)."""
    for numeric_name, values in ((SPEED_NUMERIC, speed), (ACCELERATION_NUMERIC, acceleration)):
        existing = [x for x in spec.numerics if x.name == numeric_name]
        for x in existing:
            spec.delete(x)
        spec.add_numeric(name=numeric_name, data=list(values))
    motor = spec.add_default(MOTOR_CLASS, spec.default)
    _motor_settings(motor)
    n = len(info.joint_names)
    for j in range(n):
        act = spec.add_actuator(motor, name=f"racer5_motor_{j + 1}", target=info.joint_names[j])
        _motor_settings(act, torque[j])
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    lo, hi = info.position_lower, info.position_upper
    home = np.where(np.isfinite(info.home), info.home, 0.0) if len(info.home) == n else np.zeros(n)
    home = np.clip(home, lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))
    spec.add_key(name="home", qpos=list(home))


def shows_arm(model: mujoco.MjModel) -> bool:
    """Whether a default render (geom groups 0-2) shows any geom on a body that a joint moves."""
    moving = {int(b) for b in model.jnt_bodyid}
    for b in range(1, model.nbody):
        if model.body_parentid[b] in moving:
            moving.add(b)
    return any(
        model.geom_bodyid[g] in moving and model.geom_group[g] <= 2 and model.geom_rgba[g, 3] > 0
        for g in range(model.ngeom)
    )


def add_stand_ins(spec: mujoco.MjSpec, model: mujoco.MjModel) -> int:
    """Massless, contact-free capsules from each link's frame to its children's (a sphere at the
    end of the chain), where the link has no geom that a default render shows (groups 0-2); the
    number added. ``model`` is ``spec`` compiled (the links' centres of mass)."""
    added = 0
    for body in spec.bodies[1:]:
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body.name) if body.name else -1
        if b <= 0:
            continue
        shown = [g for g in body.geoms if g.group <= 2 and g.rgba[3] > 0]
        if shown:
            continue
        ends = [np.asarray(c.pos, dtype=float) for c in body.bodies]
        ends = [e for e in ends if np.linalg.norm(e) > 1e-3] or [2.0 * np.asarray(model.body_ipos[b], dtype=float)]
        for end in ends:
            length = float(np.linalg.norm(end))
            g = body.add_geom(name=f"{STAND_IN_PREFIX}{body.name}_{added + 1}", contype=0, conaffinity=0, group=1,
                              mass=0, density=0, rgba=[0.62, 0.66, 0.7, 1])  # fmt: skip
            if length > 1e-3:
                g.type, g.fromto = mujoco.mjtGeom.mjGEOM_CAPSULE, [0, 0, 0, *end]
                g.size = [float(np.clip(0.12 * length, 0.02, 0.06)), 0, 0]
            else:
                g.type, g.size = mujoco.mjtGeom.mjGEOM_SPHERE, [0.03, 0, 0]
            added += 1
    return added


def _stand_ins(spec: mujoco.MjSpec, model: mujoco.MjModel, notes: list[str]) -> None:
    """:func:`add_stand_ins`, said in the notes: a replay then shows the arm where meshes are gone."""
    added = add_stand_ins(spec, model)
    if added:
        notes.append(f"{added} stand-in capsule(s) on links with no visible geom (massless, no contacts: replays)")


def _check_motors(model: mujoco.MjModel, path: str, n: int) -> None:
    """The compiled motors are gain-1 torque motors, one per joint in order (whatever the file's defaults)."""
    ok = model.nu == n and all(
        model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
        and model.actuator_gainprm[a, 0] == 1.0
        and not np.any(model.actuator_gainprm[a, 1:])
        and model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE
        and not np.any(model.actuator_biasprm[a])
        and model.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
        and model.actuator_gear[a, 0] == 1.0
        and not model.actuator_forcelimited[a]
        and model.actuator_trnid[a, 0] == a
        for a in range(model.nu)
    )
    if not ok:
        raise _fail(path, "the replacement torque motors did not compile as gain-1 motors; report this as a bug")


def _check_inertials(model: mujoco.MjModel, original: mujoco.MjModel, path: str) -> None:
    """Every body's mass and inertia as the MJCF gave them (a mesh-derived inertia would change)."""
    for b in range(1, min(model.nbody, original.nbody)):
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
    strip: tuple[str, ...] = (),
    armature: tuple[float, ...] | None = None,
) -> PreparedArm:
    info = _inspect(path, stamp, strip)
    spec, cleaned, notes, _ = _read_arm(path, strip)
    _strip(spec, info, notes)
    rotor = rotor_inertia(info, torque, armature)
    _set_armature(spec, info, rotor, armature is not None, notes)
    _add_drive(spec, info, speed, acceleration, torque)
    _stand_ins(spec, cleaned, notes)
    try:
        xml = spec.to_xml()
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "invalid"
        raise _fail(path, f"is not self-contained once prepared ({first[:160]}); inline its assets") from None
    _check_motors(model, path, len(info.joint_names))
    _check_inertials(model, cleaned, path)
    notes.append("contacts off, Euler integrator")
    return PreparedArm(info, xml, tuple(notes), rotor)


def prepare_arm(
    path: str | Path,
    speed: Sequence[float] | np.ndarray | None = None,
    acceleration: Sequence[float] | np.ndarray | None = None,
    torque: Sequence[float] | np.ndarray | None = None,
    strip_joints: Sequence[str] = (),
    rotor_inertia: Sequence[float] | np.ndarray | None = None,
) -> PreparedArm:
    """The MJCF at ``path`` as the exact model a sweep simulates (see the module's docstring)."""
    info = inspect_arm(path, strip_joints)
    v, a, t = resolve_limits(info, speed, acceleration, torque)
    rotor = None if rotor_inertia is None else tuple(map(float, rotor_inertia))
    return _prepare(str(path), _stamp(str(path)), tuple(map(float, v)), tuple(map(float, a)), tuple(map(float, t)),
                    tuple(strip_joints), rotor)  # fmt: skip
