"""Tuning throughput: trials per minute with 1 and 2 worker processes, measured in one run.

Demo log (made in a temporary directory unless given), single NN, the paper's search space,
pruning off so every trial does the same work, 10 trials of 10 epochs (the paper's search), journal storage.
Timed: the search alone (worker start-up and data loading included, the final retrain not).
Target (issue 5): 2 workers >= 1.7 x one. Run: ``python benchmarks/tune_throughput.py [LOG]``.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from _common import report

from racer5.acquisition.config import load_config
from racer5.acquisition.runner import run_sweep
from racer5.learn.train import TrainConfig
from racer5.learn.tune import TuneConfig, run_tune

TRIALS, EPOCHS = 10, 10  # the paper's search


def main(log: str | None = None) -> None:
    import torch

    torch.set_num_threads(1)  # one core per worker in both runs
    with tempfile.TemporaryDirectory() as tmp:
        if log is None:
            log = str(Path(tmp) / "demo.h5")
            run_sweep(load_config(preset="demo"), log, workers=2, progress=False)
        rates = {}
        for workers in (1, 2):
            config = TuneConfig(trials=TRIALS, workers=workers, pruner="none", base=TrainConfig(epochs=EPOCHS))
            result = run_tune([log], Path(tmp) / f"w{workers}", config)
            rates[workers] = TRIALS / (result.search_seconds / 60)
    report(
        "tune_throughput",
        {
            "trials": TRIALS,
            "epochs_per_trial": EPOCHS,
            "trials_per_min_1_worker": rates[1],
            "trials_per_min_2_workers": rates[2],
            "speedup_2_over_1": rates[2] / rates[1],
            "target_speedup": 1.7,
        },
    )


if __name__ == "__main__":
    main(*sys.argv[1:])
