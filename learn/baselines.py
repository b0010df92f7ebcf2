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
from racer5.learn.physics import TorqueModel, has_oracle, physics_model, torque_on
from racer5.learn.registry import PHYSICS_TABLE
from racer5.learn.train import dataset_metrics


def baseline_models(data: Dataset, train_rows: np.ndarray) -> dict[str, TorqueModel]:
    """Compare's physics baselines of a dataset, by row name (:data:`racer5.learn.registry.PHYSICS_TABLE`):
    none without a kinematic model, no oracle where the torque law is unknown (an imported log)."""
    if "mjcf" not in data.attrs:
        return {}  # an imported log without --mjcf: no physics model (the report says so)
    models: dict[str, TorqueModel] = {}
    for entry in PHYSICS_TABLE:
        row = entry.imported_baseline if data.imported else entry.baseline
        if row is None or (entry.simulated_only and not has_oracle(data)):
            continue
        models[row] = physics_model(entry.name, data, train_rows)
    return models


def physics_baselines(
    data: Dataset, train_rows: np.ndarray, test: np.ndarray, eval_scale: np.ndarray, score_on: Dataset | None = None
) -> dict[str, dict[str, Any]]:
    """Metrics of each physics model on the test rows (same units as the networks), or on every
    row of ``score_on`` (another log; the identified model is still fitted on ``train_rows``)."""
    models = baseline_models(data, train_rows)
    if score_on is not None and models:
        rows = np.arange(len(score_on))
        models.pop("oracle", None)  # the other log's own exact law, where it has one
        if has_oracle(score_on):
            models["oracle"] = physics_model("oracle", score_on)
        return {n: dataset_metrics(torque_on(m, score_on), score_on, rows, eval_scale) for n, m in models.items()}
    return {name: dataset_metrics(torque_on(m, data, test), data, test, eval_scale) for name, m in models.items()}
