"""Tuning throughput: trials per minute with 1 and 2 worker processes, and with 1 worker training
10 trials side by side (``--side-by-side 10``), measured in one run (single and cascade).

Demo log (made in a temporary directory unless given), single NN, the paper's search space,
pruning off so every trial does the same work, 10 trials of 10 epochs (the paper's search), journal storage.
Timed: the search alone (worker start-up and data loading included, the final retrain not).
Targets: 2 workers >= 1.7 x one (issue 5), side by side >= 4 x one at a time (issue 13). Every
variant runs once per round, ``REPEAT`` rounds (default 3): medians, ranges, and each ratio's
median and range over the rounds. Run: ``python benchmarks/tune_throughput.py [LOG [REPEAT]]``.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
from pathlib import Path

from _common import report

from racer5.acquisition.config import load_config
from racer5.acquisition.runner import run_sweep
from racer5.learn.train import TrainConfig
from racer5.learn.tune import TuneConfig, run_tune

TRIALS, EPOCHS = 10, 10  # the paper's search


RUNS = (("1 worker", 1, 1), ("2 workers", 2, 1), ("side by side", 1, TRIALS))


def main(log: str | None = None, repeat: str = "3") -> None:
    import torch

    torch.set_num_threads(1)  # one core per worker in every run
    with tempfile.TemporaryDirectory() as tmp:
        if log is None:
            log = str(Path(tmp) / "demo.h5")
            run_sweep(load_config(preset="demo"), log, workers=2, progress=False)
        rates: dict[str, list[float]] = {}
        for r in range(int(repeat)):  # interleaved: every variant once per round
            for arch in ("single", "cascade"):
                for name, workers, side in RUNS:
                    if arch == "cascade" and workers == 2:
                        continue
                    config = TuneConfig(arch=arch, trials=TRIALS, workers=workers, pruner="none", side_by_side=side,
                                        base=TrainConfig(arch=arch, epochs=EPOCHS))  # fmt: skip
                    result = run_tune([log], Path(tmp) / f"{arch}-{workers}-{side}-{r}", config)
                    rates.setdefault(f"{arch} {name}", []).append(TRIALS / (result.search_seconds / 60))
    med = {k: statistics.median(v) for k, v in rates.items()}
    ratios = {
        "speedup_2_over_1": [a / b for a, b in zip(rates["single 2 workers"], rates["single 1 worker"], strict=True)],
        "single_side_by_side_over_1": [
            a / b for a, b in zip(rates["single side by side"], rates["single 1 worker"], strict=True)
        ],
        "cascade_side_by_side_over_1": [
            a / b for a, b in zip(rates["cascade side by side"], rates["cascade 1 worker"], strict=True)
        ],
    }
    report(
        "tune_throughput",
        {
            "trials": TRIALS,
            "epochs_per_trial": EPOCHS,
            "repeats": int(repeat),
            **{f"trials_per_min {k}": v for k, v in med.items()},
            **{f"trials_per_min {k} range": f"{min(v):.1f}-{max(v):.1f}" for k, v in rates.items()},
            **{k: statistics.median(v) for k, v in ratios.items()},
            **{f"{k} range": f"{min(v):.2f}-{max(v):.2f}" for k, v in ratios.items()},
            "target_speedup": 1.7,
            "target_side_by_side": 4.0,
        },
    )


if __name__ == "__main__":
    main(*sys.argv[1:])
