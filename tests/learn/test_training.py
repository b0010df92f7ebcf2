"""The learner: data routing, splits, training accuracy, checkpoints, regression on truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from racer5.learn.checkpoint import TorquePredictor, save_checkpoint
from racer5.learn.data import Dataset, FeatureSpec, load_dataset, routing, split
from racer5.learn.train import TrainConfig, train
from racer5.models import ARCHITECTURES

torch.set_num_threads(1)


@pytest.fixture(params=ARCHITECTURES)
def arch(request: pytest.FixtureRequest) -> str:
    return request.param


def test_paper_features_are_17_inputs_without_q1() -> None:
    spec = FeatureSpec()
    assert len(spec.input_names()) == 17 and "q1" not in spec.input_names()
    no6 = FeatureSpec(drop_joints=(6,))
    assert len(no6.input_names()) == 14 and no6.target_names() == [f"tau{j}" for j in range(1, 6)]
    gi, go = routing(spec, [[0], [1, 2], [3, 4, 5]])
    names = spec.input_names()
    assert [names[i] for i in gi[0]] == ["qd1", "qdd1"]
    assert go == [[0], [1, 2], [3, 4, 5]]
    gi6, go6 = routing(no6, [[0], [1, 2], [3, 4, 5]])
    assert go6[-1] == [3, 4] and len(gi6[-1]) == 6


def test_groups_come_from_the_log(synthetic_log) -> None:
    def regroup(columns, attrs):
        attrs["joint_groups"] = json.dumps([[1, 2, 3], [4, 5, 6]])

    data = load_dataset(str(synthetic_log(edit=regroup)))
    assert data.joint_groups == [[0, 1, 2], [3, 4, 5]]
    result = train(data, TrainConfig(arch="multiple", epochs=1))
    assert len(result.model.nets) == 2


def test_sample_split_is_70_30_and_episode_split_separates_episodes(synthetic_log) -> None:
    data = load_dataset(str(synthetic_log(n=1200, episodes=10)))
    s = split(data, "sample", seed=1)
    assert len(s.test) == 360 and len(s.train) + len(s.val) == 840 and len(s.val) == 84
    assert not set(s.train) & set(s.test)
    e = split(data, "episode", seed=1)
    train_ep, test_ep = set(data.episode[e.train]), set(data.episode[e.test])
    assert not train_ep & test_ep and not set(data.episode[e.val]) & test_ep
    assert len(test_ep) == 3


def synthetic_dataset(n: int = 6000, seed: int = 0) -> Dataset:
    """A smooth function that respects the joint groups, so every architecture can fit it."""
    rng = np.random.default_rng(seed)
    spec = FeatureSpec()
    names = spec.input_names()
    x = rng.uniform(-1, 1, (n, len(names)))
    col = {name: x[:, i] for i, name in enumerate(names)}
    y = np.stack(
        [
            2 * col["qd1"] + np.tanh(3 * col["qdd1"]),
            np.sin(2 * col["q2"]) + col["qdd2"] * np.cos(col["q3"]),
            np.cos(col["q2"] + col["q3"]) + 0.5 * col["qd3"],
            col["qdd4"] + 0.3 * np.sin(3 * col["q5"]),
            np.sin(col["q5"]) + 0.5 * col["qd5"] * col["qd4"],
            col["qdd6"] + 0.2 * col["q6"] ** 2,
        ],
        axis=1,
    )
    return Dataset(
        x=x,
        y=y,
        y_truth=y.copy(),
        y_delivered=None,
        state=np.zeros((n, 3, 6)),
        episode=np.arange(n) // 100,
        speed=np.abs(x).max(1),
        moving_joint=np.zeros(n, int),
        input_names=names,
        target_names=spec.target_names(),
        joint_groups=[[0], [1, 2], [3, 4, 5]],
        sources=["synthetic"],
        attrs={},
    )


SYNTHETIC_NMSE_BOUND = 0.05  # stated accuracy on the synthetic function after 30 epochs (a mean predictor: 1)


def test_training_fits_a_synthetic_function(arch: str) -> None:
    data = synthetic_dataset()
    hidden = {"single": ((64,),), "multiple": ((32,), (32,), (32,)), "cascade": ((32,), (32,), (32,))}[arch]
    result = train(data, TrainConfig(arch=arch, hidden=hidden, epochs=30, batch_size=64, lr=3e-3))
    nmse = result.metrics["nmse"]
    assert max(nmse.values()) < SYNTHETIC_NMSE_BOUND, nmse
    h = result.history
    assert h["test_loss"][-1] < 0.2 * h["test_loss"][0]


def test_same_seed_same_model(arch: str) -> None:
    data = synthetic_dataset(1500)
    a = train(data, TrainConfig(arch=arch, epochs=2, seed=4))
    b = train(data, TrainConfig(arch=arch, epochs=2, seed=4))
    c = train(data, TrainConfig(arch=arch, epochs=2, seed=5))
    for (k, va), vb in zip(a.model.state_dict().items(), b.model.state_dict().values(), strict=True):
        assert torch.equal(va, vb), k
    assert a.history == {**b.history, "epoch_seconds": a.history["epoch_seconds"]}
    assert a.metrics["test_mse"] != c.metrics["test_mse"]


def test_checkpoint_round_trip_predicts_the_same_torques(tmp_path: Path, arch: str, synthetic_log) -> None:
    data = load_dataset(str(synthetic_log()))
    result = train(data, TrainConfig(arch=arch, epochs=1))
    save_checkpoint(result, tmp_path / arch)
    predictor = TorquePredictor.load(tmp_path / arch)
    rng = np.random.default_rng(1)
    q, qd, qdd = (rng.normal(size=(50, 6)) for _ in range(3))
    x = predictor.features(q, qd, qdd)
    from racer5.learn.train import predict_array

    expected = predict_array(result.model, result.scalers, x)
    np.testing.assert_allclose(predictor.predict(q, qd, qdd), expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(predictor.predict_one(q[0], qd[0], qdd[0]), expected[0], rtol=1e-5, atol=1e-6)
    assert predictor.metrics["test_mse"] == result.metrics["test_mse"]
    assert json.loads((tmp_path / arch / "metrics.json").read_text())["arch"] == arch


def test_no_scaling_reports_in_the_same_units() -> None:
    data = synthetic_dataset(3000)
    scaled = train(data, TrainConfig(epochs=5))
    raw = train(data, TrainConfig(epochs=5, scaling=False))
    # both in standardised target units: a trivial (mean) predictor would score about 1
    assert 0 < scaled.metrics["test_mse"] < 1 and 0 < raw.metrics["test_mse"] < 1.5


def test_diverging_training_is_reported_not_hidden() -> None:
    data = synthetic_dataset(1000)
    data.y[:] *= 1e30
    result = train(data, TrainConfig(optimizer="sgd", lr=1e3, epochs=3, scaling=False))
    # the loop stops at the first non-finite epoch and the metrics say the model is not usable
    assert not np.isfinite(result.history["train_loss"][-1])
    assert result.metrics["epochs_run"] == 1 < 3
    assert result.metrics["finite"] is False


# ---- CI regression on simulated ground truth -------------------------------------------------

# nMSE against truth/tau per joint, after 20 epochs on the regression sweep (tests/conftest.py).
# Measured on 2026-12-14 (see docs/regression.md): single .107 .039 .094 .079 .060 .063,
# multiple .134 .037 .096 .082 .087 .058, cascade .110 .035 .081 .067 .036 .058.
# The bounds are twice the measured values: a change that doubles any joint's error fails.
REGRESSION_BOUNDS = {
    "single": [0.21, 0.08, 0.19, 0.16, 0.12, 0.13],
    "multiple": [0.27, 0.07, 0.19, 0.16, 0.17, 0.12],
    "cascade": [0.22, 0.07, 0.16, 0.13, 0.07, 0.12],
}


def test_regression_on_simulated_truth(regression_log: Path, arch: str) -> None:
    data = load_dataset(str(regression_log))
    result = train(data, TrainConfig(arch=arch, epochs=20, batch_size=128, lr=3e-3))
    nmse = [result.metrics["nmse_truth"][f"tau{j}"] for j in range(1, 7)]
    for j, (got, bound) in enumerate(zip(nmse, REGRESSION_BOUNDS[arch], strict=True)):
        assert got < bound, f"{arch} tau{j + 1}: nMSE vs truth {got:.4f} >= bound {bound}"
    # and the truth is learnable below the sensor noise floor of the measured targets
    assert result.metrics["test_mse_truth"] < result.metrics["test_mse"]


# ---- bad input through the command line --------------------------------------------------------


def _nan(columns, attrs):
    columns["qd"][5, 2] = np.nan


def _version(columns, attrs):
    attrs["schema_version"] = 0


def _joints(columns, attrs):
    columns["q"] = columns["q"][:, :5]


def _missing(columns, attrs):
    del columns["qdd"]


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (_nan, "NaN or inf values in the inputs"),
        (_version, "schema version 0"),
        (_joints, "dataset 'q' has shape (600, 5), expected (600, 6)"),
        (_missing, "missing dataset 'qdd'"),
    ],
    ids=["nan", "schema-version", "joint-count", "missing-dataset"],
)
def test_bad_logs_give_one_line_errors(synthetic_log, tmp_path: Path, edit, message: str, racer5) -> None:
    log = synthetic_log(edit=edit)
    r = racer5("train", "--data", str(log), "--epochs", "1", "--out", str(tmp_path / "m"))
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("racer5: error: ") and r.stderr.count("\n") == 1, r.stderr
    assert message in r.stderr
    assert not (tmp_path / "m").exists()


def test_unknown_architecture_is_a_one_line_error(synthetic_log, tmp_path: Path, racer5) -> None:
    r = racer5("train", "--data", str(synthetic_log()), "--arch", "transformer", "--out", str(tmp_path / "m"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith("racer5: error: ")
    assert "--arch" in r.stderr and "'transformer'" in r.stderr and "single" in r.stderr


def test_train_and_predict_from_the_command_line(smoke_log: Path, tmp_path: Path, racer5) -> None:
    out = tmp_path / "cascade"
    r = racer5("train", "--data", str(smoke_log), "--arch", "cascade", "--epochs", "2", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    metrics = json.loads(r.stdout)
    assert metrics["epochs_run"] == 2 and set(metrics["nmse_truth"]) == {f"tau{j}" for j in range(1, 7)}
    p = racer5("predict", "--model", str(out), "--data", str(smoke_log), "--out", str(tmp_path / "p.h5"), "--json")
    assert p.returncode == 0, p.stderr
    predicted = json.loads(p.stdout)
    assert predicted["samples"] > 1000 and predicted["rmse_nm"]["tau2"] > 0
    import h5py

    with h5py.File(tmp_path / "p.h5") as f:
        assert f["tau_pred"].shape == (predicted["samples"], 6)
    bad = racer5("predict", "--model", str(tmp_path / "nothing"), "--data", str(smoke_log))
    assert bad.returncode == 2 and "no checkpoint" in bad.stderr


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
        "single-scaled-no-joint6", "cascade-scaled-identified", "cascade-scaled-episode-split",
        "rigid-body-true", "rigid-body-nominal", "oracle", "identified",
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
                 "generalisation.png", "results_generalisation.csv", "identified_friction.json"):  # fmt: skip
        assert (tmp_path / name).stat().st_size > 100, name
    for row in rows[:9]:
        assert TorquePredictor.load(tmp_path / "models" / row["experiment"]).arch == row["arch"]
    gen = json.loads((tmp_path / "results_generalisation.json").read_text())
    tests = {g["test"] for g in gen}
    assert tests == {"smoke", "unseen speeds", "unseen configurations"}
    for test in tests:
        methods = {g["method"] for g in gen if g["test"] == test}
        assert methods == {"single", "multiple", "cascade", "cascade+identified", "oracle", "nominal", "identified"}
        oracle = next(g for g in gen if g["test"] == test and g["method"] == "oracle")
        assert all(oracle[f"over_oracle_tau{j}"] == pytest.approx(1.0) for j in range(1, 7))
        # the oracle puts gravity and Coriolis where the truth does (only measured-input noise is left)
        assert oracle["component_nmse_gravity"] < 1e-6 and oracle["component_nmse_coriolis"] < 1e-3


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path: Path, racer5) -> None:
    r = racer5("demo", "--preset", "smoke", "--epochs", "1", "--out", str(tmp_path / "demo"), "--workers", "1")
    assert r.returncode == 0, r.stderr
    report = (tmp_path / "demo" / "report.md").read_text()
    assert "Table 2" in report and "cascade-scaled" in report and "actual_vs_predicted.png" in report
    for test in ("offset grid", "excitation", "payload 2 kg", "unseen speeds", "unseen configurations"):
        assert f"### {test} (" in report, test
    assert "On data the models never saw" in report and "generalisation.png" in report
    again = racer5("demo", "--preset", "smoke", "--epochs", "1", "--out", str(tmp_path / "demo"))
    assert again.returncode == 2 and "--force" in again.stderr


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
    assert got["rigid-body-true"]["test_mse_truth"] < 1e-20  # the truth is rigid-body dynamics here
    assert got["oracle"]["test_mse_truth"] < 1e-20  # ... and so is the exact law with its effects off
    assert got["identified"]["test_mse_truth"] < 1e-12  # least squares recovers the base parameters
    assert got["rigid-body-nominal"]["test_mse_truth"] > 1e-4  # the nominal model is 10% off
