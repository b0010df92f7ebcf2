"""A payload nobody told the model about, found from a short log (``racer5 adapt``).

Rigid-body torques are linear in the payload's ten standard parameters (mass, first moments, inertia
about the flange), so what a model misses on a log with an unknown payload is, up to noise and the
model's own error, the payload's regressor times those parameters (:func:`racer5.sim.regressor.
body_columns` of the MJCF's ``payload`` body). ``adapt`` fits them, physically consistent, to the
residual of the model on the short log and writes the model with the payload added:

1. the residual ``r = tau_measured - model(q, qd, qdd)`` on the log's rows (at most
   :data:`ADAPT_ROWS`, evenly spaced; the model's own inputs: measured q, qd and filtered qdd);
2. only the rows where the model's drive passes the payload's torque unchanged (:func:`linear_rows`:
   its deadzone compensation follows the sign of the needed torque and ramps inside a band, so a
   row whose needed torque the payload moves through that band is left out; the model's own
   ``needed`` and ``drive`` where it has them, :func:`model_drive`), found again from the fit;
3. a weighted least-squares fit per joint (weights: one over each joint's residual spread after an
   unweighted fit, so a noisy joint does not outvote a quiet one);
4. the consistent fit from there: the payload's pseudo-inertia ``J = U U^T`` (log-Cholesky, as the
   consistent identification, :mod:`racer5.learn.identification`), so the mass is positive, the
   inertia positive definite and the triangle inequality holds, by construction, with scipy's
   ``least_squares``.

The mass and centre of mass come from the gravity and inertial torques every excitation exercises;
the payload's own rotational inertia only from the wrist's accelerations, so it is the least certain
part (the report gives each parameter's standard error from the fit's covariance).

The adapted model is the original checkpoint directory copied, with ``payload.json`` beside it (the
estimate and the arm's MJCF): :func:`with_payload_file` wraps any loaded model with it, so
``predict``, ``compare`` and ``--feedforward`` use the adapted model as they use the original.
A pure network has no rigid-body part to add a payload to and is refused; a hybrid's prior, a
physics checkpoint and a Lagrangian network with the arm's MJCF are adapted.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from racer5.learn.errors import LearnError
from racer5.learn.payloads import PAYLOAD_FILE, PAYLOAD_FORMAT, payload_columns, read_payload_file
from racer5.sim.payload import MAX_COM_M, MAX_PAYLOAD_KG, Payload, without_payload

PRIOR_RADIUS_M = 0.03  # the prior payload: the least squares' mass and centre of mass, a solid sphere of this radius
PRIOR_WEIGHT = 1e-4  # the entropic prior's weight per row against the whitened data (decides the inertia only)
MIN_GAIN = 0.2  # of the model's residual a payload must explain (less: the log shows no payload)
FLIP_MARGIN = 0.02  # of a joint's torque spread, added to either end of the payload's torque interval (linear_rows)
MASK_PASSES = 2  # the drive's linear rows found again from the payload fitted on the previous pass's rows
ADAPT_ROWS = 15000  # rows of the short log the fit uses (evenly spaced): 30 s at 500 Hz

TorqueFunction = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
Drive = Callable[[np.ndarray], np.ndarray]  # a model's drive: the motor torque for a needed torque, (N, T) -> (N, T)
ADAPT_SWEEP = "racer5 sweep --protocol excitation --robot-time-s 30"


@dataclass
class PayloadFit:
    payload: Payload
    standard_error: dict[str, list[float]]  # per estimated quantity (mass, com, inertia), 1 sigma
    residual_nmse: tuple[float, float]  # mean over joints of the residual's MSE / torque variance: before, after
    rows: int


def fit_payload(y: np.ndarray, residual: np.ndarray, needed: np.ndarray, variance: np.ndarray,
                drive: Drive | None = None) -> PayloadFit:  # fmt: skip
    """The payload's parameters from its regressor ``y`` (N, T, 10) and the model's residual (N, T);
    ``needed`` (N, T): the torque the model says the joints need before its drive (its prediction
    where it has no drive), ``drive``: the model's drive on such torques (None: a deadzone that
    follows the needed torque's sign), ``variance``: each joint's torque variance (to report the
    residual as an nMSE).

    Only rows where the drive is linear (unit slope) over everything the payload's torque can move
    the needed torque through are fitted (:func:`linear_rows`): elsewhere the drive's deadzone
    lift, which follows the sign of the needed torque and ramps inside its compensation band, jumps
    by up to twice its threshold, and no payload explains the jump (it biased the centre of mass)."""
    n = len(y)
    first = np.linalg.lstsq(y.reshape(-1, 10), residual.reshape(-1), rcond=None)[0]
    margin = FLIP_MARGIN * np.sqrt(variance)
    for _ in range(MASK_PASSES):  # the rows from the payload's torque as fitted on the rows before
        keep = linear_rows(needed, y @ first, margin, drive).astype(float)
        first = np.linalg.lstsq((y * keep[:, :, None]).reshape(-1, 10), (residual * keep).reshape(-1), rcond=None)[0]
    y, residual = y * keep[:, :, None], residual * keep
    used = np.maximum(keep.sum(axis=0), 1.0)
    spread = np.sqrt(((residual - y @ first) ** 2).sum(axis=0) / used)
    spread = np.maximum(spread, 1e-9 * (np.abs(residual).max() + 1e-12))
    a = (y / spread[None, :, None]).reshape(-1, 10)
    b = (residual / spread[None, :]).reshape(-1)
    if np.linalg.matrix_rank(a[:, :4], tol=1e-8 * np.linalg.norm(a[:, :4], 2)) < 4:
        raise LearnError("adapt: the log does not excite the payload's mass and centre of mass (record an "
                         f"excitation: {ADAPT_SWEEP})")  # fmt: skip
    weighted = np.linalg.lstsq(a, b, rcond=None)[0]
    if weighted[0] <= 0:
        raise LearnError(f"adapt: the log shows no payload (its least-squares mass is {weighted[0]:.3g} kg)")
    p = _consistent(a, b, weighted)
    reach = float(np.linalg.norm(p[1:4] / p[0]))
    if not (0 < p[0] <= MAX_PAYLOAD_KG and reach <= MAX_COM_M):
        raise LearnError(f"adapt: the fitted payload ({p[0]:.3g} kg, centre of mass {reach:.3g} m from the flange) "
                         f"is beyond the arm's {MAX_PAYLOAD_KG:g} kg or {MAX_COM_M:g} m: the log is not of this "
                         "model's arm with a payload")  # fmt: skip
    before = float(np.mean((residual**2).sum(axis=0) / used / variance))
    after = float(np.mean(((residual - y @ p) ** 2).sum(axis=0) / used / variance))
    if after > (1 - MIN_GAIN) * before:
        gain = 1 - after / before
        raise LearnError(f"adapt: the log shows no payload the model misses (a payload explains {gain:.0%} of its "
                         f"residual, under {MIN_GAIN:.0%})")  # fmt: skip
    return PayloadFit(Payload.from_parameters(p), _errors(a, a @ p - b, p), (before, after), n)


def _sign_deadzone(u: np.ndarray) -> np.ndarray:
    return u + np.sign(u)


def linear_rows(needed: np.ndarray, added: np.ndarray, margin: np.ndarray, drive: Drive | None = None) -> np.ndarray:
    """(N, T) bool: where ``drive`` has unit slope over the whole interval from ``needed`` to
    ``needed + added`` (a payload's torque), widened by ``margin`` (T,) at both ends, so the
    payload's torque reaches the motor unchanged. ``drive`` is increasing and piecewise linear (a
    deadzone's compensation: slope 1, steeper inside its band, a step at zero without one; slope 0
    where it saturates), so its rise over the interval equals the interval's length only there.
    None: a deadzone that follows the needed torque's sign (the rows whose interval holds no zero)."""
    drive = drive or _sign_deadzone
    lo, hi = needed + np.minimum(added, 0.0) - margin, needed + np.maximum(added, 0.0) + margin
    rise = np.asarray(drive(hi)) - np.asarray(drive(lo))
    return np.abs(rise - (hi - lo)) <= 1e-9 * (1.0 + np.abs(hi) + np.abs(lo))


def _consistent(a: np.ndarray, b: np.ndarray, weighted: np.ndarray) -> np.ndarray:
    """The physically consistent fit of ``a theta = b`` from the weighted least squares' ``weighted``:
    the pseudo-inertia U U^T about a prior (the least squares' mass at its centre of mass, a solid
    sphere of :data:`PRIOR_RADIUS_M`), under a weak entropic divergence from it."""
    from scipy.optimize import least_squares

    from racer5.learn.identification import standard_from_pseudo, start_factor

    m, c = float(weighted[0]), weighted[1:4] / weighted[0]
    sphere = 0.4 * m * PRIOR_RADIUS_M**2
    centre = (float(c[0]), float(c[1]), float(c[2]))
    prior = Payload(min(m, MAX_PAYLOAD_KG), centre, (sphere, sphere, sphere, 0.0, 0.0, 0.0))
    u0 = start_factor(prior.parameters())
    iu = np.triu_indices(4, 1)
    weight = np.sqrt(PRIOR_WEIGHT * len(b))
    # the data term ||a theta - b||^2 is ||r theta - q^T b||^2 plus a constant (a = q r): 10 rows, not N * nv
    qa, ra = np.linalg.qr(a)
    qb = qa.T @ b

    def theta(x: np.ndarray) -> np.ndarray:
        v = np.diag(np.exp(x[:4]))
        v[iu] = x[4:]
        u = u0 @ v
        return standard_from_pseudo(u @ u.T)

    def residuals(x: np.ndarray) -> np.ndarray:  # the data, then the entropic divergence from the prior
        diagonal = np.sqrt(np.maximum(np.exp(2 * x[:4]) - 2 * x[:4] - 1, 0.0))
        return np.concatenate([ra @ theta(x) - qb, weight * diagonal, weight * x[4:]])

    return theta(least_squares(residuals, np.zeros(10), method="trf", x_scale="jac").x)


def _errors(a: np.ndarray, res: np.ndarray, p: np.ndarray) -> dict[str, list[float]]:
    """1-sigma errors of mass, centre of mass and the inertia's diagonal, from the weighted fit's covariance."""
    dof = max(1, len(res) - 10)
    cov = np.linalg.pinv(a.T @ a) * float(res @ res) / dof
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    m = p[0]
    com = [float(np.hypot(sd[1 + k] / m, p[1 + k] * sd[0] / m**2)) for k in range(3)]
    return {"mass_kg": [float(sd[0])], "com_m": com, "inertia_origin": [float(v) for v in sd[4:]]}


def payload_json(payload: Payload, mjcf: str, fit: PayloadFit | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"format": PAYLOAD_FORMAT, "payload": payload.to_dict(), "mjcf": without_payload(mjcf)}
    if fit is not None:
        before, after = fit.residual_nmse
        out["fit"] = {"standard_error": fit.standard_error, "rows": fit.rows, "residual_nmse_before": before,
                      "residual_nmse_after": after}  # fmt: skip
    return out


def write_adapted(source: Path, out: Path, payload_text: str, force: bool) -> None:
    """``source``'s files and ``payload.json`` into ``out``, whole or not at all (a sibling temporary
    directory renamed into place); an earlier adapt's ``out`` is replaced only with ``force``."""
    import tempfile

    from racer5.acquisition.files import check_output

    check_output(out, [source], force=force, marker=PAYLOAD_FILE)
    if out.resolve().is_relative_to(source.resolve()):
        raise LearnError(f"adapt: {out} is inside the model {source}; choose an output outside it")
    if out.exists() and any(out.iterdir()) and not (out / PAYLOAD_FILE).exists():
        raise LearnError(f"adapt: {out} holds something else than an adapted model; choose another --out")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    except OSError as exc:
        raise LearnError(f"adapt: cannot write {out} ({_reason(exc)})") from None
    try:
        shutil.copytree(source, tmp, dirs_exist_ok=True)
        (tmp / PAYLOAD_FILE).write_text(payload_text)
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise LearnError(f"adapt: cannot write {out} ({_reason(exc)})") from None


def _reason(exc: OSError) -> str:
    """An OSError in words: copytree's ``shutil.Error`` carries a list of (source, target, why) for
    each file it failed on; the first one's why is the reason."""
    from racer5.acquisition.files import REASONS, describe

    if isinstance(exc, shutil.Error) and exc.args and isinstance(exc.args[0], list) and exc.args[0]:
        why = str(exc.args[0][0][-1])
        return next((r for e, r in REASONS.items() if why.startswith(f"[Errno {e}]")), why)
    return describe(exc)


def load_base(path: Path) -> tuple[Any, str, list[int], list[str]]:
    """A checkpoint a payload can be added to: the model, the arm's MJCF, the joints it predicts
    (0-based) and its joint names. A pure network is refused (it has no rigid-body part)."""
    from racer5.learn.checkpoint import TorquePredictor
    from racer5.learn.registry import is_physics_checkpoint

    if read_payload_file(path) is not None:
        raise LearnError(f"adapt: {path} is adapted already ({PAYLOAD_FILE}); adapt the model it was made from")
    if is_physics_checkpoint(path):
        from racer5.learn.physics import load_physics

        model, saved = load_physics(path)
        names = list(saved.get("joint_names") or [])
        return model, str(model.mjcf), list(range(len(names))), names
    from racer5.models.registry import BY_NAME as ARCHITECTURE_BY_NAME

    predictor = TorquePredictor.load(path)
    mjcf = predictor.mjcf
    if (predictor.prior is None and not ARCHITECTURE_BY_NAME[predictor.arch].physical) or mjcf is None:
        raise LearnError(f"adapt: {path} is a pure network ({predictor.arch}, no physics prior): it has no "
                         "rigid-body part a payload can be added to; train a hybrid (--prior identified) or "
                         "identify a model (racer5 identify)")  # fmt: skip
    names = list(predictor.payload.get("joint_names") or [])
    return predictor, str(mjcf), list(predictor._targets), names


def model_drive(
    base: Any, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, targets: list[int]
) -> tuple[np.ndarray | None, Drive | None]:
    """The torque ``base`` (a physics model, or a checkpoint through its prior) says the joints need
    before its drive, (N, T), and that drive on the ``targets`` columns, where it has one (``needed``
    and ``drive``: the consistent identification, the oracle); (None, None) where it has none."""
    physics = getattr(base, "prior", base)
    if not (hasattr(physics, "needed") and hasattr(physics, "drive")):
        return None, None
    full = np.asarray(physics.needed(q, qd, qdd), dtype=np.float64)

    def drive(u: np.ndarray) -> np.ndarray:  # the other joints' needed torques as they are (the drive is per joint)
        inputs = full.copy()
        inputs[:, targets] = u
        return np.asarray(physics.drive(inputs))[:, targets]

    return full[:, targets], drive


def adapt_model(model: str | Path, data: list[str], out: str | Path, force: bool = False) -> dict[str, Any]:
    """``racer5 adapt``: the payload's ten parameters fitted to ``model``'s residual on the short log(s)
    ``data`` (an excitation with the payload), the adapted model written to ``out``; returns the
    estimates (never the log's truth) and the fit's diagnostics."""
    from racer5.acquisition.files import check_output
    from racer5.learn.data import load_dataset

    source, out = Path(model), Path(out)
    check_output(out, [source, *data], force=force, marker=PAYLOAD_FILE)  # before minutes of work, not after
    if out.resolve().is_relative_to(source.resolve()):
        raise LearnError(f"adapt: {out} is inside the model {source}; choose an output outside it")
    base, mjcf, targets, names = load_base(source)
    log = load_dataset(data)
    if names and list(log.joint_names) != names:
        raise LearnError(f"adapt: the log's joints {list(log.joint_names)} are not the model's {names}")
    if "mjcf" not in log.attrs or without_payload(str(log.attrs["mjcf"])) != without_payload(mjcf):
        raise LearnError("adapt: the log is of another robot than the model's (its MJCF differs beyond the payload)")
    if log.attrs.get("protocol") not in ("excitation", "excitation-optimal"):
        raise LearnError(f"adapt: the log's protocol is {log.attrs.get('protocol')!r}; a payload is identified from "
                         f"an excitation ({ADAPT_SWEEP})")  # fmt: skip
    rows = np.unique(np.linspace(0, len(log) - 1, min(len(log), ADAPT_ROWS)).astype(int))
    s = log.joint_state(rows)
    q, qd, qdd = s[:, 0], s[:, 1], s[:, 2]
    tau = log.y[rows]
    if list(log.target_joints) != targets:
        raise LearnError(f"adapt: the log's torques {log.target_names} are not the ones the model predicts")
    predicted = np.asarray(base.predict(q, qd, qdd))
    y = payload_columns(mjcf, q, qd, qdd)[:, targets]
    needed, drive = model_drive(base, q, qd, qdd, targets)
    fit = fit_payload(y, tau - predicted, predicted if needed is None else needed, tau.var(axis=0), drive)
    write_adapted(source, out, json.dumps(payload_json(fit.payload, mjcf, fit), indent=2), force)
    p = fit.payload
    return {"out": str(out), "payload_mass_kg": p.mass_kg, "payload_com_m": list(p.com_m),
            "payload_inertia": list(p.inertia or ()), "standard_error": fit.standard_error, "rows": fit.rows,
            "residual_nmse_before": fit.residual_nmse[0], "residual_nmse_after": fit.residual_nmse[1]}  # fmt: skip
