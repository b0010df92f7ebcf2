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

Joint 1's angle is set to 0: the base axis is vertical, so no torque depends on it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from racer5.learn.data import Dataset
from racer5.learn.physics import NominalModel, TorqueModel, identify, nominal_from_log, oracle_from_log
from racer5.learn.train import dataset_metrics


def physics_baselines(
    data: Dataset, train_rows: np.ndarray, test: np.ndarray, eval_scale: np.ndarray
) -> dict[str, dict[str, Any]]:
    """Metrics of each physics model on the test rows (same units as the networks)."""
    if "mjcf" not in data.attrs:
        return {}
    nominal = nominal_from_log(data.attrs)
    models: dict[str, TorqueModel] = {
        "rigid-body-true": NominalModel(data.attrs["mjcf"], 1.0, 1.0),
        "rigid-body-nominal": nominal,
        "oracle": oracle_from_log(data.attrs),
    }
    s = data.state[train_rows]
    tau = np.zeros((len(train_rows), 6))
    tau[:, data.target_joints] = data.y[train_rows]
    models["identified"] = identify(data.attrs["mjcf"], s[:, 0], s[:, 1], s[:, 2], tau)
    out = {}
    state = data.state[test]
    for name, model in models.items():
        pred = model.predict(state[:, 0], state[:, 1], state[:, 2])[:, data.target_joints]
        out[name] = dataset_metrics(pred, data, test, eval_scale)
    return out
