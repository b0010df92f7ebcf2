"""Generalisation tests: held-out splits that hold out what they say, and scores on other sweeps."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from racer5.acquisition.config import load_config, offset_grid
from racer5.acquisition.protocol import grid_points_visited, plan_sweep
from racer5.learn.data import load_dataset, split
from racer5.learn.errors import LearnError
from racer5.learn.generalisation import rows_for_table, run_generalisation
from racer5.learn.rendering import generalisation_markdown as markdown
from racer5.learn.rendering import headline
from racer5.learn.train import TrainConfig, train
from racer5.sim.robot import joint_limits, load_model

LIMITS = joint_limits(load_model())


def test_the_speed_split_holds_out_exactly_the_highest_level(regression_log: Path) -> None:
    data = load_dataset(str(regression_log))
    parts = split(data, "speed", val_fraction=0.1)
    assert data.speed_level is not None
    top = data.speed_level.max()
    assert np.all(data.speed_level[parts.test] == top)
    assert not np.any(data.speed_level[np.concatenate([parts.train, parts.val])] == top)
    assert len(parts.train) + len(parts.val) + len(parts.test) == len(data)


def test_the_configuration_split_holds_out_whole_start_configurations(regression_log: Path) -> None:
    data = load_dataset(str(regression_log))
    parts = split(data, "configuration", test_fraction=0.3)
    assert data.start_q is not None
    key = lambda rows: {tuple(np.round(r, 6)) for r in data.start_q[rows][:, [1, 2]]}  # noqa: E731
    assert key(parts.test) and not key(parts.test) & key(np.concatenate([parts.train, parts.val]))
    # whole episodes: no episode is on both sides
    assert not set(data.episode[parts.test]) & set(data.episode[parts.train])


def test_a_split_the_data_cannot_give_is_one_line(synthetic_log) -> None:
    data = load_dataset(str(synthetic_log()))  # one speed level, no start configurations to tell apart
    with pytest.raises(LearnError, match=r"^split: speed needs"):
        split(data, "speed")
    with pytest.raises(LearnError, match=r"^split: 'nope' is not one of sample, episode, speed, configuration, chrono"):
        split(data, "nope")


def test_the_offset_grid_visits_new_configurations_inside_the_ranges() -> None:
    base = load_config(preset="demo")
    other = offset_grid(base)
    other.validate_against_robot()  # every point in range, every level still reached
    assert other.seed == base.seed + 1
    seen = grid_points_visited(plan_sweep(base, LIMITS))
    new = grid_points_visited(plan_sweep(other, LIMITS))
    for group in seen:
        assert not seen[group] & new[group], group  # no configuration of any group repeats
    for j in range(6):
        a, b = base.grid.joint(j), other.grid.joint(j)
        assert abs(abs(b.initial - a.initial) - a.step / 2) < 1e-9 and b.step == a.step


# nMSE vs truth per joint on the offset-grid regression sweep after 20 epochs on the regression sweep
# (docs/regression.md; training-variance scale). Measured on 2026-12-14 (the hybrid: 2026-12-22, on the
# physically consistent prior; on the least squares it was 0.822, 0.207, 0.072, 0.090, 0.123, 0.026);
# the bounds are twice these.
OTHER_SWEEP_MEASURED = {
    "cascade": [0.147, 0.106, 0.129, 0.197, 0.319, 0.074],
    "cascade+identified": [0.085, 0.033, 0.060, 0.024, 0.040, 0.043],
}


def test_regression_on_another_sweep(regression_log: Path, regression_offset_log: Path) -> None:
    data = load_dataset(str(regression_log))
    base = TrainConfig(epochs=20, batch_size=128, lr=3e-3)
    learned = {
        "cascade": train(data, replace(base, arch="cascade")),
        "cascade+identified": train(data, replace(base, arch="cascade", prior="identified")),
    }
    scores, _ = run_generalisation(
        data, learned, {"offset": [str(regression_offset_log)]}, base, log=lambda s: None, held_out=()
    )
    rows = rows_for_table(scores, data.target_names)
    got = {r["method"]: [r[f"nmse_truth_tau{j}"] for j in range(1, 7)] for r in rows}
    for method, measured in OTHER_SWEEP_MEASURED.items():
        for j, (g, m) in enumerate(zip(got[method], measured, strict=True)):
            assert g < 2 * m, f"{method} tau{j + 1}: nMSE vs truth {g:.4f} >= bound {2 * m:.4f}"
    assert "offset" in markdown(rows, data.target_names) and "*offset*: best" in headline(rows, data.target_names)
