"""Error metrics, pure functions of predictions and references (no training, no I/O).

The paper's MSE is in *standardised target units*: each torque divided by its training-set
standard deviation (``eval_scale``). The generalisation tables use nMSE: MSE over the variance
of the true (else measured) torque on the training rows, one scale for every test.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from racer5.learn.data import Dataset
    from racer5.learn.physics import TorqueModel

PARTS = ("inertial", "coriolis", "gravity", "friction")  # the truth's decomposition a physics model is held to

SPEED_BINS = (("rest", 0.0, 0.02), ("low", 0.02, 0.5), ("high", 0.5, math.inf))  # rad/s, max over joints


def scaled_mse(pred: np.ndarray, y: np.ndarray, scale: np.ndarray) -> float:
    return float(np.mean(((pred - y) / scale) ** 2))


def dataset_metrics(pred: np.ndarray, data: Dataset, rows: np.ndarray, eval_scale: np.ndarray) -> dict[str, Any]:
    """:func:`error_metrics` of predictions for ``rows`` of ``data`` (truth and delivered where known)."""
    pick = lambda a: None if a is None else a[rows]  # noqa: E731
    return error_metrics(pred, data.y[rows], pick(data.y_truth), eval_scale, data.speed[rows], data.target_names,
                         y_delivered=pick(data.y_delivered))  # fmt: skip


def error_metrics(
    pred: np.ndarray,
    y: np.ndarray,
    y_truth: np.ndarray | None,
    eval_scale: np.ndarray,
    speed: np.ndarray,
    names: Sequence[str],
    y_delivered: np.ndarray | None = None,
) -> dict[str, Any]:
    err = pred - y
    var = y.var(axis=0)
    m: dict[str, Any] = {
        "test_mse": scaled_mse(pred, y, eval_scale),
        "rmse_nm": dict(zip(names, map(float, np.sqrt((err**2).mean(axis=0))), strict=True)),
        "nmse": dict(zip(names, map(float, (err**2).mean(axis=0) / np.where(var > 0, var, 1)), strict=True)),
        "finite": bool(np.all(np.isfinite(pred))),
    }
    if y_truth is not None:
        et = pred - y_truth
        vt = y_truth.var(axis=0)
        m["test_mse_truth"] = scaled_mse(pred, y_truth, eval_scale)
        m["rmse_truth_nm"] = dict(zip(names, map(float, np.sqrt((et**2).mean(axis=0))), strict=True))
        m["nmse_truth"] = dict(zip(names, map(float, (et**2).mean(axis=0) / np.where(vt > 0, vt, 1)), strict=True))
        m["noise_rmse_nm"] = dict(zip(names, map(float, np.sqrt(((y - y_truth) ** 2).mean(axis=0))), strict=True))
        by_speed = {}
        for label, lo, hi in SPEED_BINS:
            sel = (speed >= lo) & (speed < hi)
            by_speed[label] = {
                "n": int(sel.sum()),
                "rmse_truth_nm": dict(
                    zip(
                        names,
                        map(
                            float,
                            np.sqrt((et[sel] ** 2).mean(axis=0)) if sel.any() else [math.nan] * len(names),
                        ),
                        strict=True,
                    )
                ),
            }
        m["by_speed"] = by_speed
    if y_delivered is not None:
        ed, vd = pred - y_delivered, y_delivered.var(axis=0)
        m["nmse_delivered"] = dict(zip(names, map(float, (ed**2).mean(axis=0) / np.where(vd > 0, vd, 1)), strict=True))
    return m


def nmse(pred: np.ndarray, data: Dataset, rows: np.ndarray, variance: np.ndarray) -> dict[str, Any]:
    """nMSE per target against each reference the data has, over a fixed ``variance``."""
    names = data.target_names
    refs = {"nmse": data.y, "nmse_truth": data.y_truth, "nmse_delivered": data.y_delivered}
    return {
        key: dict(zip(names, map(float, ((pred - ref[rows]) ** 2).mean(axis=0) / variance), strict=True))
        for key, ref in refs.items()
        if ref is not None
    }


def training_variance(data: Dataset, rows: np.ndarray) -> np.ndarray:
    """The variance of the true (else measured) torque over the training rows: the nMSE's scale."""
    ref = data.y_truth if data.y_truth is not None else data.y
    var = ref[rows].var(axis=0)
    return np.where(var > 0, var, 1.0)


def component_nmse(
    model: TorqueModel, data: Dataset, rows: np.ndarray, truth: dict[str, np.ndarray], variance: np.ndarray
) -> dict[str, float]:
    """Mean over joints of each recovered part's MSE against the true part, over the variance of
    the whole true torque (the tables' scale: the share of the torque a model puts in the wrong part)."""
    s = data.state[rows]
    parts = model.parts(s[:, 0], s[:, 1], s[:, 2])
    return {
        p: float(np.mean(((parts[p][:, data.target_joints] - truth[p]) ** 2).mean(axis=0) / variance)) for p in PARTS
    }
