"""Checkpoints: a saved model predicts what it predicted, from Python and the command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from racer5.learn.checkpoint import TorquePredictor, save_checkpoint
from racer5.learn.data import load_dataset
from racer5.learn.errors import LearnError
from racer5.learn.train import TrainConfig, train

torch.set_num_threads(1)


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
    assert bad.returncode == 2 and "no checkpoint" in bad.stderr and "no such file or directory" in bad.stderr
    log = racer5("predict", "--model", str(smoke_log), "--data", str(smoke_log))  # a log where a model belongs
    assert log.returncode == 2 and "is a racer5 log, not a checkpoint" in log.stderr, log.stderr


@pytest.fixture(scope="module")
def trained_checkpoint(smoke_log: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ckpt") / "m"
    save_checkpoint(train(load_dataset(str(smoke_log)), TrainConfig(arch="single", epochs=1)), out)
    return out


TAMPERED = {
    "unknown architecture": (lambda p: p.__setitem__("arch", "transformer"), "unknown architecture 'transformer'"),
    "wrong weight shape": (
        lambda p: p["state_dict"].__setitem__(next(iter(p["state_dict"])), torch.zeros(3, 3)),
        "size mismatch",
    ),
    "missing scalers": (lambda p: p.pop("scalers"), "no 'scalers'"),
    "short scaler": (lambda p: p["scalers"].__setitem__("x_mean", [0.0]), "scaler x_mean has 1 values for 17"),
    "zero scale": (lambda p: p["scalers"].__setitem__("y_scale", [0.0] * 6), "scaler y_scale is not positive"),
    "foreign input name": (lambda p: p.__setitem__("input_names", ["foo"] * 17), "'foo' is not a feature name"),
    "input beyond the joints": (lambda p: p["input_names"].__setitem__(0, "q9"), "'q9' is beyond its 6 joints"),
    "arch sizes": (lambda p: p["arch_kwargs"].__setitem__("n_inputs", 3), "arch_kwargs do not match its 17 inputs"),
    "unknown prior": (lambda p: p.__setitem__("prior", {"kind": "oracle"}), "not a valid saved torque model"),
}


@pytest.mark.parametrize("case", list(TAMPERED))
def test_a_tampered_checkpoint_is_refused_in_one_line(case, tmp_path, trained_checkpoint) -> None:
    edit, message = TAMPERED[case]
    payload = torch.load(trained_checkpoint / "model.pt", weights_only=True)
    edit(payload)
    (tmp_path / "m").mkdir()
    torch.save(payload, tmp_path / "m" / "model.pt")
    with pytest.raises(LearnError) as info:
        TorquePredictor.load(tmp_path / "m")
    text = str(info.value)
    assert "not a valid racer5 checkpoint" in text and message in text and "\n" not in text, text
