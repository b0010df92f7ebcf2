"""Sweep throughput: ``racer5 sweep`` with 1 and 2 workers, beside the simulator alone.

All three measured in one run on the same machine, on the demo preset:

* ``sim``: the closed-loop simulator on every batch of the sweep, in this process, no files;
* ``sweep_1`` / ``sweep_2``: ``run_sweep`` end to end (plan, simulate, shards, merge, compressed
  HDF5) with 1 and 2 worker processes.

Targets (issue 3): sweep_1 >= 0.9 x sim (file writing and protocol cost < 10%);
sweep_2 >= 1.7 x sweep_1. Run: ``python benchmarks/sweep_throughput.py``.
"""

from __future__ import annotations

import resource
import statistics
import tempfile
import time
from pathlib import Path

from _common import interleaved_medians, report

from racer5.acquisition.config import load_config
from racer5.acquisition.protocol import batches, episode_reference, episode_rng, plan_sweep
from racer5.acquisition.runner import make_simulator, run_sweep


def main(repeat: int = 3) -> None:
    config = load_config(preset="demo")
    sim = make_simulator(config)
    plan = plan_sweep(config, sim.limits)

    def sim_only() -> None:
        for batch in batches(plan):
            eps = [plan.episodes[i] for i in batch]
            refs = [episode_reference(e, config, sim.limits)[0] for e in eps]
            sim.closed_loop(refs, [episode_rng(config.seed, e.index) for e in eps])

    cpu: dict[int, list[float]] = {1: [], 2: []}  # each run's CPU seconds over its wall seconds

    def sweep(workers: int) -> None:
        before = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            run_sweep(config, Path(tmp) / "bench.h5", workers=workers, progress=False)
        wall = time.perf_counter() - t0
        after = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        used = sum(a.ru_utime + a.ru_stime - b.ru_utime - b.ru_stime for a, b in zip(after, before, strict=True))
        cpu[workers].append(used / wall)

    n = plan.n_samples
    t = interleaved_medians({"sim": sim_only, "sweep1": lambda: sweep(1), "sweep2": lambda: sweep(2)}, repeat)
    t_sim, t1, t2 = t["sim"], t["sweep1"], t["sweep2"]
    report(
        "sweep_throughput",
        {
            "samples": n,
            "sim_samples_per_s": n / t_sim,
            "sweep_1_worker_samples_per_s": n / t1,
            "sweep_2_workers_samples_per_s": n / t2,
            "sweep_1_over_sim": t_sim / t1,
            "sweep_2_over_sweep_1": t1 / t2,
            # one worker keeps more than one core busy (its writer thread compresses while it
            # simulates): with C cores' worth of work in its wall time, two cores can at best be
            # 2 / C times faster
            "sweep_1_cores_busy": statistics.median(cpu[1]),
            "sweep_2_cores_busy": statistics.median(cpu[2]),
            "bound_2_over_1": 2 / statistics.median(cpu[1]),
            "target_sweep_over_sim": 0.9,
            "target_2_over_1": 1.7,
        },
    )


if __name__ == "__main__":
    main()
