"""Simulator throughput, side by side in one run on one core.

* raw ``mj_step`` of the Racer-5 at the servo period (a Python loop, nothing else);
* the closed-loop simulator: samples per second including the controller, effects, sensors,
  the truth decomposition and the per-episode bookkeeping (same physics step);
* ideal mode: exact motor torques per second.

Targets (issue 2): closed loop >= 50% of raw mj_step; ideal >= 1e5 samples/s per core.
Run: ``python benchmarks/sim_throughput.py`` (prints a final JSON line).
"""

from __future__ import annotations

import mujoco
import numpy as np
from _common import interleaved_medians, report

from racer5.acquisition.config import load_config
from racer5.acquisition.protocol import episode_reference, plan_sweep
from racer5.sim.robot import HOME_QPOS
from racer5.sim.simulate import Simulator


def main() -> None:
    import torch

    torch.set_num_threads(1)
    sim = Simulator()
    config = load_config(preset="demo")
    plan = plan_sweep(config, sim.limits)
    # one lock-step batch of demo episodes of similar length (the wrist sweeps)
    episodes = sorted(plan.episodes, key=lambda e: -e.n_samples)[: config.batch_size]
    refs = [episode_reference(e, config, sim.limits)[0] for e in episodes]
    n_closed = sum(len(r) for r in refs)

    model, data = sim.model, mujoco.MjData(sim.model)
    n_raw = 100_000

    def raw() -> None:
        data.qpos[:] = HOME_QPOS
        data.qvel[:] = 0
        for _ in range(n_raw):
            mujoco.mj_step(model, data)

    def closed() -> None:
        sim.closed_loop(refs, [np.random.default_rng(i) for i in range(len(refs))])

    ideal_refs = refs[:4]
    n_ideal = sum(len(r) for r in ideal_refs)

    def ideal() -> None:
        for i, r in enumerate(ideal_refs):
            sim.ideal(r, np.random.default_rng(i))

    t = interleaved_medians({"raw": raw, "closed": closed, "ideal": ideal}, repeat=5)
    t_raw, t_closed, t_ideal = t["raw"], t["closed"], t["ideal"]
    raw_sps, closed_sps, ideal_sps = n_raw / t_raw, n_closed / t_closed, n_ideal / t_ideal
    report(
        "sim_throughput",
        {
            "raw_mj_step_per_s": raw_sps,
            "closed_loop_samples_per_s": closed_sps,
            "closed_loop_over_raw": closed_sps / raw_sps,
            "ideal_samples_per_s": ideal_sps,
            "closed_loop_batch": len(refs),
            "target_closed_over_raw": 0.5,
            "target_ideal_samples_per_s": 1e5,
        },
    )


if __name__ == "__main__":
    main()
