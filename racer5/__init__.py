"""racer5: a simulated Comau Racer-5-0.80 as a laboratory for learning robot dynamics.

The public API, imported on first use (so that ``import racer5`` stays cheap)::

    from racer5 import run_sweep, load_config, read_log, TorquePredictor

and every command as a function (:mod:`racer5.api`): ``racer5.sweep``, ``racer5.train_model``,
``racer5.predict_log``, ``racer5.tune_model``, ``racer5.compare_models``, ``racer5.study``,
``racer5.import_logs``.

The layers are subpackages: ``racer5.sim`` (MuJoCo, physics, effects, sensors),
``racer5.acquisition`` (protocols, logs), ``racer5.models`` (the networks), ``racer5.learn``
(datasets, training, tuning, comparison).
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import Any

from racer5.lazy import export as _export

try:
    __version__ = version("racer5")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

_EXPORTS = {
    "UserError": "racer5.errors",
    "Simulator": "racer5.sim",
    "Reference": "racer5.sim",
    "EffectsConfig": "racer5.sim",
    "ControllerConfig": "racer5.sim",
    "RigidBodyModel": "racer5.sim",
    "SweepConfig": "racer5.acquisition",
    "load_config": "racer5.acquisition",
    "plan_sweep": "racer5.acquisition",
    "run_sweep": "racer5.acquisition",
    "read_log": "racer5.acquisition",
    "Log": "racer5.acquisition",
    "build_model": "racer5.models",
    "load_dataset": "racer5.learn",
    "train": "racer5.learn.train",  # the function (racer5.learn.train is also its module)
    "TrainConfig": "racer5.learn",
    "TorquePredictor": "racer5.learn",
    "sweep": "racer5.api",
    "sweep_config": "racer5.api",
    "train_model": "racer5.api",
    "predict_log": "racer5.api",
    "tune_model": "racer5.api",
    "compare_models": "racer5.api",
    "study": "racer5.api",
    "adapt": "racer5.api",
    "import_logs": "racer5.acquisition.importer",
    "ImportConfig": "racer5.acquisition.importer",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str) -> Any:
    return _export(__name__, _EXPORTS, name)
