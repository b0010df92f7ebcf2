"""Two ways to make data from a reference trajectory: *ideal* and *closed-loop*.

Both return a :class:`Record`: the measured channels (``q``, ``qd``, ``qdd``, ``tau``) as a
controller would log them, and the exact truth (``truth/...``): state, motor torque and its
parts, with ``truth/tau`` equal to ``tau_inertial + tau_coriolis + tau_gravity + tau_friction +
tau_deadzone + tau_saturation``.

* **ideal**: the exact motor torque the robot needs to follow the reference (rigid body +
  friction + the deadzone's inverse, then clipped at saturation; the clipped amount is
  ``tau_saturation``, non-zero only where the reference asks for more than the drive has).
* **closed-loop**: the arm simulated forward in MuJoCo, tracking the reference with a PD
  controller plus feedforward from a *nominal* model (masses and rotor inertias deliberately
  wrong, friction half-compensated) at the servo period. Friction, deadzone and saturation act
  on the motion, the controller sees only measured signals, so tracking errors are real.
  ``tau_saturation`` is zero: the joint simply gets the clipped torque.

Many episodes run in lock-step through ``mujoco.rollout`` (one C call per servo period for
the whole batch), which is what makes the closed loop nearly as fast as raw ``mj_step``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np
from mujoco import rollout

from racer5.sim.config import JOINT_NAMES, ConfigError, check_joint_range, check_range
from racer5.sim.dynamics import RigidBodyModel, RigidBodyTorques
from racer5.sim.effects import Effects, EffectsConfig
from racer5.sim.robot import SimulationDiverged, check_finite, joint_limits, load_model
from racer5.sim.sensors import Sensors

TRUTH_PARTS = (
    "tau_inertial",
    "tau_coriolis",
    "tau_gravity",
    "tau_friction",
    "tau_deadzone",
    "tau_saturation",
)


@dataclass(frozen=True)
class ControllerConfig:
    """Joint PD + nominal-model feedforward at the servo period."""

    servo_period: float = 0.002  # s, the C5G's
    physics_substeps: int = 1  # physics steps per servo period
    bandwidth_hz: float = 8.0  # closed-loop natural frequency of the PD loop
    damping_ratio: float = 1.0
    nominal_mass_scale: float = 0.9  # the nominal model's masses and inertias / the truth's
    nominal_armature_scale: float = 0.8  # the nominal rotor inertias / the truth's
    friction_compensation: float = 0.5  # fraction of the true friction law fed forward
    max_tracking_error: float = 0.2  # rad; beyond it the run is declared diverged

    def __post_init__(self) -> None:
        check_range("controller.servo_period", self.servo_period, 1e-4, 0.016)
        if not isinstance(self.physics_substeps, int) or not 1 <= self.physics_substeps <= 20:
            raise ConfigError(f"controller.physics_substeps: {self.physics_substeps} is out of range, allowed [1, 20]")
        check_range("controller.bandwidth_hz", self.bandwidth_hz, 0.5, 40.0)
        check_range("controller.damping_ratio", self.damping_ratio, 0.1, 3.0)
        check_range("controller.nominal_mass_scale", self.nominal_mass_scale, 0.5, 1.5)
        check_range("controller.nominal_armature_scale", self.nominal_armature_scale, 0.0, 2.0)
        check_range("controller.friction_compensation", self.friction_compensation, 0.0, 1.0)
        check_range("controller.max_tracking_error", self.max_tracking_error, 0.0, 3.0, lo_open=True)


@dataclass(frozen=True)
class Reference:
    """A reference trajectory sampled at the servo period: (N, 6) arrays, rad, rad/s, rad/s^2."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    def __post_init__(self) -> None:
        shapes = {a.shape for a in (self.q, self.qd, self.qdd)}
        if len(shapes) != 1 or self.q.ndim != 2 or self.q.shape[1] != len(JOINT_NAMES):
            raise ValueError(
                f"reference arrays must all be (N, 6), got {[a.shape for a in (self.q, self.qd, self.qdd)]}"
            )
        if not all(np.all(np.isfinite(a)) for a in (self.q, self.qd, self.qdd)):
            raise ValueError("reference holds NaN or inf")

    def __len__(self) -> int:
        return len(self.q)


@dataclass
class Record:
    """One simulated episode: channel name -> (N, 6) array (``time`` is (N,))."""

    channels: dict[str, np.ndarray] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.channels[name]

    def __len__(self) -> int:
        return len(self.channels["time"])


class Simulator:
    """The simulated Racer-5 with its effects, sensors and controller.

    >>> sim = Simulator()
    >>> q = np.tile([0.0, 0.0, -np.pi / 2, 0.0, np.pi / 2, 0.0], (100, 1))
    >>> rec = sim.ideal(Reference(q, 0 * q, 0 * q), np.random.default_rng(0))
    >>> round(float(rec["truth/tau_gravity"][0, 2]), 2)  # elbow holding the forearm at home
    -10.49
    """

    def __init__(
        self,
        effects: EffectsConfig | None = None,
        controller: ControllerConfig | None = None,
        payload_kg: float = 0.0,
        xml: str | None = None,
    ) -> None:
        self.effects_config = effects if effects is not None else EffectsConfig()
        self.controller = controller if controller is not None else ControllerConfig()
        self.model = load_model(payload_kg, xml=xml)
        self.dt = self.controller.servo_period
        self.model.opt.timestep = self.dt / self.controller.physics_substeps
        self.limits = joint_limits(self.model)
        self.effects = Effects(self.effects_config, self.limits.torque)
        self.sensors = Sensors(self.effects_config.sensors, self.dt)
        self.rigid = RigidBodyModel.from_mujoco(self.model)
        c = self.controller
        self.nominal = self.rigid.scaled(c.nominal_mass_scale, c.nominal_armature_scale)
        self.kp, self.kd = self._gains()
        self._check_step_stability()

    # ---- gains and checks ---------------------------------------------------------------
    def _joint_inertia(self, qpos: np.ndarray) -> np.ndarray:
        """Diagonal of the joint-space inertia matrix M(q), armature included."""
        data = mujoco.MjData(self.model)
        data.qpos[:] = qpos
        mujoco.mj_forward(self.model, data)
        full = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, data, full)
        return np.diag(full).copy()

    def _gains(self) -> tuple[np.ndarray, np.ndarray]:
        """PD gains placing each joint's loop at ``bandwidth_hz`` for the nominal home inertia."""
        inertia = self._joint_inertia(self.model.key("home").qpos) * self.controller.nominal_mass_scale
        w = 2 * np.pi * self.controller.bandwidth_hz
        return inertia * w**2, 2 * self.controller.damping_ratio * inertia * w

    def _check_step_stability(self) -> None:
        """Friction and the D term act explicitly over a physics step: keep them stable."""
        h = self.model.opt.timestep
        slope = self.effects.max_friction_slope() + self.kd
        # The smallest joint inertia over a few extreme poses (candle, home, elbow folded).
        poses = [
            np.zeros(6),
            self.model.key("home").qpos,
            np.array([0, 0, self.limits.position_lower[2], 0, 0, 0]),
        ]
        inertia = np.min([self._joint_inertia(p) for p in poses], axis=0)
        ratio = h * slope / inertia
        if np.any(ratio >= 1.8):
            j = int(np.argmax(ratio))
            raise ConfigError(
                f"{JOINT_NAMES[j]}: friction and damping too stiff for a {h * 1e3:g} ms physics step "
                f"(h*slope/inertia = {ratio[j]:.2f} >= 1.8); raise friction.smoothing_velocity "
                "or controller.physics_substeps"
            )

    def check_reference(self, ref: Reference, name: str = "reference") -> None:
        """Reject a reference outside the joint range or above the speed/acceleration limits."""
        lim = self.limits
        for label, arr, lo, hi in (
            ("position", ref.q, lim.position_lower, lim.position_upper),
            ("speed", ref.qd, -lim.speed * (1 + 1e-9), lim.speed * (1 + 1e-9)),
            ("acceleration", ref.qdd, -lim.acceleration * (1 + 1e-9), lim.acceleration * (1 + 1e-9)),
        ):
            check_joint_range(f"{name}.{label}", arr.min(axis=0), lo, hi)
            check_joint_range(f"{name}.{label}", arr.max(axis=0), lo, hi)

    # ---- ideal mode -----------------------------------------------------------------------
    def ideal(self, ref: Reference, rng: np.random.Generator) -> Record:
        """The exact motor torque that makes the robot follow ``ref``, and its measurement."""
        self.check_reference(ref)
        parts = self.rigid.torques(ref.q, ref.qd, ref.qdd)
        friction = self.effects.friction(ref.qd)
        needed = parts.total + friction
        command = self.effects.deadzone_inverse(needed)  # the identity when the deadzone is off
        tau = self.effects.saturate(command)
        truth = _truth(
            ref.q.copy(), ref.qd.copy(), ref.qdd.copy(), tau, parts, friction,
            deadzone=command - needed, saturation=tau - command, saturated=tau != command,
        )  # fmt: skip
        measured = self.sensors.measure(rng, ref.q, ref.qd, ref.qdd, tau)
        return self._record(len(ref), measured, truth, ref)

    # ---- closed loop ----------------------------------------------------------------------
    def feedforward(self, ref: Reference) -> np.ndarray:
        """Nominal-model torque for the reference: inverse dynamics + compensated friction."""
        ff = self.nominal.inverse(ref.q, ref.qd, ref.qdd)
        return ff + self.controller.friction_compensation * self.effects.friction(ref.qd)

    def closed_loop(self, refs: Sequence[Reference], rngs: Sequence[np.random.Generator]) -> list[Record]:
        """Simulate each reference from rest at its first sample, all in lock-step.

        An episode's result depends only on its own reference and generator: every per-step
        operation is element-wise over the batch, and the episode's noise comes from its own
        generator. The same batch gives the same bits on every run; an episode run in another
        batch agreed bit for bit in the tests (vectorized post-processing could in principle
        differ in the last bit), which is why sweeps fix their batches independently of the
        number of workers.
        """
        if len(refs) != len(rngs):
            raise ValueError("one generator per reference")
        for r in refs:
            self.check_reference(r)
        b, n = len(refs), max(len(r) for r in refs)
        eff, sen, dt = self.effects, self.sensors, self.dt
        substeps = self.controller.physics_substeps
        h = self.model.opt.timestep
        lengths = np.array([len(r) for r in refs])
        # Rows are simulated longest first, so the episodes still running at step k are always
        # the first ``active[k]`` rows: a finished episode costs nothing, and no row is padded.
        order = np.argsort(-lengths, kind="stable")
        active = (lengths[order][None, :] > np.arange(n)[:, None]).sum(axis=1)

        def stack(arrays: list[np.ndarray]) -> np.ndarray:  # (n, b, 6) in simulation order
            out = np.zeros((n, b, 6))
            for row, i in enumerate(order):
                out[: len(arrays[i]), row] = arrays[i]
            return out

        q_ref, qd_ref = stack([r.q for r in refs]), stack([r.qd for r in refs])
        ff = stack(_split(self.feedforward(_concat(refs)), lengths))
        noise_q = stack([sen.position_noise(g, len(r)) for r, g in zip(refs, rngs, strict=True)])

        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        data = mujoco.MjData(self.model)
        nstate = mujoco.mj_stateSize(self.model, spec)
        state = np.zeros((b, nstate))
        for row, i in enumerate(order):
            data.qpos[:] = refs[i].q[0]
            data.qvel[:] = refs[i].qd[0]
            mujoco.mj_getState(self.model, data, state[row], spec)
        iq, iv = slice(1, 7), slice(7, 13)  # layout: time, qpos, qvel

        control = np.zeros((b, substeps, 12))
        out = np.zeros((b, substeps, nstate))
        no_sensors = np.zeros((b, substeps, 0))
        models = [self.model] * b
        stepper = rollout.Rollout(nthread=0)  # steps on this thread; one object, reused every step

        q_log, qd_log, qd1_log = np.zeros((n, b, 6)), np.zeros((n, b, 6)), np.zeros((n, b, 6))
        qm_log, vf_log, u_log, tf_log, dl_log = (np.zeros((n, b, 6)) for _ in range(5))
        kp, kd, alpha = self.kp, self.kd, sen.velocity_alpha
        qm_prev = sen.encode(state[:, iq], noise_q[0])
        vf = np.zeros((b, 6))
        for k in range(n):
            a = int(active[k])
            q, qd = state[:a, iq], state[:a, iv]
            qm = sen.encode(q, noise_q[k, :a])
            if sen.enabled:
                vf = vf[:a] + alpha * ((qm - qm_prev[:a]) * (1.0 / dt) - vf[:a])
            else:
                vf = qd.copy()
            qm_prev = qm
            u = eff.saturate(ff[k, :a] + kp * (q_ref[k, :a] - qm) + kd * (qd_ref[k, :a] - vf))
            tf = eff.friction(qd)
            delivered = eff.deadzone(u)
            control[:a, :, :6] = delivered[:, None, :]
            control[:a, :, 6:] = -tf[:, None, :]
            stepper.rollout(
                models[:a], [data], state[:a], control[:a], control_spec=_CONTROL_SPEC, skip_checks=True,
                nstep=substeps, state=out[:a], sensordata=no_sensors[:a],
            )  # fmt: skip
            q_log[k, :a], qd_log[k, :a], qd1_log[k, :a] = q, qd, out[:a, 0, iv]
            qm_log[k, :a], vf_log[k, :a], u_log[k, :a], tf_log[k, :a], dl_log[k, :a] = qm, vf, u, tf, delivered
            state[:a] = out[:a, -1]
            if k % 64 == 63 or k == n - 1:  # the guard, checked over blocks of steps
                self._guard(q_log, q_ref, state, active, k - k % 64, k + 1, dt)

        stepper.close()

        # Back to the callers' order, one episode after another, for the vectorized truth.
        def episodes(log: np.ndarray) -> np.ndarray:
            rows = np.empty(b, dtype=int)
            rows[order] = np.arange(b)
            return np.concatenate([log[:m, rows[i]] for i, m in enumerate(lengths)])

        q_all, qd_all, qd1_all = episodes(q_log), episodes(qd_log), episodes(qd1_log)
        u_all, tf_all, dl_all = episodes(u_log), episodes(tf_log), episodes(dl_log)
        qm_all, vf_all = episodes(qm_log), episodes(vf_log)
        qdd_all = (qd1_all - qd_all) / h
        # MuJoCo applied delivered - friction; the rigid-body parts split exactly that. The
        # inertial part is the remainder M(q) qdd; every 16th sample is checked against a full
        # inverse-dynamics pass, which catches any force the model does not explain.
        applied = dl_all - tf_all
        coriolis_all, gravity_all = self.rigid.bias(q_all, qd_all)
        inertial_all = applied - coriolis_all - gravity_all
        check = self.rigid.inverse(q_all[::16], qd_all[::16], qdd_all[::16])
        worst = float(np.abs(check - applied[::16]).max())
        if worst > 1e-6 * (1.0 + float(np.abs(applied).max())):
            raise SimulationDiverged(
                f"MuJoCo applied forces the rigid-body model does not explain ({worst:.2e} N m); "
                "a joint limit was probably hit"
            )
        bounds = np.concatenate([[0], np.cumsum(lengths)])
        records = []
        for i, (r, g) in enumerate(zip(refs, rngs, strict=True)):
            m, sl = len(r), slice(bounds[i], bounds[i + 1])
            u, tf, delivered = u_all[sl], tf_all[sl], dl_all[sl]
            parts = RigidBodyTorques(inertial_all[sl], coriolis_all[sl], gravity_all[sl])
            truth = _truth(
                q_all[sl], qd_all[sl], qdd_all[sl], u, parts, tf,
                deadzone=u - delivered, saturation=np.zeros_like(u), saturated=np.abs(u) >= eff.torque_limit,
            )  # fmt: skip
            qd_meas = vf_all[sl]
            measured = {
                "q": qm_all[sl],
                "qd": qd_meas,
                "qdd": sen.acceleration(qd_meas) if sen.enabled else qdd_all[sl].copy(),
                "tau": u + sen.torque_noise(g, m),
            }
            records.append(self._record(m, measured, truth, r))
        return records

    def _guard(
        self, q_log: np.ndarray, q_ref: np.ndarray, state: np.ndarray, active: np.ndarray, k0: int, k1: int, dt: float
    ) -> None:
        """Raise SimulationDiverged on a non-finite state or a tracking error beyond the bound."""
        check_finite(state, time=k1 * dt)
        valid = np.arange(q_log.shape[1])[None, :] < active[k0:k1, None]
        err = np.where(valid[..., None], np.abs(q_ref[k0:k1] - q_log[k0:k1]), 0.0)
        tol = self.controller.max_tracking_error
        if np.any(err > tol):
            k, row, j = np.unravel_index(np.argmax(err), err.shape)
            raise SimulationDiverged(
                f"{JOINT_NAMES[j]} tracking error {err[k, row, j]:.3f} rad exceeds {tol:g} rad "
                f"at t={(k0 + k) * dt:.3f} s"
            )

    def _record(self, n: int, measured: dict, truth: dict, ref: Reference) -> Record:
        channels = {"time": np.arange(n) * self.dt, **measured, **truth}
        channels["reference/q"] = ref.q.copy()
        channels["reference/qd"] = ref.qd.copy()
        channels["reference/qdd"] = ref.qdd.copy()
        return Record(channels)


_CONTROL_SPEC = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_QFRC_APPLIED


def _truth(
    q: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    tau: np.ndarray,
    parts: RigidBodyTorques,
    friction: np.ndarray,
    *,
    deadzone: np.ndarray,
    saturation: np.ndarray,
    saturated: np.ndarray,
) -> dict[str, np.ndarray]:
    """The truth channels of a record, the same for both data makers (see TRUTH_PARTS)."""
    return {
        "truth/q": q,
        "truth/qd": qd,
        "truth/qdd": qdd,
        "truth/tau": tau,
        "truth/tau_inertial": parts.inertial,
        "truth/tau_coriolis": parts.coriolis,
        "truth/tau_gravity": parts.gravity,
        "truth/tau_friction": friction,
        "truth/tau_deadzone": deadzone,
        "truth/tau_saturation": saturation,
        "truth/saturated": saturated,
    }


def _concat(refs: Sequence[Reference]) -> Reference:
    return Reference(*(np.concatenate([getattr(r, c) for r in refs]) for c in ("q", "qd", "qdd")))


def _split(x: np.ndarray, lengths: np.ndarray) -> list[np.ndarray]:
    return np.split(x, np.cumsum(lengths)[:-1])
