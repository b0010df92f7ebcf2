"""Physically consistent identification: every link physical, every joint's friction and deadzone fitted.

The joint-torque regressor (:mod:`racer5.sim.regressor`) is exact and linear in each moving body's ten
standard parameters (mass m, first moment h = m c, inertia about the body origin) and each rotor
inertia. Least squares on it (``identified-ls``) fits the data but nothing keeps the parameters
physical, and every direction the data determine poorly takes whatever value explains the noise.
This fit keeps them physical by construction and pulls what the data leave open toward the CAD-like
start model (masses x0.9, rotor inertias x0.8: :data:`racer5.learn.physics.START_MASS_SCALE`).

**Parametrisation: log-Cholesky** (Rucker and Wensing 2022). A body's ten parameters are physical
(m > 0, positive-definite inertia, the triangle inequality) exactly when its pseudo-inertia
``J = [[Sigma, h], [h^T, m]]`` (``Sigma = tr(I)/2 1 - I``) is positive definite (Wensing, Kim and
Slotine 2017). Every such J is ``U U^T`` for one upper-triangular U with a positive diagonal; we
write ``U = U0 V`` (U0 the start body's factor, V upper triangular with diagonal ``exp(l_i)`` and
six free entries above it): ten unconstrained numbers per body, the start model at V = 1. This is
Rucker and Wensing's map (their ``alpha, d_i`` are our ``l_3, l_i - l_3``) taken relative to the
start, which also whitens the scales (kilograms and kg m^2 alike are O(1) in V). We chose it over
the LMI form because it needs no semidefinite solver: scipy's L-BFGS-B minimises a smooth function
of unconstrained numbers, with simple bounds only for the friction terms.

**Prior: the entropic (Bregman log-det) divergence** of Lee, Wensing and Park (2020) from the start
body, ``D(J, J0) = tr(J0^-1 J) - log det(J0^-1 J) - 4``, which in these coordinates is just
``sum V_ij^2 - 2 sum l_i - 4`` (zero at the start, convex, infinite as a body degenerates); a rotor
inertia ``a = a0 exp(rho)`` gets the scalar version ``a/a0 - log(a/a0) - 1``, at :data:`ROTOR_PRIOR` of a
body's weight (a rotor is one scalar any acceleration of its joint shows). Against the data term
(the mean over joints of the torque residual's MSE over that joint's torque variance) it weighs
:data:`PRIOR_WEIGHT` times the residual the unconstrained least squares leaves (exact data are
fitted exactly, a noisy or imperfect log leans on the prior as much as it is unexplained), falling as
1/time beyond :data:`PRIOR_SECONDS` of robot time (:func:`prior_weight`: the data's evidence grows
with the robot time, a prior's does not; time, not samples, as neighbouring samples at 2 ms carry
much the same motion). The
combinations no motion of the log excites stay at the start model, never at a value fitted to noise.

**Friction and deadzone, per joint** (the laws of :mod:`racer5.sim.effects`, fitted jointly):
asymmetric Coulomb levels, a Stribeck rise (its height per direction, its velocity), viscous friction and the smoothing
velocity of the sign; the drive's deadzone threshold and the band of its compensation ramp
(``command = needed + threshold * clip(needed / band, -1, 1)``: the motor current a log measures).
Coulomb friction follows the sign of the velocity, the deadzone's lift the sign of the needed
torque: where gravity or acceleration make them differ the fit can tell them apart (least squares
cannot: its sign(qd) term carries both).

**The fit** (:func:`fit`): given each joint's smoothing and Stribeck velocities and each row's
deadzone ramp, the torque is linear in the standard parameters and six coefficients per joint, so
the data reduce to Gram matrices (:class:`Problem`) and an evaluation of the objective and its
analytic gradient is O(P^2) in the unknowns, whatever the rows: no dynamics inside the optimiser.
Five rounds alternate a grid search of those nonlinear terms per joint (non-negative least squares
at each point, the rigid part held; the best point then polished within its grid cell, kept where
held-out rows agree: :func:`_polished`) with L-BFGS-B over everything else through the log-Cholesky
map; the first round has no deadzone, so later rounds take each row's ramp from a model's needed
torque, never from the measured torque (which would carry its noise into a regressor).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from racer5.sim.dynamics import RigidBodyModel
from racer5.sim.regressor import moving_bodies, regressor

# the entropic prior's weight against the data term (a mean nMSE), per unit of what the least squares leaves
# unexplained (the smoke sweep's 16 s; on held-out logs, docs/regression.md "The prior")
PRIOR_WEIGHT = 1.5
# ... for a log of up to PRIOR_SECONDS of robot time; a longer one's is PRIOR_WEIGHT x PRIOR_SECONDS / its time, as a
# Bayesian prior weighs against the data: fixed, while the evidence grows with the robot time (:func:`prior_weight`)
PRIOR_SECONDS = 16.0
# a rotor inertia's prior, relative to a body's: a rotor is one scalar on its joint's diagonal, which any motion that
# accelerates the joint sees; at the bodies' weight it stayed at the start model's 0.8x on every log (468 s of
# excitation included), while the combinations a grid leaves open are the bodies' (docs/regression.md, "The prior")
ROTOR_PRIOR = 0.01
FRICTION_RIDGE = 1e-5  # a friction or deadzone coefficient's pull toward zero (in units of the joint's torque spread)
FRICTION_KEYS = ("coulomb_positive", "coulomb_negative", "stribeck_positive", "stribeck_negative", "viscous",
                 "stribeck_velocity", "smoothing_velocity")  # fmt: skip
DEADZONE_KEYS = ("threshold", "compensation_band")
_IUPPER = np.triu_indices(4, 1)
# the standard parameters' inertia entries (xx, xy, xz, yy, yz, zz) from J = [[Sigma, h], [h^T, m]]
_PHI = np.zeros((10, 16))
_PHI[0, 15] = 1.0  # m = J33
for _k in range(3):
    _PHI[1 + _k, 4 * _k + 3] = 1.0  # h_k = J_k3
for _row, (_a, _b) in zip(range(4, 10), ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), strict=True):
    if _a == _b:  # I_aa = tr(Sigma) - Sigma_aa
        for _c in range(3):
            if _c != _a:
                _PHI[_row, 5 * _c] = 1.0
    else:  # I_ab = -Sigma_ab
        _PHI[_row, 4 * _a + _b] = -1.0


def prior_weight(seconds: float | None) -> float:
    """The prior's weight per unit of the least squares' residual for rows that stand for ``seconds``
    of robot time: :data:`PRIOR_WEIGHT` up to :data:`PRIOR_SECONDS`, falling as 1/time beyond (None:
    not known, the full weight). The data term is a mean over rows, so a prior that did not fall
    would count as much against 468 s of excitation as against 16 s of a grid: it held every rotor
    inertia and the bodies' inertial combinations near the start model on the long logs, whose
    held-out torque is better fitted with a tenth of that weight (docs/regression.md, "The prior")."""
    if seconds is None or not np.isfinite(seconds) or seconds <= PRIOR_SECONDS:
        return PRIOR_WEIGHT
    return PRIOR_WEIGHT * PRIOR_SECONDS / seconds


def pseudo_inertia(p: np.ndarray) -> np.ndarray:
    """A body's 4x4 pseudo-inertia from its ten standard parameters (m, h, I about the origin)."""
    i = np.array([[p[4], p[5], p[6]], [p[5], p[7], p[8]], [p[6], p[8], p[9]]])
    out = np.zeros((4, 4))
    out[:3, :3] = 0.5 * np.trace(i) * np.eye(3) - i
    out[:3, 3] = out[3, :3] = p[1:4]
    out[3, 3] = p[0]
    return out


def standard_from_pseudo(j: np.ndarray) -> np.ndarray:
    return _PHI @ j.reshape(16)


def is_physical(p: np.ndarray, tol: float = 0.0) -> bool:
    """Positive mass, positive-definite inertia, triangle inequality: J positive definite."""
    return bool(np.linalg.eigvalsh(pseudo_inertia(p)).min() > tol)


def upper_factor(j: np.ndarray) -> np.ndarray:
    """The upper-triangular U with a positive diagonal and U U^T = J (J positive definite)."""
    flip = np.eye(4)[::-1]
    return flip @ np.linalg.cholesky(flip @ j @ flip) @ flip


def start_factor(p: np.ndarray) -> np.ndarray:
    """U0 of a start body; a degenerate one (a massless link, a point mass) is made barely physical."""
    j = pseudo_inertia(p)
    scale = max(abs(p[0]), 1e-3)
    for eps in (0.0, 1e-9, 1e-6, 1e-3):
        try:
            return upper_factor(j + eps * scale * np.diag([1e-2, 1e-2, 1e-2, 1.0]))
        except np.linalg.LinAlgError:
            continue
    return upper_factor(np.diag([1e-5, 1e-5, 1e-5, 1.0]) * scale)


def _basis(qd: np.ndarray, vc: np.ndarray, vs: np.ndarray) -> tuple[np.ndarray, ...]:
    """The friction law's terms that multiply its linear coefficients (Coulomb +, -, Stribeck +, -)."""
    s = np.tanh(qd / vc)
    e = np.exp(-((qd / vs) ** 2))
    up, down = 0.5 * (1.0 + s) * s, 0.5 * (1.0 - s) * s
    return up, down, up * e, down * e


def friction_torque(law: dict[str, np.ndarray], qd: np.ndarray) -> np.ndarray:
    """The friction law of :meth:`racer5.sim.effects.Effects.friction` (asymmetric Coulomb, Stribeck,
    viscous, smoothed sign), its Stribeck rise per direction: ``stribeck_positive`` is the truth's
    ``(stribeck_ratio - 1) * coulomb_positive``."""
    up, down, up_e, down_e = _basis(qd, law["smoothing_velocity"], law["stribeck_velocity"])
    return (law["coulomb_positive"] * up + law["coulomb_negative"] * down + law["stribeck_positive"] * up_e
            + law["stribeck_negative"] * down_e + law["viscous"] * qd)  # fmt: skip


def deadzone_lift(dead: dict[str, np.ndarray], needed: np.ndarray) -> np.ndarray:
    """The drive's compensation lift for a needed torque (what the measured current adds)."""
    return dead["threshold"] * np.clip(needed / dead["compensation_band"], -1.0, 1.0)


_LINEAR = ("coulomb_positive", "coulomb_negative", "stribeck_positive", "stribeck_negative", "viscous", "threshold")
POLISH_HELD_OUT = (2, 7)  # of ten contiguous blocks of a fit's rows: where a polished friction term must also fit
POLISH_MOVING = 0.02  # rad/s: a joint is polished only where both parts of the rows hold 50 rows of it moving faster
POLISH_MARGIN = 1e-4  # ... and kept only where the held-out residual falls by more than this fraction
_VC_GRID = np.geomspace(0.005, 0.1, 6)  # rad/s: the smoothing velocity's candidates
_VS_GRID = np.geomspace(0.02, 0.3, 6)  # rad/s: the Stribeck velocity's
_BAND_GRID = np.geomspace(1e-3, 0.1, 6)  # the compensation band's, x the joint's torque spread (a wide band would scale
# every small torque: a gain, not a deadzone)


def _refine(f: Any, start: tuple[float, ...], grids: tuple[np.ndarray, ...]) -> np.ndarray:
    """The minimum of ``f`` (of positive values: velocities, a band) within the grid cell of its best
    point ``start`` (half a step each way, in their logarithms; Nelder-Mead). The grid alone leaves the
    friction law's velocities and the deadzone's band up to half a step off the truth (the Racer-5's
    0.05 and 0.15 rad/s between its 0.030, 0.055 and 0.101, 0.174), and that bias was most of what a
    consistent fit's feedforward missed on the shoulder and elbow. Free of the cell, a grid sweep's
    few constant speeds let a velocity wander along a flat valley (joint 2's Stribeck height 2.4 ->
    5.8 N m for 0.07% of the residual): the grid picks the cell, the polish the point in it, and
    :meth:`Problem.search` keeps the polish only where held-out rows agree."""
    from scipy.optimize import minimize

    step = np.log([g[1] / g[0] for g in grids])
    x0 = np.log(start)
    lo = np.maximum(x0 - 0.5 * step, np.log([g[0] for g in grids]))
    hi = np.minimum(x0 + 0.5 * step, np.log([g[-1] for g in grids]))
    simplex = np.vstack([x0] + [x0 + 0.5 * step[k] * np.eye(len(x0))[k] for k in range(len(x0))])
    options = {"initial_simplex": simplex, "xatol": 0.01, "fatol": 0.0, "maxfev": 40 * len(x0)}
    res = minimize(lambda x: f(np.exp(np.clip(x, lo, hi))), x0, method="Nelder-Mead", options=options)
    return np.exp(np.clip(res.x, lo, hi))


def _polished(f: Any, start: np.ndarray, grids: tuple[np.ndarray, ...], check: bool) -> np.ndarray:
    """The grid's best point ``start`` polished within its cell on the fitting rows (:func:`_refine`
    of ``f(v, "fit")``), kept where the held-out rows' residual (``f(v, "held")``) falls with it by
    more than :data:`POLISH_MARGIN`; else the grid point. No polish without rows to ``check`` on
    (fewer than 50 of the joint moving in either part: a grid's held-out blocks where it stands).
    The polish stays inside the grid's range (a velocity at the grid's end stays there)."""
    if not check:
        return start
    point = _refine(lambda v: f(v, "fit"), tuple(start), grids)
    return point if f(point, "held") < (1.0 - POLISH_MARGIN) * f(start, "held") else start


@dataclass
class Problem:
    """One fit's data, reduced once to Gram matrices.

    Given each joint's smoothing and Stribeck velocities and the deadzone's ramp (which rows are
    lifted, and how far), the torque is linear in the bodies' and rotors' standard parameters and in
    six coefficients per joint (Coulomb and Stribeck by direction, viscous, the deadzone threshold):
    the weighted squared residual is then ``z^T G z - 2 c^T z + const``, evaluated in O(P^2) whatever
    the number of rows. The rigid block of G is computed once; the friction columns are rebuilt when
    those nonlinear terms move (a few times per fit, :func:`fit`)."""

    y: np.ndarray  # (N * nv, P) rigid-body and rotor columns, rows (sample, joint) row-major
    b: np.ndarray  # (N, nv) measured torque minus what welded bodies (at the start) contribute
    qd: np.ndarray  # (N, nv)
    start: np.ndarray  # (P,) the start model's standard parameters (bodies, then rotors)
    n_bodies: int
    prior_weight: float = PRIOR_WEIGHT  # the prior's weight per unit of the least squares' residual
    joints: np.ndarray | None = None  # (nv,) bool: the joints whose torque is data (default all)

    def __post_init__(self) -> None:
        self.n, self.nv = self.b.shape
        self.p = self.y.shape[1]
        mask = np.ones(self.nv, dtype=bool) if self.joints is None else np.asarray(self.joints, dtype=bool)
        sd = np.where(mask, self.b.std(axis=0), 1.0)
        self.sigma = np.where(sd > 1e-9, sd, 1.0)  # N m: each joint's torque spread (the data term's unit)
        vd = self.qd.std(axis=0)
        self.vscale = np.where(vd > 1e-9, vd, 1.0)
        self.w = mask / (self.sigma**2 * self.n * max(int(mask.sum()), 1))  # per joint: sum of w r^2 = mean nMSE
        root = np.sqrt(self.w)
        yw = (self.y.reshape(self.n, self.nv, self.p) * root[None, :, None]).reshape(-1, self.p)
        self.gram_rigid = yw.T @ yw  # the data's information about the rigid parameters (nMSE units)
        self._yw = yw.reshape(self.n, self.nv, self.p)
        self._bw = self.b * root
        self.const = float(np.sum(self._bw**2))
        self.factors = np.array([start_factor(self.start[10 * k : 10 * k + 10]) for k in range(self.n_bodies)])
        self.arm0 = np.maximum(self.start[10 * self.n_bodies :], 1e-6)
        self.vc = np.full(self.nv, 0.02)
        self.vs = np.full(self.nv, 0.1)
        self.band = 0.05 * self.sigma
        self.scale_f = np.stack([self.sigma] * 4 + [self.sigma / self.vscale, self.sigma])  # (6, nv)
        self.ramp = np.zeros_like(self.b)  # set by the first search (fit's first step)
        self.lam = self.prior_weight  # the prior's weight in the objective: set by :meth:`weigh_prior`

    def weigh_prior(self) -> float:
        """Scale the prior to what the data leave unexplained: ``prior_weight`` x the residual mean nMSE
        of the unconstrained least squares in the current columns (the Gram form, no rows). A perfect
        law on exact data then fits exactly; on a real log the prior counts as much as its misfit."""
        z = np.linalg.lstsq(self.gram, self.c, rcond=1e-12)[0]
        residual = max(self.const - float(self.c @ z), 0.0)
        self.lam = self.prior_weight * residual
        return residual

    # -- the nonlinear terms, held fixed while the optimiser runs ---------------------------------
    def columns(self, j: int, ramp: np.ndarray | None = None) -> np.ndarray:
        """Joint ``j``'s six friction and deadzone columns (N, 6) at its current nonlinear terms."""
        qd = self.qd[:, j]
        up, down, up_e, down_e = _basis(qd, self.vc[j], self.vs[j])
        return np.stack([up, down, up_e, down_e, qd, self.ramp[:, j] if ramp is None else ramp], axis=1)

    def set_ramp(self, ramp: np.ndarray) -> None:
        """Each row's deadzone ramp (in [-1, 1]) and the Gram blocks that follow."""
        self.ramp = ramp
        self.gram = np.zeros((self.p + 6 * self.nv,) * 2)
        self.c = np.zeros(self.p + 6 * self.nv)
        self.gram[: self.p, : self.p] = self.gram_rigid
        self.c[: self.p] = self._yw.reshape(-1, self.p).T @ self._bw.reshape(-1)
        root = np.sqrt(self.w)
        for j in range(self.nv):
            f = self.columns(j) * root[j]
            k = slice(self.p + 6 * j, self.p + 6 * j + 6)
            self.gram[: self.p, k] = self._yw[:, j, :].T @ f
            self.gram[k, : self.p] = self.gram[: self.p, k].T
            self.gram[k, k] = f.T @ f
            self.c[k] = f.T @ self._bw[:, j]

    def search(self, x: np.ndarray, deadzone: bool = True) -> None:
        """Per joint, the smoothing and Stribeck velocities and the band that fit best with the rigid
        part held at ``x`` (a grid, each point's six coefficients by non-negative least squares),
        and each row's deadzone ramp at the torque the model at ``x`` needs (none: no deadzone yet)."""
        from scipy.optimize import nnls

        theta, law, _ = self.unpack(x)
        rigid = (self.y @ theta).reshape(self.n, self.nv)
        needed = rigid + friction_torque(law, self.qd)
        target = self.b - rigid
        ramp = np.zeros_like(self.b)
        held = np.isin(np.arange(self.n) * 10 // max(self.n, 1), POLISH_HELD_OUT)  # blocks of rows: a polish's check
        if held.sum() < 50 or (~held).sum() < 50:
            held[:] = False  # too few rows to hold any out: no polish

        def residual(cols: np.ndarray, t: np.ndarray, part: str) -> float:
            """The non-negative least squares' residual on every row (``all``) or on the fitting rows
            (``fit``), or the held-out rows' residual of the fitting rows' coefficients (``held``)."""
            if part == "all":
                return float(nnls(cols, t)[1])
            coef, fitted = nnls(cols[~held], t[~held])
            return float(fitted) if part == "fit" else float(np.linalg.norm(cols[held] @ coef - t[held]))

        for j in map(int, np.flatnonzero(self.w > 0)):
            if deadzone:
                ramp[:, j] = np.clip(needed[:, j] / self.band[j], -1.0, 1.0)
            moving = np.abs(self.qd[:, j]) > POLISH_MOVING
            check = bool(held.any() and (moving & held).sum() >= 50 and (moving & ~held).sum() >= 50)

            def velocities(v: np.ndarray, part: str = "all", j: int = j) -> float:  # the residual at (vc, vs)
                self.vc[j], self.vs[j] = v
                return residual(self.columns(j, ramp[:, j]), target[:, j], part)

            grid = min((velocities(np.array([vc, vs])), vc, vs) for vc in _VC_GRID for vs in _VS_GRID)
            self.vc[j], self.vs[j] = _polished(velocities, np.array(grid[1:]), (_VC_GRID, _VS_GRID), check)
            if not deadzone:
                continue
            cols = self.columns(j, ramp[:, j])

            def lift(v: np.ndarray, part: str = "all", j: int = j, cols: np.ndarray = cols) -> float:
                cols[:, 5] = np.clip(needed[:, j] / v[0], -1.0, 1.0)  # the residual at the band
                return residual(cols, target[:, j], part)

            bands = _BAND_GRID * self.sigma[j]
            start = min((lift(np.array([band])), band) for band in bands)[1]
            self.band[j] = _polished(lift, np.array([start]), (bands,), check)[0]
            ramp[:, j] = np.clip(needed[:, j] / self.band[j], -1.0, 1.0)
        self.set_ramp(ramp)

    # -- the optimiser's variables: log-Cholesky per body, log rotor inertias, scaled coefficients --
    def x0(self) -> np.ndarray:
        return np.zeros(10 * self.n_bodies + self.nv + 6 * self.nv)

    def bounds(self) -> list[tuple[float | None, float | None]]:
        rigid: list[tuple[float | None, float | None]] = [(-12.0, 6.0)] * 4 + [(None, None)] * 6
        return rigid * self.n_bodies + [(-20.0, 5.0)] * self.nv + [(0.0, None)] * (6 * self.nv)

    def _v(self, x: np.ndarray) -> np.ndarray:
        """(bodies, 4, 4) the log-Cholesky factors V of ``x`` (U = U0 V)."""
        p = x[: 10 * self.n_bodies].reshape(self.n_bodies, 10)
        v = np.zeros((self.n_bodies, 4, 4))
        v[:, np.arange(4), np.arange(4)] = np.exp(p[:, :4])
        v[:, _IUPPER[0], _IUPPER[1]] = p[:, 4:]
        return v

    def _z(self, x: np.ndarray) -> np.ndarray:
        """The linear unknowns (standard parameters, then per joint the six coefficients) of ``x``."""
        z = np.empty(self.p + 6 * self.nv)
        u = self.factors @ self._v(x)
        nb = 10 * self.n_bodies
        z[:nb] = ((u @ u.transpose(0, 2, 1)).reshape(self.n_bodies, 16) @ _PHI.T).reshape(-1)
        z[nb : self.p] = self.arm0 * np.exp(x[nb : self.p])
        z[self.p :] = (x[self.p :].reshape(6, self.nv) * self.scale_f).T.reshape(-1)
        return z

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Standard parameters (bodies, rotors), the friction law and the deadzone of ``x``."""
        z = self._z(x)
        f = z[self.p :].reshape(self.nv, 6).T
        law = dict(zip(_LINEAR[:5], f[:5], strict=True))
        law["stribeck_velocity"], law["smoothing_velocity"] = self.vs.copy(), self.vc.copy()
        return z[: self.p], law, {"threshold": f[5], "compensation_band": self.band.copy()}

    def objective(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """The mean nMSE of the torque (at the held nonlinear terms) plus the priors, and its gradient."""
        z = self._z(x)
        gz = self.gram @ z
        value = float(z @ gz - 2.0 * self.c @ z + self.const)
        dz = 2.0 * (gz - self.c)
        grad = np.zeros_like(x)
        value += self._rigid_gradient(x, dz, grad)
        fx = x[self.p :]
        grad[self.p :] = (dz[self.p :].reshape(self.nv, 6).T * self.scale_f).reshape(-1)
        # a weak pull of the friction coefficients toward zero: a term the data never see stays off
        value += FRICTION_RIDGE * float(fx @ fx)
        grad[self.p :] += 2.0 * FRICTION_RIDGE * fx
        return value, grad

    def _rigid_gradient(self, x: np.ndarray, gtheta: np.ndarray, grad: np.ndarray) -> float:
        """Chain dL/dtheta to the log-Cholesky variables, add the entropic prior; returns the prior."""
        lam, nb = self.lam, 10 * self.n_bodies
        v, u0 = self._v(x), self.factors
        gj = (gtheta[:nb].reshape(self.n_bodies, 10) @ _PHI).reshape(self.n_bodies, 4, 4)
        gv = u0.transpose(0, 2, 1) @ ((gj + gj.transpose(0, 2, 1)) @ (u0 @ v))
        diag = np.exp(x[:nb].reshape(self.n_bodies, 10)[:, :4])
        g = grad[:nb].reshape(self.n_bodies, 10)
        g[:, :4] = gv[:, np.arange(4), np.arange(4)] * diag + lam * (2.0 * diag**2 - 2.0)
        g[:, 4:] = gv[:, _IUPPER[0], _IUPPER[1]] + lam * 2.0 * v[:, _IUPPER[0], _IUPPER[1]]
        prior = float(np.sum(v * v) - 2.0 * np.sum(np.log(diag)) - 4.0 * self.n_bodies)
        rho = x[nb : self.p]
        lr = lam * ROTOR_PRIOR
        grad[nb : self.p] = gtheta[nb : self.p] * self.arm0 * np.exp(rho) + lr * (np.exp(rho) - 1.0)
        return lam * prior + lr * float(np.sum(np.exp(rho) - rho - 1.0))

    def residual_nmse(self, x: np.ndarray) -> float:
        """The data term evaluated row by row (the exact deadzone ramp, not the held one)."""
        theta, law, dead = self.unpack(x)
        needed = (self.y @ theta).reshape(self.n, self.nv) + friction_torque(law, self.qd)
        r = needed + deadzone_lift(dead, needed) - self.b
        return float(np.sum(self.w * np.sum(r * r, axis=0)))


def fit(problem: Problem, rounds: int = 5, max_iter: int = 3000) -> dict[str, Any]:
    """Alternate: the nonlinear terms per joint (:meth:`Problem.search`), then every linear unknown
    through the log-Cholesky map (L-BFGS-B on the Gram form, warm-started); ``rounds`` times."""
    from scipy.optimize import minimize
    from threadpoolctl import threadpool_limits

    x, iterations, residual = problem.x0(), 0, float("nan")
    bounds = problem.bounds()
    options = {"maxiter": max_iter, "maxfun": 2 * max_iter, "ftol": 1e-14, "gtol": 1e-11}
    with threadpool_limits(1):  # matrices of 100 x 100: threads only fight (12x slower on 2 busy cores)
        for k in range(rounds):
            problem.search(x, deadzone=k > 0)  # the first round without: a model's sign pattern to start from
            if k <= 1:  # the prior weighed once the columns are all there (round 1: the deadzone's too)
                residual = problem.weigh_prior()
            res = minimize(problem.objective, x, jac=True, method="L-BFGS-B", bounds=bounds, options=options)
            x, iterations = res.x, iterations + int(res.nit)
    theta, law, dead = problem.unpack(x)
    return {"theta": theta, "friction": law, "deadzone": dead, "iterations": iterations,
            "objective": float(res.fun), "data_nmse": problem.residual_nmse(x), "converged": bool(res.success),
            "message": str(res.message), "least_squares_nmse": residual, "prior_weight": problem.lam}  # fmt: skip


# -- what a log determines ----------------------------------------------------------------------
_NAMES = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")
IDENTIFIED_TOL = 1e-3  # a combination is identified where a 100% change moves the torque by 0.1% of its spread


def parameter_names(model: RigidBodyModel) -> list[str]:
    """The bodies' and rotors' standard parameters by name (``link2.mx``: m c_x of joint 2's link)."""
    names = [f"link{model.dof[b] + 1}.{n}" for b in moving_bodies(model) for n in _NAMES]
    return names + [f"rotor{j + 1}" for j in range(model.nv)]


def parameter_scale(theta0: np.ndarray, nv: int) -> np.ndarray:
    """Each standard parameter's natural magnitude at the start model (mass, mass x length, mass x
    length^2 per body; the rotor inertia): the unit in which identifiability is judged."""
    out = []
    for k in range(len(theta0[:-nv]) // 10):
        p = theta0[10 * k : 10 * k + 10]
        m = max(abs(p[0]), 1e-3)
        length = max(np.sqrt(max(0.5 * (p[4] + p[7] + p[9]), 0.0) / m), 0.05)
        out += [m, *([m * length] * 3), *([m * length**2] * 6)]
    return np.array([*out, *np.maximum(np.abs(theta0[-nv:]), 1e-4)])


def structural_regressor(model: RigidBodyModel, n: int = 300, seed: int = 0) -> np.ndarray:
    """The regressor on random states (every joint moving, any configuration): what any motion
    could determine, the base parameters' span."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (n, model.nv))
    return regressor(model, q, rng.normal(0.0, 1.0, q.shape), rng.normal(0.0, 3.0, q.shape))


def _combination(u: np.ndarray, names: list[str]) -> str:
    u = u / np.abs(u).max()
    top = [k for k in np.argsort(-np.abs(u)) if abs(u[k]) >= 0.1][:4]
    return " ".join(f"{'-' if u[k] < 0 else '+'}{abs(u[k]):.2g} {names[k]}" for k in top).lstrip("+")


def identifiability(y: np.ndarray, y_structural: np.ndarray, scale: np.ndarray, names: list[str]) -> dict[str, Any]:
    """Which base combinations the rows ``y`` (regressor rows, joints stacked) determine: ``rank``
    (combinations identified), ``structural_rank`` (the base parameters: what any motion could),
    ``unidentified`` (the ones the rows leave to the prior, each as its leading parameters, in
    units of their start magnitudes)."""
    ys = y_structural * scale
    _, sv, vt = np.linalg.svd(ys, full_matrices=False)
    r_s = int(np.sum(sv > 1e-9 * sv[0]))
    basis = vt[:r_s]
    yl = y * scale
    spread = np.sqrt(np.mean(yl**2, axis=0)).max()  # a row's typical torque scale
    w, v = np.linalg.eigh(yl.T @ yl / len(yl))
    seen = v[:, np.sqrt(np.maximum(w, 0.0)) >= IDENTIFIED_TOL * max(spread, 1e-12)]
    rest = basis - (basis @ seen) @ seen.T
    _, sr, vr = np.linalg.svd(rest, full_matrices=False)
    missing = vr[sr > 0.5]
    return {"rank": r_s - len(missing), "structural_rank": r_s,
            "unidentified": [_combination(u * scale, names) for u in missing]}  # fmt: skip


def base_parameters(y_structural: np.ndarray, scale: np.ndarray, names: list[str]) -> tuple[list[str], np.ndarray]:
    """A base parameter set (Gautier's, by QR with column pivoting on the scaled regressor): names
    and the (r, P) matrix that maps standard parameters to them (each base parameter is one
    standard parameter plus the combination of dependent ones that moves with it)."""
    from scipy.linalg import qr

    _, r, piv = qr(y_structural * scale, mode="economic", pivoting=True)
    rank = int(np.sum(np.abs(np.diag(r)) > 1e-9 * abs(r[0, 0])))
    k = np.linalg.solve(r[:rank, :rank], r[:rank, rank:])
    m = np.zeros((rank, len(scale)))
    m[np.arange(rank), piv[:rank]] = 1.0
    m[:, piv[rank:]] = (scale[piv[:rank]][:, None] * k) / scale[piv[rank:]][None, :]
    labels = []
    for i in range(rank):
        extra = [
            j
            for j in np.argsort(-np.abs(m[i] * scale))
            if j != piv[i] and abs(m[i, j] * scale[j]) > 1e-6 * scale[piv[i]]
        ]
        labels.append(names[piv[i]] + (f" + {len(extra)} more" if extra else ""))
    return labels, m
