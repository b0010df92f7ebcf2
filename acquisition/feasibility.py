"""Whether a sweep's motion fits its arm's torque limits, judged before anything is simulated.

A public arm's file brings numbers that are not what the sweep assumes (a UR5e's joint
``damping`` of 200 N m s/rad is servo tuning there; moved into viscous friction it needs about
250 N m at 0.4 of max speed against a 150 N m limit): simulated, such a sweep fails mid-run with a
tracking error and no hint. :func:`feasibility` bounds, per joint, the torque the plan needs:

    need = max over the swept configurations of (|gravity| + joint inertia (rotor included) x the
           planned acceleration)
         + Coulomb x Stribeck breakaway + viscous x the top requested speed

(the configurations: the grid's box of angles on the grid protocol, the joint ranges on the
others; 2^J corners, the grid's points where they are few, and 512 seeded random poses).
An estimate, not a bound: the acceleration and the top speed, and friction's breakaway, need not
coincide (which makes it high), while it takes only the inertia matrix's diagonal and leaves out the
Coriolis torque (which makes it low where joints move together: on a smoke pick-place sweep joint 3
logged 32.2 N m against an estimate of 29.5). The log's own check (clipping) catches what it misses.
:func:`check_feasible` refuses a sweep whose need exceeds a joint's torque limit, in one line
naming every such joint with its parts and the fix. :func:`resolved` is what the sweep prints on
its first lines (and in ``--json``): the limits, friction, rotor inertia and servo gains it uses.
:func:`servo_step` bounds the velocity loop's explicit step on the coupled arm (the simulator's
own check is per joint): a mode of two aligned axes counter-rotating has only the rotors'
inertia and chatters at the sample rate under gains scheduled with each joint's whole inertia;
the sweep warns with the rotor inertia that keeps it stable (the log's check has the last word).
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from racer5.acquisition.config import RACER5, SweepConfig
from racer5.config import ConfigError
from racer5.sim.robot import home_pose, joint_limits, load_model


@dataclass(frozen=True)
class Need:
    """Per joint (N m): the parts of the torque the plan needs, and the limit."""

    gravity: np.ndarray
    coulomb: np.ndarray
    viscous: np.ndarray
    inertia: np.ndarray
    limit: np.ndarray
    speed: np.ndarray  # rad/s: the top requested speed
    acceleration: np.ndarray  # rad/s^2: the planned acceleration

    @property
    def total(self) -> np.ndarray:
        return self.gravity + self.coulomb + self.viscous + self.inertia


def _box(config: SweepConfig, model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """The swept angles' box (and the grid's points per joint on a pure grid sweep)."""
    lo, hi = model.jnt_range[:, 0].copy(), model.jnt_range[:, 1].copy()
    if config.protocols != ("grid",):
        return lo, hi, []
    points = [config.joint_grid(j).points(name) for j, name in enumerate(config.joint_names)]
    return np.array([p.min() for p in points]), np.array([p.max() for p in points]), points


def _poses(lo: np.ndarray, hi: np.ndarray, points: list[np.ndarray]) -> np.ndarray:
    n = len(lo)
    poses = [np.array(c) for c in itertools.product(*zip(lo, hi, strict=True))] if n <= 10 else []
    if points and np.prod([len(p) for p in points]) <= 4096:
        poses += [np.array(c) for c in itertools.product(*points)]
    rng = np.random.default_rng(0)
    poses += list(lo + (hi - lo) * rng.random((512, n)))
    return np.array(poses)


@functools.lru_cache(maxsize=8)
def _swept(config: SweepConfig) -> tuple[np.ndarray, np.ndarray]:
    """|gravity| (P, J) and the joint-space inertia M(q) (P, J, J) at the swept poses."""
    model = load_model(xml=config.robot_xml())
    data = mujoco.MjData(model)
    lo, hi, points = _box(config, model)
    poses = _poses(lo, hi, points)
    gravity = np.zeros((len(poses), model.nv))
    mass = np.zeros((len(poses), model.nv, model.nv))
    for i, pose in enumerate(poses):
        data.qpos[:], data.qvel[:] = pose, 0.0
        mujoco.mj_forward(model, data)  # qfrc_bias at rest: gravity alone
        gravity[i] = np.abs(data.qfrc_bias)
        mujoco.mj_fullM(model, data, mass[i])
    return gravity, mass


@functools.lru_cache(maxsize=8)
def _need(config: SweepConfig) -> Need:
    model = load_model(xml=config.robot_xml())
    lim = joint_limits(model)
    swept_gravity, mass = _swept(config)
    acceleration = config.acceleration_fraction * lim.acceleration
    # gravity and inertia at the same pose (their peaks need not share one): the pose that needs most
    worst = np.argmax(swept_gravity + np.diagonal(mass, axis1=1, axis2=2) * acceleration, axis=0)
    columns = np.arange(mass.shape[1])
    gravity = swept_gravity[worst, columns]
    inertia = mass[worst, columns, columns]
    f = config.effects.friction
    speed = max(config.speed_levels) * lim.speed
    on = 1.0 if f.enabled else 0.0
    coulomb = on * np.maximum(f.coulomb_positive, f.coulomb_negative) * np.asarray(f.stribeck_ratio)
    viscous = on * np.asarray(f.viscous) * speed
    return Need(gravity, coulomb, viscous, inertia * acceleration, lim.torque, speed, acceleration)


def feasibility(config: SweepConfig) -> Need:
    """The torque each joint of the sweep needs, by part (see the module's docstring)."""
    return _need(config)


def check_feasible(config: SweepConfig) -> None:
    """Refuse, before simulating, a sweep whose motion needs more torque than a joint has: one
    line naming every such joint, its parts, and the fix (speed levels it can reach, the viscous
    friction it can afford: a file's damping is often servo tuning)."""
    need = feasibility(config)
    bad = np.flatnonzero(need.total > need.limit)
    if not len(bad):
        return
    damping = _file_damping(config)
    parts = []
    for j in bad:
        name = config.joint_names[j]
        viscous = config.effects.friction.viscous[j]
        text = (
            f"{name} needs {need.total[j]:.4g} N m against its {need.limit[j]:.4g} N m limit (gravity "
            f"{need.gravity[j]:.3g}, Coulomb {need.coulomb[j]:.3g}, viscous {viscous:.3g} N m s/rad x "
            f"{need.speed[j]:.3g} rad/s = {need.viscous[j]:.3g}, inertia x {need.acceleration[j]:.3g} rad/s^2 = "
            f"{need.inertia[j]:.3g})"
        )
        room = need.limit[j] - need.gravity[j] - need.coulomb[j] - need.inertia[j]
        fixes = []
        if room > 0 and need.viscous[j] > 0:  # what viscous friction and speed the rest leaves
            fixes.append(f"[effects.friction] viscous = {{{name} = {0.95 * room / need.speed[j]:.3g}}} or less")
            top = max(config.speed_levels) * room / need.viscous[j]
            fixes.append(f"speed_levels up to {np.floor(0.95 * top * 1000) / 1000:g}")
        if (
            fixes
            and damping is not None
            and damping[j] > 0
            and np.isclose(damping[j], config.effects.friction.viscous[j])
        ):
            fixes[0] += f" (the file's damping {damping[j]:g} is servo tuning in many public files, not friction)"
        spare = need.limit[j] - need.gravity[j] - need.coulomb[j] - need.viscous[j]  # left for accelerating
        if spare > 0 and need.inertia[j] > 0:
            fraction = config.acceleration_fraction * 0.95 * spare / need.inertia[j]
            fixes.append(f"acceleration_fraction up to {np.floor(fraction * 100) / 100:g}")
        if room <= 0 and spare <= 0:
            fixes.append("a grid with less gravity load, or limits.torque from the datasheet")
        parts.append(text + ("; fix: " + " or ".join(fixes) if fixes else ""))
    raise ConfigError("feasibility: " + "; ".join(parts) + " (racer5.acquisition.feasibility; before simulating)")


def _file_damping(config: SweepConfig) -> np.ndarray | None:
    if config.robot == RACER5:
        return None
    from racer5.sim.arm import inspect_arm

    return inspect_arm(config.robot, config.strip_joints).damping


def resolved(config: SweepConfig) -> dict[str, Any]:
    """What the sweep uses, per joint name: the limits, friction, rotor inertia, the servo's gains
    (at the home pose; scheduled along the reference where ``controller.gain_schedule``) and the
    torque the plan needs."""
    from racer5.sim.effects import Effects
    from racer5.sim.servo import Servo
    from racer5.sim.simulate import joint_inertia

    model = load_model(xml=config.robot_xml())
    lim = joint_limits(model)
    f = config.effects.friction
    c = config.controller
    servo = Servo(c, joint_inertia(model, home_pose(model)) * c.nominal_mass_scale, Effects(config.effects, lim.torque))
    need = feasibility(config)
    step = servo_step(config)
    by = lambda values: {n: float(v) for n, v in zip(config.joint_names, values, strict=True)}  # noqa: E731
    return {
        "limits": {"speed": by(lim.speed), "acceleration": by(lim.acceleration), "torque": by(lim.torque)},
        "friction": {
            "coulomb": by(np.maximum(f.coulomb_positive, f.coulomb_negative)),
            "viscous": by(f.viscous),
            "enabled": f.enabled,
        },
        "rotor_inertia": by(model.dof_armature),
        "servo": {"kp": by(servo.kp), "kv": by(servo.kv), "ki": by(servo.ki), "gain_schedule": c.gain_schedule},
        "need": {"total": by(need.total), "gravity": by(need.gravity), "viscous": by(need.viscous)},
        "servo_step": {
            "ratio": step.ratio,
            "limit": SERVO_STEP_LIMIT,
            "joints": list(step.joints),
            "rotor_inertia": None if step.rotor_inertia is None else by(step.rotor_inertia),
        },
    }


def resolved_lines(info: dict[str, Any]) -> list[str]:
    """:func:`resolved` as the sweep's first lines, one a topic."""
    fmt = lambda d: ", ".join(f"{n} {v:.3g}" for n, v in d.items())  # noqa: E731
    lim, f, s, need = info["limits"], info["friction"], info["servo"], info["need"]
    lines = [
        f"limits: speed rad/s {fmt(lim['speed'])}; acceleration rad/s^2 {fmt(lim['acceleration'])}; "
        f"torque N m {fmt(lim['torque'])}",
        f"friction: Coulomb N m {fmt(f['coulomb'])}; viscous N m s/rad {fmt(f['viscous'])}"
        + ("" if f["enabled"] else " (friction off)"),
        f"rotor inertia kg m^2: {fmt(info['rotor_inertia'])}",
        f"servo at home: Kp 1/s {fmt(s['kp'])}; Kv N m s/rad {fmt(s['kv'])}; Ki N m/rad {fmt(s['ki'])}"
        + (" (Kv, Ki scheduled with the inertia)" if s["gain_schedule"] else ""),
        f"torque needed (estimate) N m: {fmt(need['total'])}",
    ]
    step = info["servo_step"]
    if step["rotor_inertia"] is not None:
        floor = min(step["rotor_inertia"].values()) if step["rotor_inertia"] else 0.0
        lines.append(
            f"warning: servo step: the velocity loop's mode of {', '.join(step['joints'])} (aligned axes "
            f"counter-rotating) reaches {step['ratio']:.2f}, above the explicit step's {step['limit']:g}: it may "
            "chatter at the sample rate where the sweep comes near it (the log's check says); "
            f"rotor_inertia = {floor:.2g} (kg m^2, every joint at least that) or a lower controller.bandwidth_hz "
            "keeps it below"
        )
    return lines


SERVO_STEP_LIMIT = 2.0  # h x the largest eigenvalue of M^-1 (Kv + friction slope) over the swept poses


@dataclass(frozen=True)
class ServoStep:
    """The velocity loop's explicit step on the coupled arm (the diagonal check in the simulator
    misses a mode of two aligned axes counter-rotating: its inertia is the rotors' alone)."""

    ratio: float  # h x max eigenvalue of M(q)^-1 D(q): above about 2 the loop chatters at Nyquist
    joints: tuple[str, ...]  # the joints the worst mode moves most
    rotor_inertia: np.ndarray | None  # a per-joint floor that brings the ratio to SERVO_STEP_LIMIT (None: fine)


def _step_ratios(mass: np.ndarray, armature_add: np.ndarray, slope: np.ndarray, gain: np.ndarray, h: float,
                 scheduled: bool, kv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Per pose, h x the largest eigenvalue of M^-1 D (D the diagonal velocity-loop and friction
    slope), and that eigenvector (the mode)."""
    m = mass + np.diag(armature_add)[None]
    d = slope[None] + (gain[None] * np.diagonal(m, axis1=1, axis2=2) if scheduled else kv[None])
    root = np.sqrt(d)
    values, vectors = np.linalg.eigh(root[:, :, None] * np.linalg.inv(m) * root[:, None, :])
    modes = vectors[:, :, -1] / root  # back from D^(1/2) coordinates
    return h * values[:, -1], modes


@functools.lru_cache(maxsize=8)
def servo_step(config: SweepConfig) -> ServoStep:
    """:class:`ServoStep` of the sweep over the swept poses (those of :func:`feasibility`); none
    in ``mode = "ideal"`` (no servo)."""
    if config.mode == "ideal":
        return ServoStep(0.0, (), None)
    from racer5.sim.effects import Effects
    from racer5.sim.servo import Servo
    from racer5.sim.simulate import joint_inertia

    model = load_model(xml=config.robot_xml())
    c = config.controller
    design = joint_inertia(model, home_pose(model)) * c.nominal_mass_scale
    effects = Effects(config.effects, joint_limits(model).torque)
    servo = Servo(c, design, effects)
    gain = servo.kv / design * c.nominal_mass_scale  # the scheduled Kv(q) = gain x M_jj(q)
    _, mass = _swept(config)
    args = (effects.max_friction_slope(), gain, model.opt.timestep, c.gain_schedule, servo.kv)
    ratios, modes = _step_ratios(mass, np.zeros(model.nv), *args)
    worst = int(np.argmax(ratios))
    ratio = float(ratios[worst])
    weight = np.abs(modes[worst]) / max(np.abs(modes[worst]).max(), 1e-12)
    joints = tuple(n for n, w in zip(config.joint_names, weight, strict=True) if w > 0.3)
    if ratio <= SERVO_STEP_LIMIT:
        return ServoStep(ratio, joints, None)
    armature = model.dof_armature.copy()

    def too_light(floor: float) -> bool:
        return bool(_step_ratios(mass, np.maximum(armature, floor) - armature, *args)[0].max() > SERVO_STEP_LIMIT)

    lo_floor, hi_floor = 0.0, 1.0
    while too_light(hi_floor) and hi_floor < 1e3:
        lo_floor, hi_floor = hi_floor, 2 * hi_floor
    for _ in range(20):
        mid = 0.5 * (lo_floor + hi_floor)
        lo_floor, hi_floor = (mid, hi_floor) if too_light(mid) else (lo_floor, mid)
    unit = 10.0 ** (np.floor(np.log10(hi_floor)) - 1)  # two significant digits, rounded up
    return ServoStep(ratio, joints, np.maximum(armature, float(np.ceil(hi_floor / unit) * unit)))
