"""The optimised excitation (``--protocol excitation-optimal``): a finite Fourier series per joint
whose coefficients make the identification regressor well conditioned (Swevers et al. 1997).

Each joint follows ``q(t) = c + w(t) f(t)`` with ``f(t) = F(t) - F(0)`` and

    F(t) = sum_k  a_k / (k w0) sin(k w0 t)  -  b_k / (k w0) cos(k w0 t),   k = 1 .. harmonics,

so ``qd = sum_k a_k cos(k w0 t) + b_k sin(k w0 t)``: periodic, with base period ``T = 2 pi / w0``.
``w(t)`` is the protocol's C2 fade (quintic smoothstep over ``ramp`` seconds at either end), so
an episode starts and ends at rest at ``c``; between the ramps it runs ``periods`` whole periods
(the noise of a periodic signal averages over them). Positions, speeds and accelerations are
linear in ``x = (c, a, b)``: their limits are linear constraints, evaluated on a dense grid of the
ramps and one period.

The criterion is D-optimality: ``log det(P^T P)`` of the **base** regressor ``P`` (the columns of
:func:`racer5.sim.regressor.regressor` that are linearly independent on the arm: the base
parameters of the rigid body, the rotor inertias, every joint's four friction terms), each column
scaled to unit norm. That is the log of the volume the columns span relative to the product of
their lengths (0 for orthogonal columns, -inf for a dependent one): it does not depend on the units
of a parameter or on how many samples there are, so the grid, the random excitation and this one
compare on one scale. Its gradient is smooth where the condition number's is not (docs/protocol.md).

The optimisation (scipy's SLSQP) sees the regressor at ``samples`` instants of one period (the
torque limits also at instants of the ramps). The regressor's derivatives with respect to each
instant's state come from one batched finite difference per state variable (18 for six joints,
not one per coefficient), the rest by the chain rule through the linear map ``x -> state``. The
torque limits (a fraction of each joint's) are on the rigid-body torque of the sweep's MJCF (the
regressor with its nominal parameters). The path is optimised once, at the top speed level; a
lower level runs the same path slowed down (speeds scale with the level, accelerations with its
square), so every level's path is the optimised one and its collision check holds for all.

Contact: the optimiser keeps every moving body's origin ``FLOOR_CLEARANCE`` above the floor at
its instants (MuJoCo's kinematics, forward differences). After it, every geom of the arm is made a
collision geom of a copy of its model, with the floor (``z = 0``) added; MuJoCo leaves out pairs of
parent and child bodies (and of bodies welded together: the base and the floor). A path that
touches anything at any instant of a dense check is optimised again with its joints' room around
the centre halved (up to three times), else refused.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import mujoco
import numpy as np
from threadpoolctl import threadpool_limits

from racer5.errors import UserError
from racer5.sim.dynamics import RigidBodyModel
from racer5.sim.regressor import _INERTIA_ENTRIES, SIGN_VELOCITY, moving_bodies, regressor
from racer5.sim.robot import JointLimits, joint_names_of, load_model

CRITERION = "log-det"  # of the unit-norm-column base regressor's information matrix (D-optimality)
_FD_STEP = 1e-6  # rad, rad/s, rad/s^2: the regressor's finite difference per state variable
_CHECK_DT = 0.01  # s of top-level time between the instants of the final checks
_SHRINKS = 3  # re-optimisations with the room halved, after a path that touches something
_START = 0.8  # the start's share of each joint's tightest limit
_PAD = 0.97  # the optimiser keeps speeds, accelerations and torques within this share of their limits: its
# instants are a grid, and a peak between two of them may be a few percent higher (checked after, exactly)


class ExcitationError(UserError, ValueError):
    """The optimised excitation cannot meet its limits. The message is one line."""


def window(t: np.ndarray, ramp: float, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A C2 fade-in/fade-out (quintic smoothstep) and its two derivatives."""
    if ramp <= 0:
        one = np.ones_like(t)
        return one, 0 * one, 0 * one
    up, down = np.clip(t / ramp, 0, 1), np.clip((duration - t) / ramp, 0, 1)

    def smooth(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (
            10 * x**3 - 15 * x**4 + 6 * x**5,
            30 * x**2 - 60 * x**3 + 30 * x**4,
            60 * x - 180 * x**2 + 120 * x**3,
        )

    su, sud, sudd = smooth(up)
    sd, sdd_, sddd = smooth(down)
    rising = t < ramp
    falling = t > duration - ramp
    w = np.where(rising, su, np.where(falling, sd, 1.0))
    wd = np.where(rising, sud / ramp, np.where(falling, -sdd_ / ramp, 0.0))
    wdd = np.where(rising, sudd / ramp**2, np.where(falling, sddd / ramp**2, 0.0))
    return w, wd, wdd


@dataclass(frozen=True)
class FourierPath:
    """An optimised excitation path at the top speed level: centre (J,), coefficients (J, 2, H)."""

    centre: np.ndarray
    coefficients: np.ndarray
    period: float  # s, the base period at the top level
    ramp: float  # s, at the top level
    periods: int

    @property
    def duration(self) -> float:
        return 2 * self.ramp + self.periods * self.period

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, qd, qdd (n, J) at top-level times ``t``."""
        bq, bd, bdd = _basis(t, self.period, self.coefficients.shape[2], self.ramp, self.duration)
        ab = self.coefficients.reshape(len(self.centre), -1)  # (J, 2H): a then b
        return self.centre + bq @ ab.T, bd @ ab.T, bdd @ ab.T


def _basis(t: np.ndarray, period: float, harmonics: int, ramp: float, duration: float) -> tuple[np.ndarray, ...]:
    """(n, 2H) maps from (a, b) to the windowed offset, speed and acceleration at times ``t``."""
    w0 = 2 * np.pi / period
    kw = w0 * np.arange(1, harmonics + 1)
    s, c = np.sin(np.outer(t, kw)), np.cos(np.outer(t, kw))
    f = np.hstack([s / kw, (1 - c) / kw])
    fd = np.hstack([c, s])
    fdd = np.hstack([-s * kw, c * kw])
    win, wd, wdd = (x[:, None] for x in window(t, ramp, duration))
    return win * f, wd * f + win * fd, wdd * f + 2 * wd * fd + win * fdd


@dataclass(frozen=True)
class Problem:
    """One optimisation: the limits it keeps and where it looks."""

    model: RigidBodyModel
    lower: np.ndarray  # (J,) position bounds, rad (the margin taken)
    upper: np.ndarray
    speed: np.ndarray  # (J,) rad/s at the top speed level
    acceleration: np.ndarray  # (J,) rad/s^2
    torque: np.ndarray  # (J,) N m, the fraction taken
    period: float
    ramp: float
    periods: int
    harmonics: int
    samples: int  # instants of one period the criterion sees
    kinematics: Any = None  # the MjModel whose body origins keep FLOOR_CLEARANCE above the floor (None: no such rows)


FLOOR_CLEARANCE = 0.1  # m: every moving body's origin above the floor at the optimiser's instants (a capsule
# between two origins then stays above it; the contact check after the optimisation is exact)


class _Heights:
    """Heights (n, B) of the moving bodies' origins above z = 0, and their derivatives by each joint."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model, self.data = model, mujoco.MjData(model)
        self.bodies = [b for b in range(1, model.nbody) if model.body_jntnum[b] > 0]

    def __call__(self, q: np.ndarray) -> np.ndarray:
        out = np.empty((len(q), len(self.bodies)))
        for i, row in enumerate(q):
            self.data.qpos[: len(row)] = row
            mujoco.mj_kinematics(self.model, self.data)
            out[i] = self.data.xpos[self.bodies, 2]
        return out

    def jacobian(self, q: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(J, n, B): d height / d q_j by forward differences."""
        out = np.empty((q.shape[1], *z.shape))
        for j in range(q.shape[1]):
            moved = q.copy()
            moved[:, j] += _FD_STEP
            out[j] = (self(moved) - z) / _FD_STEP
        return out


def base_columns(model: RigidBodyModel) -> np.ndarray:
    """Indices of the regressor's columns that are independent on the arm (its base parameters
    among the rigid body's, and every rotor inertia and friction term): a pivoted QR on random
    states (a fixed generator)."""
    key = b"".join(np.ascontiguousarray(a, dtype=np.float64).tobytes() for a in
                   (model.parent, model.dof, model.pos, model.rot, model.axis, model.gravity))  # fmt: skip
    if key not in _BASE_COLUMNS:
        _BASE_COLUMNS[key] = _base_columns(model)
    return _BASE_COLUMNS[key]


_BASE_COLUMNS: dict[bytes, np.ndarray] = {}  # by the arm's kinematics (the base does not depend on masses)


def _base_columns(model: RigidBodyModel) -> np.ndarray:
    import scipy.linalg

    rng = np.random.default_rng(0)
    n, nv = 256, model.nv
    q = rng.uniform(-np.pi, np.pi, (n, nv))
    y = regressor(model, q, rng.standard_normal((n, nv)), rng.standard_normal((n, nv))).reshape(n * nv, -1)
    norms = np.linalg.norm(y, axis=0)
    live = np.flatnonzero(norms > 1e-9 * norms.max())  # a column no state moves (roundoff) is not one
    with threadpool_limits(1):
        _, r, pivots = scipy.linalg.qr(y[:, live] / norms[live], mode="economic", pivoting=True)
    d = np.abs(np.diag(r))
    return np.sort(live[pivots[: int(np.sum(d > 1e-8 * d[0]))]])


def base_regressor(model: RigidBodyModel, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                   cols: np.ndarray) -> np.ndarray:  # fmt: skip
    """``regressor(model, q, qd, qdd)[:, :, cols]``, computing only those columns: one Newton-Euler
    pass per rigid-body column asked for (and per body whose first moments are, its unit mass), the
    rotor and friction columns in closed form (the same terms as :func:`regressor`'s)."""
    n, nv = len(q), model.nv
    rigid = 10 * len(moving_bodies(model))
    zero = replace(model, mass=np.zeros_like(model.mass), com=np.zeros_like(model.com),
                   inertia=np.zeros_like(model.inertia), armature=np.zeros(nv))  # fmt: skip
    out = np.zeros((n, nv, len(cols)))
    unit_mass: dict[int, np.ndarray] = {}

    def torque(b: int, mass: float, com: np.ndarray, inertia: np.ndarray) -> np.ndarray:
        m, c, i = zero.mass.copy(), zero.com.copy(), zero.inertia.copy()
        m[b], c[b], i[b] = mass, com, inertia
        return replace(zero, mass=m, com=c, inertia=i).inverse(q, qd, qdd)

    bodies = moving_bodies(model)
    for k, col in enumerate(cols):
        if col < rigid:
            b, p = bodies[col // 10], col % 10
            if p < 4 and b not in unit_mass:
                unit_mass[b] = torque(b, 1.0, np.zeros(3), np.zeros((3, 3)))
            if p == 0:
                out[:, :, k] = unit_mass[b]
            elif p < 4:  # m c_k: a unit mass at e_k with zero inertia about the origin
                e = np.eye(3)[p - 1]
                out[:, :, k] = torque(b, 1.0, e, -(np.eye(3) - np.outer(e, e))) - unit_mass[b]
            else:
                a, c = _INERTIA_ENTRIES[p - 4]
                unit = np.zeros((3, 3))
                unit[a, c] = unit[c, a] = 1.0
                out[:, :, k] = torque(b, 0.0, np.zeros(3), unit)
        elif col < rigid + nv:
            out[:, col - rigid, k] = qdd[:, col - rigid]
        else:
            term, j = divmod(col - rigid - nv, nv)
            s = np.tanh(qd[:, j] / SIGN_VELOCITY)
            out[:, j, k] = (s, s * s, qd[:, j], np.ones(n))[term]
    return out


def criterion(model: RigidBodyModel, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> dict[str, Any]:
    """The D-optimality criterion of a set of states (rows), and the condition number, on the
    unit-norm-column base regressor: ``{"name", "value", "condition_number", "parameters", "rank",
    "rows"}`` (``rank``: of the columns, below ``parameters`` where some base parameter is not
    excited at all, as on the grid; then the value is -inf)."""
    cols = base_columns(model)
    y = base_regressor(model, q, qd, qdd, cols).reshape(-1, len(cols))
    logdet, cond = _logdet(y)
    with threadpool_limits(1):
        s = np.linalg.svd(y / np.maximum(np.linalg.norm(y, axis=0), 1e-300), compute_uv=False)
    rank = int(np.sum(s > 1e-8 * s[0])) if len(s) else 0
    return {"name": CRITERION, "value": logdet, "condition_number": cond, "parameters": len(cols),
            "rank": rank, "rows": len(q)}  # fmt: skip


def _logdet(y: np.ndarray) -> tuple[float, float]:
    norms = np.linalg.norm(y, axis=0)
    if np.any(norms == 0):
        return -math.inf, math.inf
    yn = y / norms
    with threadpool_limits(1):  # 64 x 64: threads only fight
        eig = np.linalg.eigvalsh(yn.T @ yn)
    if eig[0] <= 0:
        return -math.inf, math.inf
    return float(np.sum(np.log(eig))), float(math.sqrt(eig[-1] / eig[0]))


class _Evaluator:
    """The criterion, the torques and their gradients with respect to x = (c, a, b), at the
    criterion's and the torque check's instants (one batched regressor call per evaluation)."""

    def __init__(self, problem: Problem, prior: np.ndarray | None = None) -> None:
        self.p = problem
        self.prior = prior  # weighted regressor rows of the paths before this one (their information)
        j, h = len(problem.lower), problem.harmonics
        self.nj, self.h = j, h
        steady = problem.ramp + np.arange(problem.samples) * problem.period / problem.samples
        ramps = np.concatenate([np.linspace(0, problem.ramp, 9)[1:], problem.ramp + problem.periods *
                                problem.period + np.linspace(0, problem.ramp, 9)[:-1]])  # fmt: skip
        self.t = np.concatenate([steady, ramps])
        weight = [problem.periods * problem.period / problem.samples] * problem.samples + [problem.ramp / 8] * 16
        self.root_weight = np.sqrt(np.array(weight))
        duration = 2 * problem.ramp + problem.periods * problem.period
        self.basis = _basis(self.t, problem.period, h, problem.ramp, duration)  # (n, 2H) each
        self.cols = base_columns(problem.model)
        self.cache: dict[bytes, tuple] = {}
        self.grad_cache: dict[bytes, tuple] = {}

    def states(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c, ab = x[: self.nj], x[self.nj :].reshape(self.nj, 2 * self.h)
        bq, bd, bdd = self.basis
        return c + bq @ ab.T, bd @ ab.T, bdd @ ab.T

    def values(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """The criterion and the torques (n, J) at ``x``."""
        key = x.tobytes()
        if key not in self.cache:
            q, qd, qdd = self.states(x)
            y = base_regressor(self.p.model, q, qd, qdd, self.cols)
            self.cache = {key: (y, self._value(y)[0], self.p.model.inverse(q, qd, qdd))}
        _, value, tau = self.cache[key]
        return value, tau

    def _value(self, y: np.ndarray) -> tuple[float, np.ndarray]:
        """The criterion of every instant, each weighted by the time it stands for (the ramps' few
        instants stand for the slow speeds an episode passes through at either end)."""
        rows = self.rows(y)
        if self.prior is not None:
            rows = np.vstack([self.prior, rows])
        value, grad = _logdet_gradient(rows)
        grad = grad[len(rows) - len(self.t) * self.nj :]
        return value, grad.reshape(len(self.t), self.nj, -1) * self.root_weight[:, None, None]

    def rows(self, y: np.ndarray) -> np.ndarray:
        """The criterion's rows of a regressor at the instants: each weighted by its time's root."""
        return (y * self.root_weight[:, None, None]).reshape(len(self.t) * self.nj, -1)

    def gradients(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The criterion's gradient (n_x,) and the torques' derivatives by each instant's state (3J, n, J)."""
        key = x.tobytes()
        if key in self.grad_cache:
            return self.grad_cache[key]
        q, qd, qdd = self.states(x)
        n, nj = q.shape
        bq, bd, bdd = (np.tile(s, (3 * nj, 1)) for s in (q, qd, qdd))
        for k in range(3 * nj):
            (bq, bd, bdd)[k // nj][k * n : (k + 1) * n, k % nj] += _FD_STEP
        self.values(x)
        y0, _, tau0 = self.cache[key]
        dy = (base_regressor(self.p.model, bq, bd, bdd, self.cols).reshape(3 * nj, n, nj, -1) - y0) / _FD_STEP
        dtau = (self.p.model.inverse(bq, bd, bdd).reshape(3 * nj, n, nj) - tau0) / _FD_STEP
        dvalue = np.einsum("sjp,ksjp->ks", self._value(y0)[1], dy)  # (3J, n)
        out = (self._chain(dvalue, slice(None)), dtau)
        self.grad_cache = {key: out}
        return out

    def _chain(self, d: np.ndarray, rows: slice) -> np.ndarray:
        """d (3J, n) of a scalar per instant's state -> (n_x,) through x -> state (summed over instants)."""
        nj = self.nj
        out = np.zeros(nj + nj * 2 * self.h)
        out[:nj] = d[:nj].sum(axis=1)
        for which, basis in enumerate(self.basis):
            out[nj:].reshape(nj, -1)[:] += d[which * nj : (which + 1) * nj] @ basis[rows]
        return out

    def position_jacobian(self, d: np.ndarray) -> np.ndarray:
        """(n B, n_x) of quantities (n, B) of the positions alone, from d (J, n, B) by each joint's position."""
        n, nj, h2 = len(self.t), self.nj, 2 * self.h
        jac = np.zeros((n, d.shape[2], nj + nj * h2))
        for i in range(nj):
            jac[:, :, i] = d[i]
            jac[:, :, nj + i * h2 : nj + (i + 1) * h2] = d[i][:, :, None] * self.basis[0][:, None, :]
        return jac.reshape(n * d.shape[2], -1)

    def torque_jacobian(self, dtau: np.ndarray) -> np.ndarray:
        """(n J, n_x) of the torques at every instant."""
        n, nj, h2 = len(self.t), self.nj, 2 * self.h
        jac = np.zeros((n, nj, nj + nj * h2))
        for i in range(nj):  # the state variable's joint
            jac[:, :, i] += dtau[i]  # d q_i / d c_i = 1
            for which, basis in enumerate(self.basis):
                k = which * nj + i
                jac[:, :, nj + i * h2 : nj + (i + 1) * h2] += dtau[k][:, :, None] * basis[:, None, :]
        return jac.reshape(n * nj, -1)


def _logdet_gradient(y: np.ndarray) -> tuple[float, np.ndarray]:
    """log det of the unit-norm-column ``y``'s information matrix and its gradient by ``y`` (from
    the singular values: defined wherever no column is exactly dependent)."""
    norms = np.linalg.norm(y, axis=0)
    yn = y / norms
    u, s, vt = np.linalg.svd(yn, full_matrices=False)
    s = np.maximum(s, 1e-150)
    return float(2 * np.sum(np.log(s))), 2 * ((u / s) @ vt - yn) / norms


def _kinematic_constraints(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """A x <= b: positions, speeds and accelerations within the limits on a dense grid of the ramps
    and one period (the path is periodic between the ramps)."""
    p, nj, h2 = problem, len(problem.lower), 2 * problem.harmonics
    n_period = max(48, 12 * p.harmonics)
    duration = 2 * p.ramp + p.periods * p.period
    t = np.concatenate([np.linspace(0, p.ramp, 25), p.ramp + np.arange(n_period) * p.period / n_period,
                        duration - p.ramp + np.linspace(0, p.ramp, 25)])  # fmt: skip
    bq, bd, bdd = _basis(t, p.period, p.harmonics, p.ramp, duration)
    rows, bounds = [], []
    for j in range(nj):
        for basis, with_centre, lo, hi in ((bq, True, p.lower[j], p.upper[j]), (bd, False, -p.speed[j], p.speed[j]),
                                           (bdd, False, -p.acceleration[j], p.acceleration[j])):  # fmt: skip
            block = np.zeros((len(t), nj + nj * h2))
            block[:, nj + j * h2 : nj + (j + 1) * h2] = basis
            if with_centre:
                block[:, j] = 1.0
            rows += [block, -block]
            bounds += [np.full(len(t), hi), np.full(len(t), -lo)]
    return np.vstack(rows), np.concatenate(bounds)


def solve(problem: Problem, x0: np.ndarray, max_iterations: int = 40,
          prior: np.ndarray | None = None) -> tuple[np.ndarray, float, np.ndarray]:  # fmt: skip
    """SLSQP from ``x0``: the coefficients, the criterion reached (at the criterion's instants, with
    the ``prior`` rows of the paths before) and this path's rows."""
    from scipy.optimize import minimize

    ev = _Evaluator(problem, prior)
    a, b = _kinematic_constraints(problem)
    scale = 1.0 / max(1, len(ev.cols))
    tau_lim = np.tile(problem.torque, len(ev.t))

    def torque_room(x: np.ndarray) -> np.ndarray:
        tau = ev.values(x)[1].reshape(-1)
        return np.concatenate([tau_lim - tau, tau_lim + tau]) / tau_lim.max()

    def torque_room_jac(x: np.ndarray) -> np.ndarray:
        jac = ev.torque_jacobian(ev.gradients(x)[1])
        return np.vstack([-jac, jac]) / tau_lim.max()

    constraints = [
        {"type": "ineq", "fun": lambda x: b - a @ x, "jac": lambda x: -a},
        {"type": "ineq", "fun": torque_room, "jac": torque_room_jac},
    ]
    if problem.kinematics is not None:
        heights = _Heights(problem.kinematics)

        def floor_room(x: np.ndarray) -> np.ndarray:
            return (heights(ev.states(x)[0]) - FLOOR_CLEARANCE).reshape(-1)

        def floor_room_jac(x: np.ndarray) -> np.ndarray:
            q = ev.states(x)[0]
            dz = heights.jacobian(q, heights(q))  # (J, n, B)
            return ev.position_jacobian(dz)

        constraints.append({"type": "ineq", "fun": floor_room, "jac": floor_room_jac})
    with threadpool_limits(1):  # small matrices: threads only fight (and one thread sums in one order)
        result = minimize(
            lambda x: -scale * ev.values(x)[0], x0, jac=lambda x: -scale * ev.gradients(x)[0], method="SLSQP",
            constraints=constraints, options={"maxiter": max_iterations, "ftol": 1e-6},
        )  # fmt: skip
    x = np.asarray(result.x)
    return x, float(ev.values(x)[0]), ev.rows(ev.cache[x.tobytes()][0])


@dataclass(frozen=True)
class Optimised:
    paths: list[FourierPath]
    criterion: float  # of all the paths together, at the optimisation's instants
    seconds: float
    shrinks: int  # times a path's room was halved to clear contact


def optimise(problem: Problem, centres: list[np.ndarray], rng: np.random.Generator, contact: ContactCheck,
             iterations: int = 40) -> Optimised:  # fmt: skip
    """One path per centre, in turn, each optimised for the information of all so far (sequential
    D-optimal design: a later path fills what the earlier ones miss)."""
    start = time.perf_counter()
    paths, prior, value, shrinks = [], None, -math.inf, 0
    for centre in centres:
        path, value, rows, shrunk = _one_path(problem, np.clip(centre, problem.lower, problem.upper), rng, contact,
                                              iterations, prior)  # fmt: skip
        paths.append(path)
        prior = rows if prior is None else np.vstack([prior, rows])
        shrinks += shrunk
    return Optimised(paths, value, time.perf_counter() - start, shrinks)


def _one_path(problem: Problem, centre: np.ndarray, rng: np.random.Generator, contact: ContactCheck,
              iterations: int, prior: np.ndarray | None) -> tuple[FourierPath, float, np.ndarray, int]:  # fmt: skip
    """A path from a seeded start, re-optimised with its room halved while it touches anything."""
    nj, h = len(centre), problem.harmonics
    x0 = np.concatenate([centre, _initial_coefficients(problem, rng).reshape(-1)])
    hit: tuple[float, str] = (0.0, "")
    for shrink in range(_SHRINKS + 1):
        # a re-optimisation starts from the last path, halved: it needs fewer steps
        x, value, rows = solve(problem, x0, iterations if shrink == 0 else max(5, iterations // 2), prior)
        path = FourierPath(x[:nj].copy(), x[nj:].reshape(nj, 2, h).copy(), problem.period, problem.ramp,
                           problem.periods)  # fmt: skip
        t = np.arange(0.0, path.duration + 1e-12, _CHECK_DT)
        touching = contact.first(path.sample(t)[0])
        if touching is None:
            return path, value, rows, shrink
        hit = touching
        problem = replace(problem, lower=centre - 0.5 * (centre - problem.lower),
                          upper=centre + 0.5 * (problem.upper - centre))  # fmt: skip
        x0 = np.concatenate([centre, 0.5 * x[nj:]])
    raise ExcitationError(f"excitation-optimal: every optimised path touches {hit[1]} (at t = {hit[0]:.2f} s); "
                          "narrow the grid's ranges around a collision-free pose")  # fmt: skip


def _initial_coefficients(problem: Problem, rng: np.random.Generator) -> np.ndarray:
    """Random coefficients (falling with the harmonic), each joint's scaled to ``_START`` of the
    tightest of its speed, acceleration and position room (the random excitation's rule)."""
    nj, h = len(problem.lower), problem.harmonics
    k = np.arange(1, h + 1)
    ab = rng.standard_normal((nj, 2, h)) / k
    w0 = 2 * np.pi / problem.period
    speed = np.abs(ab).sum(axis=(1, 2))
    acc = (np.abs(ab) * w0 * k).sum(axis=(1, 2))
    room = 0.5 * (problem.upper - problem.lower)
    pos = (np.abs(ab) / (w0 * k)).sum(axis=(1, 2)) * 2
    scale = _START * np.min([problem.speed / speed, problem.acceleration / acc, room / pos], axis=0)
    return ab * scale[:, None, None]


class ContactCheck:
    """The arm's geometry as collision geometry, with a floor at z = 0 (MuJoCo leaves out parent-
    child pairs and bodies welded together)."""

    def __init__(self, xml: str) -> None:
        spec = mujoco.MjSpec.from_string(xml)
        for g in spec.geoms:
            g.contype, g.conaffinity, g.margin, g.gap = 1, 1, 0.0, 0.0
        spec.worldbody.add_geom(name="racer5_check_floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1],
                                contype=1, conaffinity=1)  # fmt: skip
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)

    def contacts(self, q: np.ndarray) -> list[str]:
        """The touching body pairs at one configuration, e.g. ``"link_4 and link_6"``."""
        m, d = self.model, self.data
        d.qpos[: len(q)] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        names = []
        for c in d.contact[: d.ncon]:
            a, b = (m.body(m.geom_bodyid[g]).name for g in (c.geom1, c.geom2))
            names.append(f"{'the floor' if a == 'world' else a} and {'the floor' if b == 'world' else b}")
        return names

    def first(self, q: np.ndarray, dt: float = _CHECK_DT) -> tuple[float, str] | None:
        """The first configuration of ``q`` (rows, ``dt`` apart) that touches anything, or None."""
        for i, row in enumerate(q):
            hit = self.contacts(row)
            if hit:
                return i * dt, hit[0]
        return None


def problem_for(xml: str, limits: JointLimits, box: tuple[np.ndarray, np.ndarray], speed_fraction: float,
                acceleration_fraction: float, excitation: Any) -> Problem:  # fmt: skip
    """The optimisation of a sweep: each joint within ``amplitude`` of its half-range beyond the
    ``box`` (the grid's lowest and highest angles: the random excitation's centres) and
    ``position_margin`` degrees inside its range, at the top level's speed, the acceleration
    fraction and ``torque_fraction`` of its torque limit, with the excitation's period."""
    margin = math.radians(excitation.position_margin)
    half = excitation.amplitude * 0.5 * (limits.position_upper - limits.position_lower)
    centre = 0.5 * (box[0] + box[1])
    lower = np.maximum(limits.position_lower + margin, box[0] - half)
    upper = np.minimum(limits.position_upper - margin, box[1] + half)
    names = joint_names_of(load_model(xml=xml))
    for j in range(len(centre)):
        if not lower[j] < centre[j] < upper[j]:
            raise ExcitationError(
                f"excitation.position_margin: {excitation.position_margin:g} deg inside the range of {names[j]} "
                f"leaves no room around its centre {math.degrees(centre[j]):g} deg"
            )
    period = (excitation.duration - 2 * excitation.ramp) / excitation.periods
    mj = load_model(xml=xml)
    return Problem(
        RigidBodyModel.from_mujoco(mj), lower, upper, _PAD * speed_fraction * limits.speed,
        _PAD * acceleration_fraction * limits.acceleration, _PAD * excitation.torque_fraction * limits.torque, period,
        excitation.ramp, excitation.periods, excitation.harmonics, excitation.samples, mj,
    )  # fmt: skip


def check_limits(path: FourierPath, rates: list[float], problem: Problem, limits: JointLimits, dt: float,
                 names: tuple[str, ...]) -> None:  # fmt: skip
    """Refuse, before anything is simulated, a path that leaves a limit at any sample of any level
    (one line naming the joint and the limit): positions in the ranges, speeds and accelerations
    within the level's, the rigid-body torque within ``torque_fraction`` of the limit."""
    top = max(rates)
    for rate in rates:
        n = round(path.duration / (rate * dt)) + 1
        q, qd, qdd = path.sample(rate * dt * np.arange(n))
        qd, qdd = rate * qd, rate**2 * qdd
        tau = problem.model.inverse(q, qd, qdd)
        scale = rate / top
        checks = (
            ("position", "rad", np.maximum(limits.position_lower - q, q - limits.position_upper).max(axis=0), 0.0),
            ("speed", "rad/s", np.abs(qd).max(axis=0), scale * problem.speed / _PAD),
            ("acceleration", "rad/s^2", np.abs(qdd).max(axis=0), scale**2 * problem.acceleration / _PAD),
            ("torque", "N m", np.abs(tau).max(axis=0), problem.torque / _PAD),
        )
        for what, units, reached, limit in checks:
            over = reached - limit * (1 + 1e-9) - 1e-12
            if np.any(over > 0):
                j = int(np.argmax(over))
                lim = np.broadcast_to(limit, reached.shape)[j]
                raise ExcitationError(
                    f"excitation-optimal: {names[j]} leaves its {what} limit ({lim:.4g} {units}; reaches "
                    f"{reached[j]:.4g} at rate {rate:.3g}): lower speed_levels, acceleration_fraction or the "
                    "excitation's amplitude"
                )
