"""The training loop: accuracy on a known function, determinism, units, divergence, regression on truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from racer5.learn.data import Dataset, FeatureSpec, load_dataset
from racer5.learn.train import TrainConfig, train

torch.set_num_threads(1)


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


def test_the_kept_training_rows_give_the_batches_standardised_each_epoch_bit_for_bit() -> None:
    """Small training sets are standardised once and kept (``TrainingRows``); large ones a block
    at a time every epoch: the batches, so the trained weights, are the same bits."""
    from racer5.learn.train import TrainingRows, fit_scales

    data = synthetic_dataset(5000)
    rows = np.random.default_rng(1).permutation(len(data))[:3700]  # unsorted, with gaps
    scalers, _ = fit_scales(data, data.y, rows, True)
    kept, streamed = (TrainingRows(scalers, data.x, data.y, rows, keep=k) for k in (True, False))
    assert kept.kept is not None and streamed.kept is None
    perm = torch.randperm(len(rows), generator=torch.Generator().manual_seed(3))
    pairs = list(zip(kept.batches(perm, 256), streamed.batches(perm, 256), strict=True))
    assert len(pairs) == -(-len(rows) // 256) and len(pairs[-1][0][0]) == len(rows) % 256
    for (xa, ya), (xb, yb) in pairs:
        assert torch.equal(xa, xb) and torch.equal(ya, yb)
    first = pairs[0][0][0][0].numpy()
    np.testing.assert_allclose(first, scalers.x.transform(data.x[rows[perm[:1].numpy()]])[0], rtol=1e-6)
