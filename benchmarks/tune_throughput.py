"""Tuning throughput: trials per minute with 1 and 2 worker processes, and with 1 worker training
10 trials side by side (``--side-by-side 10``), measured in one run (single and cascade).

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
        rates: dict[str, float] = {}
        for arch in ("single", "cascade"):
            for name, workers, side in (("1 worker", 1, 1), ("2 workers", 2, 1), ("side by side", 1, TRIALS)):
                if arch == "cascade" and workers == 2:
                    continue
                config = TuneConfig(arch=arch, trials=TRIALS, workers=workers, pruner="none", side_by_side=side,
                                    base=TrainConfig(arch=arch, epochs=EPOCHS))  # fmt: skip
                result = run_tune([log], Path(tmp) / f"{arch}-{workers}-{side}", config)
                rates[f"{arch} {name}"] = TRIALS / (result.search_seconds / 60)
    report(
        "tune_throughput",
        {
            "trials": TRIALS,
            "epochs_per_trial": EPOCHS,
            **{f"trials_per_min {k}": v for k, v in rates.items()},
            "speedup_2_over_1": rates["single 2 workers"] / rates["single 1 worker"],
            "single_side_by_side_over_1": rates["single side by side"] / rates["single 1 worker"],
            "cascade_side_by_side_over_1": rates["cascade side by side"] / rates["cascade 1 worker"],
            "target_speedup": 1.7,
            "target_side_by_side": 4.0,
        },
    )


if __name__ == "__main__":
    main(*sys.argv[1:])
