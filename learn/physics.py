"""Physics-informed torque models: what the classical answer gives, and priors for hybrids.

Models of the motor torque from a joint state (q, qd, qdd), each also a *prior* a network
can learn the residual of (``train --prior``):

* ``oracle``: the log's exact model: the rigid body of its MJCF, the true friction law, the
  drive's deadzone compensation and saturation, all at the log's own parameters. Evaluated on
  *measured* inputs it is the floor that sensor noise and filter lag leave a perfect model (a
  network can still beat it by denoising).
* ``nominal``: the rigid body at the controller's nominal parameters (masses and inertias x
  ``nominal_mass_scale``, rotor inertias x ``nominal_armature_scale``), no friction: what an
  engineer has from a CAD model.
* ``identified``: physically consistent identification from training rows
  (:mod:`racer5.learn.identification`): every moving link's mass, centre of mass and inertia
  physical (log-Cholesky), rotor inertias positive, per joint asymmetric Coulomb, Stribeck,
  viscous friction and the deadzone, an entropic prior toward the CAD-like start model for what
  the data leave open; fitted on zero-phase derivatives of the measured positions
  (:func:`offline_state`). Its Coulomb level and deadzone threshold are separate terms:
  :func:`friction_report` puts each beside the truth.
* ``identified-ls``: the least squares ``identified`` was before: the joint-torque regressor of
  the rigid body (linear in every body's ten standard inertial parameters and each joint's rotor
  inertia) plus per joint a Coulomb level (symmetric and asymmetric part of a smoothed sign of the
  velocity), a viscous coefficient and an offset, the minimum-norm correction of the start model.
  The regressor comes from the same Newton-Euler code as the truth, one column at a time, so it
  is exact for this robot. A sign(qd) term also describes the deadzone's lift while a joint moves
  in one direction, so its Coulomb level is Coulomb friction plus (part of) the deadzone threshold.

``oracle-hidden`` (:func:`hidden_state_oracle`, no prior) is an elastic-drive log's exact law
from its hidden states (motor side, temperature), the drive rebuilt from the log's configuration:
a reference no learner can reach, not a method.

A fitted model is saved by ``racer5 identify`` as a checkpoint directory (``DIR/physics.json``,
:func:`save_physics`, :func:`load_physics`).

Models serialise to plain JSON (``to_dict``/``prior_from_dict``): a checkpoint never pickles code.
"""

from __future__ import annotations

import functools
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from racer5.config import ConfigError, from_mapping, joint_context
from racer5.learn.data import MIXED_ARMS, Dataset, RowsMemo
from racer5.learn.errors import LearnError
from racer5.learn.identification import (
    DEADZONE_KEYS,
    FRICTION_KEYS,
    Problem,
    deadzone_lift,
    fit,
    friction_torque,
    identifiability,
    parameter_names,
    parameter_scale,
    structural_regressor,
)
from racer5.learn.identification import prior_weight as ident_prior_weight  # identify() has a parameter so named
from racer5.learn.registry import BY_NAME, PHYSICS_FILE, PHYSICS_MODELS, PRIORS  # noqa: F401 (PRIORS: re-exported)
from racer5.sim.arm import RobotError
from racer5.sim.description import RobotDescription, describe_robot
from racer5.sim.dynamics import RigidBodyModel
from racer5.sim.effects import Effects, EffectsConfig
from racer5.sim.regressor import (  # also re-exported: racer5.learn.physics.regressor
    FRICTION_TERMS,
    SIGN_VELOCITY,
    moving_bodies,
    regressor,
    standard_parameters,
    with_parameters,
)
from racer5.sim.robot import joint_limits, load_model

START_MASS_SCALE, START_ARMATURE_SCALE = 0.9, 0.8  # where identification starts: a CAD-like model
_IDENTIFY_ROWS = 12000  # training rows used for the least squares (evenly spaced)


@functools.lru_cache(maxsize=8)
def _rigid(mjcf: str) -> RigidBodyModel:
    """The rigid-body model of an MJCF, compiled once per text (predict may run per sample)."""
    return RigidBodyModel.from_mujoco(load_model(xml=mjcf))


def _effects_config(effects: dict[str, Any], n_joints: int) -> EffectsConfig:
    """A log's stored effects (its per-joint lists are as long as its robot has joints)."""
    with joint_context([f"joint_{j + 1}" for j in range(n_joints)]):
        return from_mapping(EffectsConfig, effects)


@functools.lru_cache(maxsize=8)
def _effects(mjcf: str, effects_json: str) -> Effects:
    model = load_model(xml=mjcf)
    return Effects(_effects_config(json.loads(effects_json), model.nv), joint_limits(model).torque)


def _state(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = np.array(q, dtype=np.float64, ndmin=2)
    return q, np.asarray(qd, dtype=np.float64).reshape(q.shape), np.asarray(qdd, dtype=np.float64).reshape(q.shape)


@dataclass
class NominalModel:
    mjcf: str
    mass_scale: float
    armature_scale: float
    name = "nominal"

    def predict(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        model = _rigid(self.mjcf).scaled(self.mass_scale, self.armature_scale)
        return model.inverse(*_state(q, qd, qdd))

    def parts(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> dict[str, np.ndarray]:
        """The torque split as the truth is (inertial, Coriolis, gravity, friction), N m."""
        t = _rigid(self.mjcf).scaled(self.mass_scale, self.armature_scale).torques(*_state(q, qd, qdd))
        return {"inertial": t.inertial, "coriolis": t.coriolis, "gravity": t.gravity,
                "friction": np.zeros_like(t.gravity)}  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.name, "mjcf": self.mjcf, "mass_scale": self.mass_scale,
                "armature_scale": self.armature_scale}  # fmt: skip


@dataclass
class OracleModel:
    """The log's exact torque law (rigid body, friction, deadzone compensation, saturation)."""

    mjcf: str
    effects: dict[str, Any]
    name = "oracle"

    def predict(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        effects = _effects(self.mjcf, json.dumps(self.effects, sort_keys=True))
        q, qd, qdd = _state(q, qd, qdd)
        needed = _rigid(self.mjcf).inverse(q, qd, qdd) + effects.friction(qd)
        return effects.saturate(effects.compensate_deadzone(needed))

    def needed(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """The torque the joints need (rigid body and friction), before the drive."""
        q, qd, qdd = _state(q, qd, qdd)
        return _rigid(self.mjcf).inverse(q, qd, qdd) + _effects(
            self.mjcf, json.dumps(self.effects, sort_keys=True)
        ).friction(qd)

    def drive(self, needed: np.ndarray) -> np.ndarray:
        """The motor torque for a needed torque: deadzone compensation, then saturation."""
        effects = _effects(self.mjcf, json.dumps(self.effects, sort_keys=True))
        return effects.saturate(effects.compensate_deadzone(needed))

    def parts(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> dict[str, np.ndarray]:
        q, qd, qdd = _state(q, qd, qdd)
        t = _rigid(self.mjcf).torques(q, qd, qdd)
        friction = _effects(self.mjcf, json.dumps(self.effects, sort_keys=True)).friction(qd)
        return {"inertial": t.inertial, "coriolis": t.coriolis, "gravity": t.gravity, "friction": friction}

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.name, "mjcf": self.mjcf, "effects": self.effects}


@dataclass
class LeastSquaresModel:
    """Rigid-body parameters and per-joint friction, fitted by least squares (``identified-ls``).

    ``theta`` holds the standard parameters of :func:`regressor` (per moving body: mass, first
    moments, inertia about the body origin; rotor inertias; friction). The fit moves them from
    the nominal model's by the minimum-norm correction that explains the data, so the masses stay
    physical and the model predicts with one Newton-Euler pass.
    """

    mjcf: str
    theta: list[float]
    rank: int  # numerical rank of the rigid-body regressor: the number of base parameters
    start: list[float]  # the start model's mass and armature scales (welded bodies keep them)
    name = "identified-ls"

    def predict(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        q, qd, qdd = _state(q, qd, qdd)
        base = _rigid(self.mjcf).scaled(*self.start)
        rigid = with_parameters(base, np.asarray(self.theta)).inverse(q, qd, qdd)
        return rigid + self._friction(qd)

    def _friction(self, qd: np.ndarray) -> np.ndarray:
        f = np.asarray(self.theta[-4 * qd.shape[1] :]).reshape(4, -1)
        s = np.tanh(qd / SIGN_VELOCITY)
        return f[0] * s + f[1] * s * s + f[2] * qd + f[3]

    def parts(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> dict[str, np.ndarray]:
        """As the truth splits it; the friction part carries the identified offset too."""
        q, qd, qdd = _state(q, qd, qdd)
        t = with_parameters(_rigid(self.mjcf).scaled(*self.start), np.asarray(self.theta)).torques(q, qd, qdd)
        return {"inertial": t.inertial, "coriolis": t.coriolis, "gravity": t.gravity, "friction": self._friction(qd)}

    @property
    def friction(self) -> dict[str, list[float]]:
        """Identified per-joint friction (N m, N m s/rad): Coulomb by direction, viscous, offset."""
        nv = _rigid(self.mjcf).nv
        f = np.asarray(self.theta[-4 * nv :]).reshape(4, nv)
        sym, asym, viscous, offset = f
        return {"coulomb_positive": (sym + asym).tolist(), "coulomb_negative": (sym - asym).tolist(),
                "viscous": viscous.tolist(), "offset": offset.tolist()}  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.name, "mjcf": self.mjcf, "theta": list(map(float, self.theta)), "rank": self.rank,
                "start": list(map(float, self.start))}  # fmt: skip


@dataclass
class IdentifiedModel:
    """Physically consistent identification (``identified``, :mod:`racer5.learn.identification`).

    ``theta`` holds the standard parameters of every moving body and rotor in :func:`regressor`'s
    order (no friction columns), each body physical; ``friction`` and ``deadzone`` the fitted laws
    per joint (:data:`racer5.learn.identification.FRICTION_KEYS`, ``DEADZONE_KEYS``). It predicts
    the motor current a log measures: one Newton-Euler pass, friction, the deadzone compensation's
    lift. ``unidentified`` names the base combinations the training rows could not determine
    (kept at the start model by the prior).
    """

    mjcf: str
    theta: list[float]
    friction_law: dict[str, list[float]]
    deadzone: dict[str, list[float]]
    rank: int  # base combinations the training rows determine
    start: list[float]
    unidentified: list[str]
    fit: dict[str, Any]  # the optimiser's report (iterations, objective, seconds)
    name = "identified"

    def _law(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        return ({k: np.asarray(v, dtype=np.float64) for k, v in self.friction_law.items()},
                {k: np.asarray(v, dtype=np.float64) for k, v in self.deadzone.items()})  # fmt: skip

    def _rigid_model(self) -> RigidBodyModel:
        return with_parameters(_rigid(self.mjcf).scaled(*self.start), np.asarray(self.theta))

    def predict(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        q, qd, qdd = _state(q, qd, qdd)
        law, dead = self._law()
        needed = self._rigid_model().inverse(q, qd, qdd) + friction_torque(law, qd)
        return needed + deadzone_lift(dead, needed)

    def needed(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """The torque the joints need (rigid body and friction), before the drive's deadzone."""
        law, _ = self._law()
        q, qd, qdd = _state(q, qd, qdd)
        return self._rigid_model().inverse(q, qd, qdd) + friction_torque(law, qd)

    def drive(self, needed: np.ndarray) -> np.ndarray:
        """The motor torque for a needed torque: the identified deadzone compensation added."""
        _, dead = self._law()
        return needed + deadzone_lift(dead, needed)

    def parts(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> dict[str, np.ndarray]:
        """As the truth splits it; ``deadzone`` is the compensation's lift (not one of the scored parts)."""
        q, qd, qdd = _state(q, qd, qdd)
        law, dead = self._law()
        t = self._rigid_model().torques(q, qd, qdd)
        friction = friction_torque(law, qd)
        lift = deadzone_lift(dead, t.inertial + t.coriolis + t.gravity + friction)
        return {"inertial": t.inertial, "coriolis": t.coriolis, "gravity": t.gravity, "friction": friction,
                "deadzone": lift}  # fmt: skip

    @property
    def friction(self) -> dict[str, list[float]]:
        """Identified per-joint friction and deadzone (N m, N m s/rad, rad/s); the Coulomb level
        plus the deadzone threshold is what a least-squares sign(qd) term would carry."""
        law, dead = self._law()
        out = {k: v.tolist() for k, v in law.items()}
        out["deadzone_threshold"] = dead["threshold"].tolist()
        out["compensation_band"] = dead["compensation_band"].tolist()
        for side in ("positive", "negative"):
            out[f"coulomb_plus_deadzone_{side}"] = (law[f"coulomb_{side}"] + dead["threshold"]).tolist()
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.name, "form": "consistent", "mjcf": self.mjcf, "theta": list(map(float, self.theta)),
                "friction": self.friction_law, "deadzone": self.deadzone, "rank": self.rank,
                "start": list(map(float, self.start)), "unidentified": list(self.unidentified),
                "fit": dict(self.fit)}  # fmt: skip


TorqueModel = NominalModel | OracleModel | IdentifiedModel | LeastSquaresModel


def _evenly_spaced(n: int) -> np.ndarray:
    """The rows of ``n`` an identification uses: at most :data:`_IDENTIFY_ROWS`, evenly spaced (all of
    them where ``n`` is smaller, so taking them twice changes nothing)."""
    return np.unique(np.linspace(0, n - 1, min(n, _IDENTIFY_ROWS)).astype(int))


@dataclass
class _Fitting:
    """What both identifications start from: the rows' state, the regressor, the start model."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    rigid: RigidBodyModel
    start: RigidBodyModel
    theta0: np.ndarray
    y: np.ndarray  # (N, nv, P) the regressor, friction columns last

    @property
    def n_rigid(self) -> int:
        """Columns of the bodies and rotors (before the friction basis)."""
        return self.y.shape[2] - FRICTION_TERMS * self.q.shape[1]


def _fitting(mjcf: str, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, tau: np.ndarray, what: str) -> _Fitting:
    if len(q) < 100:
        raise LearnError(f"{what}: {len(q)} training rows, at least 100 are needed")
    rows = _evenly_spaced(len(q))
    q, qd, qdd = _state(q[rows], qd[rows], qdd[rows])
    tau = np.asarray(tau[rows], dtype=np.float64).reshape(q.shape)
    if not all(np.all(np.isfinite(a)) for a in (q, qd, qdd, tau)):
        raise LearnError(f"{what}: the training rows hold NaN or infinite values")
    _check_exciting(mjcf, qd, tau, what)
    rigid = _rigid(mjcf)
    start = rigid.scaled(START_MASS_SCALE, START_ARMATURE_SCALE)
    return _Fitting(q, qd, qdd, tau, rigid, start, standard_parameters(start), regressor(rigid, q, qd, qdd))


STILL_SPEED = 0.01  # rad/s: a joint slower than this throughout the rows does not move (the servo's "held at rest")
TORQUE_UNIT_MARGIN = 3.0  # torques beyond this many times a joint's actuator limit are another unit or another arm


def _check_exciting(mjcf: str, qd: np.ndarray, tau: np.ndarray, what: str) -> None:
    """Refuse rows no fit can learn an arm from: no joint moving, no torque at all, or torques far
    beyond the MJCF's actuator limits (a log in another unit, or of another arm). One line each."""
    fastest = float(np.abs(qd).max()) if qd.size else 0.0
    if fastest < STILL_SPEED:
        raise LearnError(f"{what}: no joint moves in the training rows (the fastest at {fastest:.2g} rad/s): nothing "
                         "to identify; give a log whose joints move (a sweep, an excitation)")  # fmt: skip
    if not np.any(tau):
        raise LearnError(f"{what}: the training rows' torques are all zero: nothing to identify")
    description = _described(mjcf)
    peak = np.abs(tau).max(axis=0)
    with np.errstate(invalid="ignore"):
        over = peak / description.torque
    worst = int(np.nanargmax(np.where(np.isfinite(over), over, -1.0))) if np.isfinite(over).any() else -1
    if worst >= 0 and over[worst] > TORQUE_UNIT_MARGIN:
        name, limit = description.joint_names[worst], float(description.torque[worst])
        raise LearnError(f"{what}: {name}'s torques reach {peak[worst]:.4g} N m, {over[worst]:.0f}x its actuator's "
                         f"limit of {limit:g} N m: a log in another unit (mN m, A?) or of another arm")  # fmt: skip


def _least_squares(f: _Fitting) -> np.ndarray:
    a = f.y.reshape(-1, f.y.shape[2])
    # what the start model predicts (welded bodies included), and the correction the data asks for
    b = f.tau.reshape(-1) - f.start.inverse(f.q, f.qd, f.qdd).reshape(-1)
    return f.theta0 + np.linalg.lstsq(a, b, rcond=1e-9)[0]


def identify_least_squares(
    mjcf: str, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, tau: np.ndarray
) -> LeastSquaresModel:
    """Least-squares fit of :func:`regressor` to measured torques (all joints stacked): ``identified-ls``.

    The solution is the nominal parameters (the MJCF's rigid body with masses x0.9 and rotor
    inertias x0.8, like the controller's nominal model) plus the minimum-norm correction that
    fits the data: directions no motion excites keep their nominal values.
    """
    f = _fitting(mjcf, q, qd, qdd, tau, "identified-ls")
    a = f.y.reshape(-1, f.y.shape[2])[:, : f.n_rigid]
    rigid_rank = int(np.linalg.matrix_rank(a, tol=1e-9 * np.linalg.norm(a, 2)))
    return LeastSquaresModel(mjcf, _least_squares(f).tolist(), rigid_rank, [START_MASS_SCALE, START_ARMATURE_SCALE])


def identify(
    mjcf: str,
    q: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    tau: np.ndarray,
    joints: np.ndarray | None = None,
    prior_weight: float | None = None,
    seconds: float | None = None,
) -> IdentifiedModel:
    """Physically consistent fit (:mod:`racer5.learn.identification`) to measured torques: every
    moving body physical, rotor inertias positive, each joint's friction and deadzone, the entropic
    prior toward the start model. ``joints``: the columns of ``tau`` that are data (default all).
    ``seconds``: the robot time the rows stand for (before any subsample), which sets the prior's
    weight (:func:`racer5.learn.identification.prior_weight`) unless ``prior_weight`` is given."""
    t0 = time.perf_counter()
    f = _fitting(mjcf, q, qd, qdd, tau, "identified")
    nv, n = f.q.shape[1], f.n_rigid
    y = f.y[:, :, :n]
    welded = f.start.inverse(f.q, f.qd, f.qdd) - y @ f.theta0[:n]  # bodies welded to a moving one, at the start
    mask = np.zeros(nv, dtype=bool)
    mask[np.arange(nv) if joints is None else np.asarray(joints)] = True
    problem = Problem(y.reshape(-1, n), f.tau - welded, f.qd, f.theta0[:n], len(moving_bodies(f.rigid)),
                      ident_prior_weight(seconds) if prior_weight is None else prior_weight, mask)  # fmt: skip
    result = fit(problem)
    ident = identifiability(y[:, mask].reshape(-1, n), structural_regressor(f.rigid)[:, :, :n][:, mask].reshape(-1, n),
                            parameter_scale(f.theta0[:n], nv), parameter_names(f.rigid))  # fmt: skip
    keys = ("iterations", "objective", "data_nmse", "least_squares_nmse", "prior_weight", "converged", "message")
    report = {k: result[k] for k in keys}
    report["prior_weight_per_residual"] = problem.prior_weight
    report["robot_seconds"] = seconds
    report["seconds"] = round(time.perf_counter() - t0, 3)
    report["rows"] = len(f.q)
    law = {k: v.tolist() for k, v in result["friction"].items()}
    dead = {k: v.tolist() for k, v in result["deadzone"].items()}
    return IdentifiedModel(mjcf, result["theta"].tolist(), law, dead, ident["rank"],
                           [START_MASS_SCALE, START_ARMATURE_SCALE], ident["unidentified"], report)  # fmt: skip


# identify_rows' fits: compare fits the same training rows for the baselines, the hybrid's prior and the
# generalisation tables
_IDENTIFIED = RowsMemo()


def _identified_rows(data: Dataset, rows: np.ndarray, kind: str) -> IdentifiedModel | LeastSquaresModel:
    check_mjcf(data, kind)
    return cast(
        "IdentifiedModel | LeastSquaresModel", _IDENTIFIED.get(data, rows, lambda: _identify(data, rows, kind), kind)
    )


def _identify(data: Dataset, rows: np.ndarray, kind: str) -> IdentifiedModel | LeastSquaresModel:
    whole, rows = rows, rows[_evenly_spaced(len(rows))]  # identify's own subsample, before the state is gathered
    tau = np.zeros((len(rows), data.n_joints))
    tau[:, data.target_joints] = data.y[rows]
    if kind == "identified-ls":
        s = data.joint_state(rows)
        return identify_least_squares(data.attrs["mjcf"], s[:, 0], s[:, 1], s[:, 2], tau)
    q, qd, qdd = offline_state(data, rows)
    model = identify(data.attrs["mjcf"], q, qd, qdd, tau, np.asarray(data.target_joints),
                     seconds=robot_seconds(data, whole))  # fmt: skip
    model.fit["state"] = f"zero-phase derivatives of the measured positions (Savitzky-Golay, {OFFLINE_WINDOW_S} s)"
    return model


def robot_seconds(data: Dataset, rows: np.ndarray) -> float | None:
    """The robot time ``rows`` stand for: each row's own sample step (to the next sample of its
    episode; the last row of an episode, to the one before), summed. Logs of different sample
    rates count each at its own; None where no row has a step (single-sample episodes)."""
    t, episode = np.asarray(data.time, dtype=np.float64), data.episode
    within = np.where(episode[1:] == episode[:-1], np.diff(t), np.nan)  # between neighbours of one episode
    forward, backward = np.append(within, np.nan), np.insert(within, 0, np.nan)
    picked = np.where(np.isnan(forward), backward, forward)[rows]
    picked = picked[np.isfinite(picked) & (picked > 0)]
    return float(picked.sum()) if len(picked) else None


OFFLINE_WINDOW_S = 0.03  # the zero-phase differentiator's window (15 samples at the sweep's 2 ms)


def offline_state(data: Dataset, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint position, velocity and acceleration of ``rows`` as an identification wants them: the
    measured positions, differentiated *offline* (a Savitzky-Golay filter over each episode, cubic,
    :data:`OFFLINE_WINDOW_S` wide: zero phase). The log's own velocity and acceleration are the
    controller's causal estimates; they lag, and a friction law fitted on them is biased (on the demo
    sweep joint 2's viscous coefficient came out 2.5 where the truth is 4, and extrapolated to faster
    motions worst). An episode too short or unevenly sampled keeps the log's estimates, and so does a
    sweep whose sensors are off (its state is exact)."""
    from scipy.signal import savgol_filter

    s = data.joint_state(rows)
    q, qd, qdd = s[:, 0].copy(), s[:, 1].copy(), s[:, 2].copy()
    sensors = json.loads(data.attrs.get("config", "{}")).get("effects", {}).get("sensors", {})
    if not data.imported and sensors.get("enabled", True) is False:
        return q, qd, qdd
    for episode in np.unique(data.episode[rows]):
        mine = np.flatnonzero(data.episode[rows] == episode)
        whole = np.flatnonzero(data.episode == episode)
        t = data.time[whole]
        steps = np.diff(t)
        if len(steps) and steps.min() <= 0:
            k = int(np.argmin(steps)) + 1
            raise LearnError(f"identify: the time of episode {episode} does not rise (at its sample {k}: "
                             f"{t[k - 1]:.6g} then {t[k]:.6g} s): a damaged log")  # fmt: skip
        if len(whole) < 7 or steps.max() > 1.01 * steps.min():
            continue
        dt = float(np.median(steps))
        window = min(max(5, 2 * round(OFFLINE_WINDOW_S / dt / 2) + 1), len(whole) - (1 - len(whole) % 2))
        position = data.joint_state(whole)[:, 0]
        at = np.searchsorted(whole, rows[mine])
        qd[mine] = savgol_filter(position, window, 3, deriv=1, delta=dt, axis=0)[at]
        qdd[mine] = savgol_filter(position, window, 3, deriv=2, delta=dt, axis=0)[at]
    return q, qd, qdd


def identify_rows(data: Dataset, rows: np.ndarray) -> IdentifiedModel:
    """:func:`identify` on ``rows`` of a dataset (its state and targets; the other joints carry no data).

    The same rows of the same dataset object are fitted once (the fit is deterministic)."""
    model = _identified_rows(data, rows, "identified")
    assert isinstance(model, IdentifiedModel)
    return model


def identify_rows_least_squares(data: Dataset, rows: np.ndarray) -> LeastSquaresModel:
    """:func:`identify_least_squares` on ``rows`` of a dataset (cached like :func:`identify_rows`)."""
    model = _identified_rows(data, rows, "identified-ls")
    assert isinstance(model, LeastSquaresModel)
    return model


_TORQUE_BLOCK = 1 << 16  # rows a physics model's torque is computed for at a time


def torque_on(model: TorqueModel, data: Dataset, rows: np.ndarray | None = None) -> np.ndarray:
    """A model's torque on ``rows`` (default all) of a dataset, target columns only; computed a
    block of rows at a time (each row's torque is its own: the same numbers), so the rows' joint
    state and the model's intermediate arrays are never held for all of them (2.5 GB for the
    paper preset's test rows)."""
    n = len(data) if rows is None else len(rows)
    out = np.empty((n, len(data.target_joints)))
    for i in range(0, n, _TORQUE_BLOCK):
        r = np.arange(i, min(i + _TORQUE_BLOCK, n)) if rows is None else rows[i : i + _TORQUE_BLOCK]
        s = data.joint_state(r)
        out[i : i + len(r)] = model.predict(s[:, 0], s[:, 1], s[:, 2])[:, data.target_joints]
    return out


def physics_model(name: str, data: Dataset, rows: np.ndarray | None = None) -> TorqueModel:
    """The built-in physics model ``name`` (:mod:`racer5.learn.registry`) for a dataset: read from its
    log's attributes, or (``identified``) fitted on ``rows`` (default: every row)."""
    entry = BY_NAME.get(name)
    if entry is None:
        raise LearnError(f"model: {name!r} is not a built-in physics model ({', '.join(PHYSICS_MODELS)})")
    if name == "lagrangian":  # a learned prior: racer5.learn.train.fit_prior trains it (no import circle here)
        raise LearnError("model: lagrangian is a hybrid's prior (train --prior lagrangian); to predict with a "
                         "Lagrangian network, train one (--arch lagrangian) and give its checkpoint")  # fmt: skip
    if name == "oracle-hidden":  # reads the log's hidden states, not (q, qd, qdd): racer5 predict computes it
        raise LearnError("model: oracle-hidden uses the log's hidden states (the motor side, the temperature): "
                         "racer5 predict --model oracle-hidden only")  # fmt: skip
    check_mjcf(data, name)
    if entry.simulated_only and not has_oracle(data):
        raise LearnError(f"{name}: the log's exact torque law is unknown (an imported log or no effects recorded)")
    if name == "rigid-body":
        return NominalModel(data.attrs["mjcf"], 1.0, 1.0)
    if name == "nominal":
        return nominal_from_log(data.attrs)
    if name == "oracle":
        return oracle_from_log(data.attrs)
    rows = np.arange(len(data)) if rows is None else rows
    return identify_rows_least_squares(data, rows) if name == "identified-ls" else identify_rows(data, rows)


def has_oracle(data: Dataset) -> bool:
    """The exact torque law is known: a racer5 sweep's own MJCF and effects (never an imported log)."""
    return "mjcf" in data.attrs and not data.imported and "effects" in json.loads(data.attrs.get("config", "{}"))


def check_mjcf(data: Dataset, what: str) -> None:
    """Refuse a physics model where the log has no kinematic model (an imported log without --mjcf)
    or one that does not load (one line, not MuJoCo's parse error)."""
    if "mjcf" not in data.attrs:
        raise LearnError(f"{what}: the log has no kinematic model (import it with --mjcf ARM.xml)")
    if MIXED_ARMS in data.attrs:
        raise LearnError(f"{what}: {data.attrs[MIXED_ARMS]}; a physics model is one arm's: give logs of one arm "
                         "and payload")  # fmt: skip
    try:
        _described(str(data.attrs["mjcf"]))
    except RobotError as exc:
        raise LearnError(f"{what}: the log's MJCF does not load ({exc.reason})") from None


@functools.lru_cache(maxsize=8)
def _described(mjcf: str) -> RobotDescription:
    return describe_robot(text=mjcf)


def nominal_from_log(attrs: dict[str, Any]) -> NominalModel:
    """The controller's nominal model of a sweep; the MJCF as given (scale 1) for an imported log."""
    controller = json.loads(attrs.get("config", "{}")).get("controller", {})
    return NominalModel(
        attrs["mjcf"], controller.get("nominal_mass_scale", 1.0), controller.get("nominal_armature_scale", 1.0)
    )


def oracle_from_log(attrs: dict[str, Any]) -> OracleModel:
    return OracleModel(attrs["mjcf"], json.loads(attrs["config"]).get("effects", {}))


def hidden_state_needed(log: Any) -> np.ndarray:
    """The torque an elastic-drive log's motors delivered, from its *hidden* states: the link's
    true state, the motor side (``truth/q_motor``, ``qd_motor``, ``qdd_motor``) and the
    temperature through the log's own drive law (``truth/tau - truth/tau_deadzone`` to rounding)."""
    from racer5.acquisition.config import config_from_json
    from racer5.acquisition.runner import make_simulator

    sim = make_simulator(config_from_json(str(log.attrs["config"])))
    drive = sim.drive
    if drive is None:
        raise ConfigError("oracle-hidden: the log has no elastic drive (effects.drive; docs/drive.md)")
    q, qd, qdd = (np.asarray(log[f"truth/{c}"]) for c in ("q", "qd", "qdd"))
    th, thd, thdd = (np.asarray(log[f"truth/{c}_motor"]) for c in ("q", "qd", "qdd"))
    transmitted = drive.transmitted(q, qd, th, thd)
    return (sim.rigid.inverse(q, qd, qdd) + drive.motor_inertia * (thdd - qdd)
            + drive.friction(sim.effects, thd, np.asarray(log["truth/temperature"]), transmitted)
            + drive.ripple(th, thd))  # fmt: skip


def hidden_state_oracle(log: Any) -> np.ndarray:
    """The hidden-state oracle's motor torque: :func:`hidden_state_needed` through the drive's
    deadzone compensation and saturation, as the naive ``oracle`` has them. It uses information
    no learner has (a real arm logs neither the gear's twist nor its temperature): a reference
    for what the drive's effects cost, not a method."""
    from racer5.acquisition.config import config_from_json

    effects = config_from_json(str(log.attrs["config"])).effects
    limits = joint_limits(load_model(xml=str(log.attrs["mjcf"]))).torque
    e = Effects(effects, limits)
    return e.saturate(e.compensate_deadzone(hidden_state_needed(log)))


def prior_from_dict(d: dict[str, Any]) -> TorqueModel:
    """Rebuild a model saved with ``to_dict`` (checkpoints)."""
    kind = d.get("kind") if isinstance(d, dict) else None
    why = ""
    try:
        if kind == "nominal":
            return NominalModel(str(d["mjcf"]), _finite(d, "mass_scale"), _finite(d, "armature_scale"))
        if kind == "oracle":
            return OracleModel(str(d["mjcf"]), dict(d["effects"]))
        if kind == "identified" and "friction" in d:
            return _consistent_from_dict(d)
        if kind in ("identified", "identified-ls"):  # "identified" without friction laws: a 0.x least squares
            return LeastSquaresModel(str(d["mjcf"]), _finite_list(d, "theta"), int(d["rank"]), _finite_list(d, "start"))
    except _BadField as exc:
        why = f": {exc}"
    except (KeyError, TypeError, ValueError, RobotError):
        pass
    raise LearnError(f"not a valid saved torque model (kind {kind!r}{why})")


class _BadField(ValueError):
    """A saved model's field that is there but holds what no fit gives (a NaN, a list of the wrong length)."""


def _finite(d: dict[str, Any], key: str) -> float:
    value = float(d[key])
    if not np.isfinite(value):
        raise _BadField(f"{key} is not a finite number")
    return value


def _finite_list(d: dict[str, Any], key: str) -> list[float]:
    values = [float(v) for v in d[key]]
    if not all(np.isfinite(values)):
        raise _BadField(f"{key} holds a NaN or infinite value")
    return values


def _consistent_from_dict(d: dict[str, Any]) -> IdentifiedModel:
    nv = _rigid(str(d["mjcf"])).nv

    def joint_lists(table: Any, keys: tuple[str, ...]) -> dict[str, list[float]]:
        out = {k: _finite_list(table, k) for k in keys}
        if any(len(v) != nv for v in out.values()):
            raise _BadField("a friction or deadzone list is not one value per joint")
        return out

    theta = _finite_list(d, "theta")
    if len(theta) != 10 * len(moving_bodies(_rigid(str(d["mjcf"])))) + nv:
        raise _BadField("theta does not match the MJCF's bodies")
    return IdentifiedModel(str(d["mjcf"]), theta, joint_lists(d["friction"], FRICTION_KEYS),
                           joint_lists(d["deadzone"], DEADZONE_KEYS), int(d["rank"]), _finite_list(d, "start"),
                           [str(u) for u in d.get("unidentified", [])], dict(d.get("fit", {})))  # fmt: skip


def friction_report(model: IdentifiedModel | LeastSquaresModel, effects: dict[str, Any]) -> dict[str, Any]:
    """Identified friction beside the log's true parameters (and Coulomb + deadzone threshold)."""
    true = _effects_config(effects, len(model.friction["viscous"]))
    on = true.friction.enabled
    zeros = [0.0] * len(model.friction["viscous"])
    threshold = list(true.deadzone.threshold) if true.deadzone.enabled else zeros
    cp, cn = (list(true.friction.coulomb_positive), list(true.friction.coulomb_negative)) if on else (zeros, zeros)
    return {
        "identified": model.friction,
        "true": {
            "coulomb_positive": cp,
            "coulomb_negative": cn,
            "viscous": list(true.friction.viscous) if on else zeros,
            "deadzone_threshold": threshold,
            "coulomb_plus_deadzone_positive": [c + t for c, t in zip(cp, threshold, strict=True)],
            "coulomb_plus_deadzone_negative": [c + t for c, t in zip(cn, threshold, strict=True)],
            # the consistent model's Stribeck rise by direction, (stribeck_ratio - 1) x the Coulomb level
            "stribeck_positive": [(r - 1.0) * c for r, c in zip(true.friction.stribeck_ratio, cp, strict=True)],
            "stribeck_negative": [(r - 1.0) * c for r, c in zip(true.friction.stribeck_ratio, cn, strict=True)],
            "stribeck_velocity": list(true.friction.stribeck_velocity),
            "smoothing_velocity": list(true.friction.smoothing_velocity),
            "compensation_band": list(true.deadzone.compensation_band) if true.deadzone.enabled else zeros,
        },
    }


PHYSICS_FORMAT = "racer5-physics"
PHYSICS_VERSIONS = (1,)  # the physics.json versions this racer5 reads (it writes the last)


def save_physics(model: TorqueModel, out: str | Path, extra: dict[str, Any] | None = None) -> Path:
    """Write ``model`` as a checkpoint directory (``out/physics.json``: the model's ``to_dict``, its
    joint names, and ``extra``) that ``predict --model``, ``sweep --feedforward`` accept."""
    from racer5 import jsonio
    from racer5.acquisition.files import atomic_output

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    payload = {"format": PHYSICS_FORMAT, "version": PHYSICS_VERSIONS[-1], "model": model.to_dict(),
               "joint_names": list(_described(model.mjcf).joint_names), **(extra or {})}  # fmt: skip
    with atomic_output(out / PHYSICS_FILE) as tmp:
        tmp.write_text(jsonio.dumps(payload, indent=2))
    return out


def load_physics(path: str | Path) -> tuple[TorqueModel, dict[str, Any]]:
    """A physics checkpoint (a directory with ``physics.json``, or the file): the model and the payload.
    JSON only: nothing in it can run code."""
    p = Path(path)
    file = p / PHYSICS_FILE if p.is_dir() else p
    try:
        payload = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise LearnError(f"{file}: not a readable racer5 physics checkpoint ({type(exc).__name__})") from None
    if (
        not isinstance(payload, dict)
        or payload.get("format") != PHYSICS_FORMAT
        or not isinstance(payload.get("model"), dict)
    ):
        raise LearnError(f"{file}: not a racer5 physics checkpoint")
    if payload.get("version") not in PHYSICS_VERSIONS:
        raise LearnError(f"{file}: a physics checkpoint of version {payload.get('version')!r}; this racer5 reads "
                         f"version {', '.join(map(str, PHYSICS_VERSIONS))} (a newer racer5 wrote it?)")  # fmt: skip
    try:
        model = prior_from_dict(payload["model"])
    except LearnError as exc:
        raise LearnError(f"{file}: {exc}") from None
    from racer5.learn.payloads import WithPayload, read_payload_file

    adapted = read_payload_file(file.parent)  # racer5 adapt's payload.json beside it
    return (model if adapted is None else WithPayload(model, *adapted)), payload  # type: ignore[return-value]


def attach_mjcf(data: Dataset, path: str | Path) -> Dataset:
    """``data`` with the arm's MJCF from ``path`` (``train --mjcf``, for a log imported without
    one): the physics priors, the identification and the hybrids then run. Its hinges must be the
    log's joints, by name and in order (one line where they are not); the MJCF replaces one an imported
    log carries, and a sweep's own (the arm that made its data and truth) is never replaced. Returns
    ``data`` itself."""
    from racer5.acquisition.importer import robot_for

    if not data.imported and data.attrs.get("mjcf"):  # a sweep's arm is the one that made its data and truth
        raise LearnError(f"--mjcf {path}: the log is a racer5 sweep and carries the MJCF that made it; --mjcf is for a "
                         "log imported without its arm's model")  # fmt: skip
    robot = robot_for(str(path), data.joint_names)
    assert robot is not None
    data.attrs = {**data.attrs, "mjcf": robot.mjcf}
    return data
