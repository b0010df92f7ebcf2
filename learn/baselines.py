"""Physics baselines: what a rigid-body model without learning gets on the same test rows.

Two models, evaluated on the measured states of the test split like the networks:

* ``rigid-body-true``: the exact rigid-body dynamics of the log's own MJCF (the ``mjcf``
  attribute), no friction and no deadzone. Its error is what friction, the deadzone and the
  sensor estimates cost a model that has every inertial parameter right.
* ``rigid-body-nominal``: the controller's nominal model (masses and inertias scaled by the
  log's ``controller.nominal_mass_scale``, rotor inertias by ``nominal_armature_scale``),
  what an engineer would have from a CAD model.

Joint 1's angle is set to 0: the base axis is vertical, so no torque depends on it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from racer5.learn.data import Dataset, read_logs
from racer5.learn.train import error_metrics
from racer5.sim.dynamics import RigidBodyModel
from racer5.sim.robot import load_model


def rigid_body_baselines(
    data_paths: Sequence[str], data: Dataset, test: np.ndarray, eval_scale: np.ndarray
) -> dict[str, dict[str, Any]]:
    """Metrics of the true and nominal rigid-body models on the test rows (same units as the nets)."""
    logs = read_logs(data_paths, channels=["q", "qd", "qdd"])
    state = [np.concatenate([log[c] for log in logs])[test] for c in ("q", "qd", "qdd")]
    state[0] = state[0].copy()
    state[0][:, 0] = 0.0
    model = RigidBodyModel.from_mujoco(load_model(xml=logs[0].attrs["mjcf"]))
    controller = logs[0].config.get("controller", {})
    nominal = model.scaled(controller.get("nominal_mass_scale", 1.0), controller.get("nominal_armature_scale", 1.0))
    joints = [int(n[-1]) - 1 for n in data.target_names]
    y_truth = None if data.y_truth is None else data.y_truth[test]
    out = {}
    for name, rb in (("rigid-body-true", model), ("rigid-body-nominal", nominal)):
        pred = rb.inverse(*state)[:, joints]
        out[name] = error_metrics(pred, data.y[test], y_truth, eval_scale, data.speed[test], data.target_names)
    return out
