"""docs/drive.png: each drive effect's torque along two demo-like moves (``--effects realistic``).

Joint 2 lifting (0.6 rad in 0.8 s: the gear's twist and its elastic part under load) and joint 6
turning slowly (0.3 rad in 3 s: the ripple, below its cutoff speed). One closed loop, seed 0.
Run: ``python benchmarks/drive_figure.py`` (writes docs/drive.png).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from racer5.acquisition.config import load_config, with_effects
from racer5.acquisition.runner import make_simulator
from racer5.sim.robot import HOME_QPOS
from racer5.sim.simulate import Reference

DT = 0.002


def move(joint: int, delta: float, duration: float, hold: float = 0.4) -> Reference:
    t = np.arange(0.0, duration + hold, DT)
    s = np.clip(t / duration, 0.0, 1.0)
    q = np.tile(HOME_QPOS, (len(t), 1))
    qd, qdd = 0 * q, 0 * q
    q[:, joint] += delta * (10 * s**3 - 15 * s**4 + 6 * s**5)
    qd[:, joint] = delta * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    qdd[:, joint] = delta * (60 * s - 180 * s**2 + 120 * s**3) / duration**2
    return Reference(q, qd, qdd)


def main() -> None:
    sim = make_simulator(with_effects(load_config(preset="demo"), "realistic"))
    recs = sim.closed_loop([move(1, 0.6, 0.8), move(5, 0.3, 3.0)], [np.random.default_rng(0), np.random.default_rng(1)])
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex="col")
    titles = ("joint 2 lifting", "joint 6 turning slowly")
    for col, (rec, j, title) in enumerate(zip(recs, (1, 5), titles, strict=True)):
        t = rec["time"]
        ax = axes[0, col]
        for part in ("tau_friction", "tau_elastic", "tau_ripple"):
            ax.plot(t, rec[f"truth/{part}"][:, j], label=part, lw=0.8)
        ax.set_title(f"{title}: the drive's parts (N m)")
        ax.legend(fontsize=8)
        ax = axes[1, col]
        ax.plot(t, 1e3 * (rec["truth/q_motor"][:, j] - rec["truth/q"][:, j]), lw=0.8, label="twist theta - q (mrad)")
        ax.set_xlabel("s")
        ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(__file__).parents[1] / "docs" / "drive.png"
    fig.savefig(out, dpi=80)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
