"""The sweep's named choices, cheap to import (the command line reads them for every ``--help``):
the built-in presets, the modes and the protocols. :mod:`racer5.acquisition.config` validates a
configuration against them; ``racer5 sweep --preset/--mode/--protocol`` offer their keys.
"""

from __future__ import annotations

from typing import Any

from racer5.config import JOINT_NAMES

RACER5 = "racer5"  # SweepConfig.robot of the built-in robot

MODES = ("closed-loop", "ideal")
PROTOCOLS = ("grid", "excitation", "excitation-optimal", "pick-place")


def _grid(*rows: tuple[float, float, float]) -> dict[str, dict[str, float]]:
    return {n: {"initial": a, "final": b, "step": c} for n, (a, b, c) in zip(JOINT_NAMES, rows, strict=True)}


PRESETS: dict[str, dict[str, Any]] = {
    # A few seconds: for tests and a first look.
    "smoke": {
        "speed_levels": [0.15, 0.3],
        "configurations": 1,
        "grid": _grid((-20, 20, 40), (0, 20, 20), (-90, -70, 20), (0, 30, 30), (60, 90, 30), (0, 45, 45)),
    },
    # The README's main job: a few hundred thousand samples.
    "demo": {},
    # A full-size sweep in the spirit of the paper: millions of samples, hours of robot time.
    "paper": {
        "speed_levels": [0.05, 0.1, 0.15, 0.2, 0.25, 0.3],
        "configurations": 10,
        # A batch holds about 2 kB per sample while it runs: 8 of these 250k-sample episodes
        # take about 4 GB per worker.
        "batch_size": 8,
        "grid": _grid((-90, 90, 30), (-30, 90, 15), (-150, -30, 15), (-90, 90, 30), (-90, 90, 30), (-180, 180, 60)),
    },
}


# Grid points per joint of a --robot arm's derived grid, by preset (the demo's is the default).
ARM_GRID_POINTS = {"smoke": 2, "demo": 3, "paper": 7}
