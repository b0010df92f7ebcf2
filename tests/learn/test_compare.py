"""compare: the paper's tables, physics baselines, generalisation tests, figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from racer5.learn.checkpoint import TorquePredictor
from racer5.learn.data import load_dataset

torch.set_num_threads(1)


@pytest.mark.slow
def test_compare_writes_the_papers_tables_and_figures(
    regression_log: Path, smoke_log: Path, tmp_path: Path, racer5
) -> None:
    r = racer5("compare", "--data", str(regression_log), "--out", str(tmp_path), "--epochs", "2",
               "--test-data", str(smoke_log))  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "results.json").read_text())
    assert [row["experiment"] for row in rows] == [
        "single-raw", "single-scaled", "multiple-raw", "multiple-scaled", "cascade-raw", "cascade-scaled",
        "single-scaled-no-joint6", "cascade-scaled-identified", "lagrangian-scaled", "cascade-scaled-lagrangian",
        "cascade-scaled-episode-split", "rigid-body-true", "rigid-body-nominal", "oracle", "identified",
    ]  # fmt: skip
    by = {row["experiment"]: row for row in rows}
    assert by["single-scaled-no-joint6"]["inputs"] == 14 and rows[0]["inputs"] == 17
    assert by["cascade-scaled-episode-split"]["split"] == "episode"
    # the exact rigid-body model beats the 10%-off nominal one on joint 2 (gravity-dominated),
    # and the exact law with friction (the oracle) beats both
    assert by["oracle"]["rmse_truth_nm_tau2"] < by["rigid-body-true"]["rmse_truth_nm_tau2"]
    assert by["rigid-body-true"]["rmse_truth_nm_tau2"] < by["rigid-body-nominal"]["rmse_truth_nm_tau2"]
    text = (tmp_path / "results.md").read_text()
    assert "Physics baselines" in text and "Generalisation" in text and "Identified friction" in text
    assert "Which part of the physics each model recovers" in text
    for name in ("results.md", "results.csv", "actual_vs_predicted.png", "mse_per_epoch.png", "error_vs_speed.png",
                 "generalisation.png", "results_generalisation.csv", "identified_friction.json", "parity.png",
                 "error_by_part.png"):  # fmt: skip
        assert (tmp_path / name).stat().st_size > 100, name
    assert "![Parity](parity.png)" in text and "![Error by part of the true torque](error_by_part.png)" in text
    for row in rows[:11]:
        assert TorquePredictor.load(tmp_path / "models" / row["experiment"]).arch == row["arch"]
    gen = json.loads((tmp_path / "results_generalisation.json").read_text())
    tests = {g["test"] for g in gen}
    assert tests == {"smoke", "unseen speeds", "unseen configurations"}
    for test in tests:
        methods = {g["method"] for g in gen if g["test"] == test}
        assert methods == {"single", "multiple", "cascade", "cascade+identified", "lagrangian", "cascade+lagrangian",
                           "oracle", "nominal", "identified"}  # fmt: skip
        oracle = next(g for g in gen if g["test"] == test and g["method"] == "oracle")
        assert all(oracle[f"over_oracle_tau{j}"] == pytest.approx(1.0) for j in range(1, 7))
        # the oracle puts gravity and Coriolis where the truth does (only measured-input noise is left)
        assert oracle["component_nmse_gravity"] < 1e-6 and oracle["component_nmse_coriolis"] < 1e-3


def test_rigid_body_baseline_is_exact_on_ideal_data_without_effects(tmp_path: Path) -> None:
    from racer5.acquisition.config import load_config
    from racer5.acquisition.runner import run_sweep
    from racer5.learn.baselines import physics_baselines

    off = {"friction": {"enabled": False}, "deadzone": {"enabled": False}, "sensors": {"enabled": False}}
    log = tmp_path / "ideal.h5"
    run_sweep(load_config(preset="smoke", mode="ideal", effects=off), log, progress=False)
    data = load_dataset(str(log))
    rows = np.arange(0, len(data), 3)
    train_rows = np.setdiff1d(np.arange(len(data)), rows)
    got = physics_baselines(data, train_rows, rows, data.y.std(axis=0))
    # the Dataset's torques are float32 (2**-24 relative: a scaled MSE of about 1e-15) ...
    assert got["rigid-body-true"]["test_mse_truth"] < 1e-13  # the truth is rigid-body dynamics here
    assert got["oracle"]["test_mse_truth"] < 1e-13  # ... and so is the exact law with its effects off
    # ... against the log's float64 truth, the rigid-body model from the float64 joint state is exact
    from racer5.acquisition.log import read_log
    from racer5.learn.physics import NominalModel, torque_on

    truth = read_log(log)["truth/tau"][rows]
    scale = truth.std(axis=0)
    exact = torque_on(NominalModel(data.attrs["mjcf"], 1.0, 1.0), data, rows)
    assert np.mean(((exact - truth) / scale) ** 2) < 1e-20
    from racer5.learn.physics import identify_rows_least_squares

    ls = torque_on(identify_rows_least_squares(data, train_rows), data, rows)
    assert np.mean(((ls - truth) / scale) ** 2) < 1e-12  # least squares recovers the base parameters
    assert got["identified"]["test_mse_truth"] < 1e-6  # and so does the consistent fit (its prior weighs ~0 here)
    assert got["rigid-body-nominal"]["test_mse_truth"] > 1e-4  # the nominal model is 10% off


def test_a_degenerate_result_is_called_out_not_tabled_silently() -> None:
    from racer5.learn.config import TrainConfig
    from racer5.learn.experiments import degenerate
    from racer5.learn.rendering import results_markdown

    bad = {"test_mse": 2.3e7, "rmse_nm": {"tau1": 3.0, "tau4": 2550.0}, "finite": True}
    text = degenerate("multiple-raw", bad)
    assert text is not None and "2.3e+07" in text and "worst joint tau4 at RMSE 2550 N m" in text
    assert degenerate("x", {"test_mse": 0.4, "rmse_nm": {}, "finite": True}) is None
    assert "not finite" in (degenerate("y", {"test_mse": float("nan"), "finite": False}) or "")
    row = {"experiment": "multiple-raw", "arch": "multiple", "scaling": False, "inputs": 17, "split": "sample",
           "average_test_mse": 2.3e7, "final_test_mse": 2.3e7, "final_test_mse_truth": float("nan")}  # fmt: skip
    md = results_markdown([row], TrainConfig(split="sample"), [text])
    assert "**Not models to compare:**" in md and "- multiple-raw: final test MSE" in md
