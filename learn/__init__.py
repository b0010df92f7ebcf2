"""Learning joint torques from logs: datasets, training, checkpoints, comparison, tuning.

>>> from racer5.learn import load_dataset, train, TrainConfig, TorquePredictor

Names are imported on first use, so that ``import racer5.learn.errors`` (which the command line
needs for every command) does not pay for importing torch.
"""

from __future__ import annotations

from typing import Any

from racer5.lazy import export as _export

_EXPORTS = {
    "Dataset": "racer5.learn.data",
    "FeatureSpec": "racer5.learn.data",
    "load_dataset": "racer5.learn.data",
    "split": "racer5.learn.data",
    "LearnError": "racer5.learn.errors",
    "TorquePredictor": "racer5.learn.checkpoint",
    "save_checkpoint": "racer5.learn.checkpoint",
    "TrainConfig": "racer5.learn.train",
    "TrainResult": "racer5.learn.train",
    "train": "racer5.learn.train",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    return _export(__name__, _EXPORTS, name)
