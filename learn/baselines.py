"""Physics baselines: what models without learning get on the same test rows as the networks.

Evaluated on the *measured* states of the test split, like the networks:

* ``rigid-body-true``: the exact rigid-body dynamics of the log's own MJCF (the ``mjcf``
  attribute), no friction and no deadzone. Its error is what friction, the deadzone and the
  sensor estimates cost a model that has every inertial parameter right.
* ``rigid-body-nominal``: the controller's nominal model (masses and inertias scaled by the
  log's ``controller.nominal_mass_scale``, rotor inertias by ``nominal_armature_scale``),
  what an engineer would have from a CAD model.
* ``oracle``: the log's exact torque law, friction, deadzone compensation and saturation included:
  the floor that sensor noise and filter lag leave.
* ``identified``: least-squares identification on the training rows (base inertial parameters,
  per-joint Coulomb, viscous and offset; :mod:`racer5.learn.physics`).

An imported log has no oracle (its torque law is unknown) and physics models only with ``--mjcf``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from racer5.learn.data import Dataset
from racer5.learn.physics import (
    NominalModel,
    TorqueModel,
    has_oracle,
    identify_rows,
    nominal_from_log,
    oracle_from_log,
    torque_on,
)
from racer5.learn.train import dataset_metrics


def physics_baselines(
    data: Dataset, train_rows: np.ndarray, test: np.ndarray, eval_scale: np.ndarray, score_on: Dataset | None = None
) -> dict[str, dict[str, Any]]:
    """Metrics of each physics model on the test rows (same units as the networks), or on every
    row of ``score_on`` (another log; the identified model is still fitted on ``train_rows``)."""
    if "mjcf" not in data.attrs:
        return {}  # an imported log without --mjcf: no physics model (the report says so)
    models: dict[str, TorqueModel] = {"rigid-body-true": NominalModel(data.attrs["mjcf"], 1.0, 1.0)}
    if data.imported:  # the user's MJCF: what it says, and fitted to the data; the truth is unknown
        models = {"rigid-body-mjcf": models["rigid-body-true"]}
    else:
        models["rigid-body-nominal"] = nominal_from_log(data.attrs)
    if has_oracle(data):
        models["oracle"] = oracle_from_log(data.attrs)
    models["identified"] = identify_rows(data, train_rows)
    if score_on is not None:
        rows = np.arange(len(score_on))
        models.pop("oracle", None)  # the other log's own exact law, where it has one
        if has_oracle(score_on):
            models["oracle"] = oracle_from_log(score_on.attrs)
        return {n: dataset_metrics(torque_on(m, score_on), score_on, rows, eval_scale) for n, m in models.items()}
    return {name: dataset_metrics(torque_on(m, data, test), data, test, eval_scale) for name, m in models.items()}
