"""Learning joint torques from logs: datasets, training, checkpoints, comparison, tuning.

>>> from learn import load_dataset, train, TrainConfig, TorquePredictor

Names are imported on first use, so that ``import learn.errors`` (which the command line
needs for every command) does not pay for importing torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Dataset": "learn.data",
    "FeatureSpec": "learn.data",
    "load_dataset": "learn.data",
    "split": "learn.data",
    "LearnError": "learn.errors",
    "TorquePredictor": "learn.checkpoint",
    "save_checkpoint": "learn.checkpoint",
    "TrainConfig": "learn.train",
    "TrainResult": "learn.train",
    "train": "learn.train",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'learn' has no attribute {name!r}")
