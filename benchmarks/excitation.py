"""The optimised excitation (``--protocol excitation-optimal``): what optimising the Racer-5's
excitation costs on the demo preset, and the criterion reached beside the random excitation's and
the grid's, on one scale (the log-det of the unit-norm-column base regressor's information matrix,
every 10th sample of each plan's reference; docs/protocol.md).

The timing is of the whole plan (the optimisation of every path, the contact checks, the exact
limit check), in one process with the BLAS on one thread (as ``racer5 sweep`` makes it). Target
(issue 23): at most 60 s on 2 cores. ``--robot-time-s S`` compares the three at equal robot time.

Run: ``python benchmarks/excitation.py [--repeat N] [--robot-time-s S]`` (default 1 run, the
demo preset's own lengths).
"""

from __future__ import annotations

import argparse
import statistics
import time

from _common import report

from racer5.acquisition.config import load_config
from racer5.acquisition.protocol import plan_criterion, plan_sweep


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--robot-time-s", type=float)
    args = parser.parse_args()
    figures: dict[str, float | int | str] = {}
    seconds = []
    for _ in range(args.repeat):
        config = load_config(preset="demo", protocol="excitation-optimal", robot_time_s=args.robot_time_s)
        limits = config.robot_limits()
        t0 = time.perf_counter()
        plan = plan_sweep(config, limits)
        seconds.append(time.perf_counter() - t0)
    figures["optimal plan s (median)"] = statistics.median(seconds)
    figures["optimal notes"] = " | ".join(plan.notes)
    for name in ("excitation-optimal", "excitation", "grid"):
        config = load_config(preset="demo", protocol=name, robot_time_s=args.robot_time_s)
        limits = config.robot_limits()
        p = plan if name == "excitation-optimal" else plan_sweep(config, limits)
        c = plan_criterion(p.episodes, config, limits)
        figures[f"{name} robot time s"] = p.duration
        figures[f"{name} log-det"] = c["value"]
        figures[f"{name} condition number"] = c["condition_number"]
        figures[f"{name} rank"] = c["rank"]
    report("excitation", figures)


if __name__ == "__main__":
    main()
