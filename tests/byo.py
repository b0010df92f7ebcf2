"""Real-looking robot logs for the import tests: an arm of tests/assets moved by multi-sines,
torques from its exact rigid-body dynamics plus friction and noise (the truth is known here)."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from racer5.sim.dynamics import RigidBodyModel

ASSETS = Path(__file__).parent / "assets"


def arm(name: str) -> Path:
    return ASSETS / f"{name}.xml"


def motion(name: str, episodes: int = 4, seconds: float = 4.0, period: float = 0.004, seed: int = 0) -> list[dict]:
    """Per trajectory: time, q, qd, qdd (exact) and tau_true (rigid body + Coulomb + viscous friction)."""
    model = RigidBodyModel.from_mujoco(mujoco.MjModel.from_xml_path(str(arm(name))))
    rng = np.random.default_rng(seed)
    nj = model.nv
    out = []
    for _ in range(episodes):
        t = np.arange(0.0, seconds, period)
        freqs = rng.uniform(0.2, 1.2, size=(3, nj))
        amps = rng.uniform(0.1, 0.5, size=(3, nj))
        phase = rng.uniform(0, 2 * np.pi, size=(3, nj))
        w = 2 * np.pi * freqs
        arg = w[None] * t[:, None, None] + phase[None]
        q = (amps * np.sin(arg)).sum(axis=1) + rng.uniform(-0.5, 0.5, nj)
        qd = (amps * w * np.cos(arg)).sum(axis=1)
        qdd = (-amps * w**2 * np.sin(arg)).sum(axis=1)
        tau = model.inverse(q, qd, qdd) + 0.8 * np.tanh(qd / 0.02) + 1.5 * qd
        out.append({"time": t, "q": q, "qd": qd, "qdd": qdd, "tau_true": tau})
    return out


def noisy(traj: dict, seed: int = 1) -> dict:
    """Measured signals: encoder noise on q, a noisier velocity, torque-sensor noise."""
    rng = np.random.default_rng(seed)
    return {
        "time": traj["time"],
        "q": traj["q"] + rng.normal(0, 2e-5, traj["q"].shape),
        "qd": traj["qd"] + rng.normal(0, 2e-3, traj["qd"].shape),
        "tau": traj["tau_true"] + rng.normal(0, 0.05, traj["tau_true"].shape),
    }


def write_csv(path: Path, trajectories: list[dict], *, degrees: bool = False, sep: str = ",", header: bool = True,
              velocity: bool = True, start_time: float = 1000.0) -> Path:  # fmt: skip
    """One CSV for all trajectories: time, traj, pos_j, [vel_j], effort_j."""
    nj = trajectories[0]["q"].shape[1]
    scale = 180 / np.pi if degrees else 1.0
    blocks = []
    for k, tr in enumerate(trajectories):
        cols = [tr["time"][:, None] + start_time, np.full((len(tr["time"]), 1), k), tr["q"] * scale]
        if velocity:
            cols.append(tr["qd"] * scale)
        cols.append(tr["tau"])
        blocks.append(np.concatenate(cols, axis=1))
    names = ["time", "traj", *[f"pos_{j}" for j in range(1, nj + 1)]]
    names += [f"vel_{j}" for j in range(1, nj + 1)] if velocity else []
    names += [f"effort_{j}" for j in range(1, nj + 1)]
    np.savetxt(path, np.concatenate(blocks), delimiter=sep, header=sep.join(names) if header else "", comments="",
               fmt="%.9g")  # fmt: skip
    if not header:  # np.savetxt writes an empty first line for header=""
        path.write_text(path.read_text().lstrip("\n"))
    return path
