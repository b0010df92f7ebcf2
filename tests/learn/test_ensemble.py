"""Ensembles (``--ensemble N``, learn/ensemble.py): the mean of the members predicts, the std is
their spread and the calibrated noise combined, and the ±2σ band's coverage is counted right."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from racer5.learn.checkpoint import TorquePredictor
from racer5.learn.data import load_dataset
from racer5.learn.ensemble import Ensemble, band_coverage, calibrate_noise
from racer5.learn.errors import LearnError
from racer5.learn.train import predict_array

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def ensemble_run(smoke_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``racer5 train --ensemble 3`` on the smoke log, one epoch, then ``predict`` on the same log."""
    from racer5.cli import main

    out = tmp_path_factory.mktemp("ensemble")
    args = ["--data", str(smoke_log), "--quiet", "--json"]
    assert main(["train", *args, "--ensemble", "3", "--epochs", "1", "--out", str(out / "run")]) == 0
    assert main(["predict", "--model", str(out / "run"), "--out", str(out / "pred.h5"), *args[:2], "--json"]) == 0
    return out


def test_the_mean_is_the_members_mean_and_the_std_is_at_least_the_noise(ensemble_run: Path, smoke_log: Path) -> None:
    predictor = TorquePredictor.load(ensemble_run / "run")
    assert isinstance(predictor.model, Ensemble) and len(predictor.model.members) == 3
    assert predictor.payload["ensemble"] == {"members": 3} and predictor.config.ensemble == 3
    data = load_dataset(str(smoke_log))
    s = data.joint_state()[::7]
    x = predictor.features(s[:, 0], s[:, 1], s[:, 2])
    each = np.stack([predict_array(m, predictor.scalers(), x) for m in predictor.model.members])
    assert np.abs(each[0] - each[1]).max() > 1e-3  # different seeds: different members
    np.testing.assert_allclose(predictor.predict(s[:, 0], s[:, 1], s[:, 2]), each.mean(axis=0), rtol=1e-5, atol=1e-5)
    std = predictor.predict_std(s[:, 0], s[:, 1], s[:, 2])
    noise = predictor.model.noise_std.numpy()
    assert noise.shape == (6,) and (noise > 0).all()  # sensor noise: the spread alone does not cover
    assert (std >= noise - 1e-12).all()
    np.testing.assert_allclose(std**2 - noise**2, each.var(axis=0), rtol=1e-4, atol=1e-8)


def test_coverage_and_calibration_on_a_synthetic_case() -> None:
    residual = np.array([[1.0, 0.5], [2.0, -1.0], [-3.0, 8.0], [4.0, np.nan]])
    std = np.ones((4, 2))
    np.testing.assert_allclose(band_coverage(residual, std), [0.5, 2 / 3])  # |r| <= 2 std; NaN rows skipped
    rng = np.random.default_rng(0)
    r = rng.normal(0.0, 3.0, size=(200_000, 1))
    noise = calibrate_noise(r, np.zeros_like(r))  # Gaussian: 95% inside 1.96 sigma, so noise = 0.98 sigma
    assert noise[0] == pytest.approx(0.98 * 3.0, rel=0.01)
    assert 0.95 <= band_coverage(r, np.full_like(r, noise[0]))[0] <= 0.95 + 1e-4
    assert calibrate_noise(r, np.full_like(r, 10.0))[0] == 0.0  # the spread alone covers: no noise added
    spread = np.full_like(r, 1.0)
    combined = np.sqrt(spread**2 + calibrate_noise(r, spread) ** 2)
    assert 0.95 <= band_coverage(r, combined)[0] <= 0.95 + 1e-4


def test_train_then_predict_writes_tau_pred_std_and_its_coverage(ensemble_run: Path, smoke_log: Path) -> None:
    metrics = json.loads((ensemble_run / "run" / "metrics.json").read_text())
    e = metrics["metrics"]["ensemble"]
    assert e["members"] == 3 and e["trained"] == "side by side" and len(e["member_test_mse"]) == 3
    for joint, covered in e["coverage_val"].items():  # calibrated there: just 95%, or more where the spread covers
        assert covered >= 0.95 and (covered <= 0.955 or e["noise_std_nm"][joint] == 0.0), (joint, covered)
    assert metrics["train_config"]["ensemble"] == 3
    predictor = TorquePredictor.load(ensemble_run / "run")
    data = load_dataset(str(smoke_log))
    with h5py.File(ensemble_run / "pred.h5") as f:
        tau, std = f["tau_pred"][()], f["tau_pred_std"][()]
        saved = json.loads(f.attrs["metrics"])
    s = data.joint_state()
    np.testing.assert_allclose(std, predictor.predict_std(s[:, 0], s[:, 1], s[:, 2]), rtol=1e-12)
    inside = (np.abs(data.y - tau) <= 2 * std).mean(axis=0)  # against the measured torque
    np.testing.assert_allclose([saved["coverage_2sigma"][f"tau{j}"] for j in range(1, 7)], inside, rtol=1e-12)
    assert saved["coverage_2sigma_mean"] == pytest.approx(inside.mean())


def test_a_single_network_checkpoint_is_as_before(smoke_log: Path, tmp_path: Path) -> None:
    from racer5.learn.checkpoint import save_checkpoint
    from racer5.learn.train import TrainConfig, train

    data = load_dataset(str(smoke_log))
    with pytest.raises(LearnError, match="ensemble: 2 networks; train them with"):
        train(data, TrainConfig(ensemble=2))  # refused, never trained as one network
    result = train(data, TrainConfig(epochs=1), losses=())
    save_checkpoint(result, tmp_path / "one")
    payload = torch.load(tmp_path / "one" / "model.pt", weights_only=True)
    assert "ensemble" not in payload and "ensemble" not in payload["train_config"]
    with pytest.raises(LearnError, match="one network has no spread"):
        TorquePredictor.load(tmp_path / "one").predict_std(*np.zeros((3, 1, 6)))


def test_ensemble_below_one_is_one_line_and_writes_nothing(smoke_log: Path, tmp_path: Path, capsys) -> None:
    from racer5.cli import main

    for n in ("0", "-3"):
        assert main(["train", "--data", str(smoke_log), "--ensemble", n, "--out", str(tmp_path / "run")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"racer5: error: --ensemble: {n} must be >= 1"]
    assert not list(tmp_path.iterdir())
