"""Contact detection's speed: ``racer5 detect``'s detectors over a log, on one core, as a multiple of
real time (the log's robot time over the wall time).

Each detector's estimate over the whole log (the prediction, and for the momentum observer the
mass matrix of every sample and the filter), the thresholds and the alarms: what ``detect`` does
for the log it watches (calibration does the same over the clean log). Models: the nominal model
(the cheapest physics model), the oracle (its exact law: friction, the drive), and a trained
hybrid where a checkpoint is given. Target (issue 25): >= 100x real time on one core. Each is timed
by the wall clock and by the process's CPU time (the second is the one core's share where other
work loads the machine).

Run: ``python benchmarks/detect_throughput.py [LOG [MODEL_DIR]]`` (default: a demo sweep made in a
temporary directory, 7.8 min of robot time).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("NUMBA_NUM_THREADS", "1")  # one core: set before numba, torch and BLAS load
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
from _common import median_time, report

from racer5.learn.detect import load_detector, read_signals


def _watch(detector: Any, data: Any, thresholds: np.ndarray) -> np.ndarray:
    """What detect does over the log it watches: the estimate, then the alarms."""
    est = detector.estimate(data.q, data.qd, data.qdd, data.tau, data.episode, data.dt)
    return np.abs(est) > thresholds


def main() -> None:
    import torch

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        if len(sys.argv) > 1:
            log = Path(sys.argv[1])
        else:
            from racer5.acquisition.config import load_config
            from racer5.acquisition.runner import run_sweep

            log = Path(tmp) / "demo.h5"
            run_sweep(load_config(preset="demo"), log, workers=1, progress=False)
        data = read_signals(log)
        seconds = len(data.tau) * data.dt
        figures: dict[str, object] = {"log_robot_seconds": seconds}
        models: dict[str, str | Path] = {"nominal": "nominal", "oracle": "oracle"}
        if len(sys.argv) > 2:
            models["checkpoint"] = Path(sys.argv[2])
        for name, model in models.items():
            for kind in ("residual", "momentum"):
                detector = load_detector(model, log, kind)
                thresholds = np.full(len(data.joint_names), 1.0)
                watch = lambda d=detector, t=thresholds: _watch(d, data, t)  # noqa: E731
                wall = median_time(watch, repeat=3)
                cpu = median_time(watch, repeat=3, clock=time.process_time)
                figures[f"{name} {kind} x real time"] = seconds / wall
                figures[f"{name} {kind} x real time (CPU time)"] = seconds / cpu
        report("detect_throughput", figures)


if __name__ == "__main__":
    main()
