"""Networks trained side by side (learn/batched.py) train as they would alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from racer5.learn.batched import train_side_by_side
from racer5.learn.config import TrainConfig
from racer5.learn.data import load_dataset
from racer5.learn.errors import LearnError
from racer5.learn.train import train

TRIALS = [((30,), 1e-3, "adam"), ((12,), 3e-3, "rmsprop"), ((45,), 1e-2, "sgd")]  # a search's trials


@pytest.mark.parametrize("arch", ["single", "multiple", "cascade"])
def test_side_by_side_equals_alone(arch: str, smoke_log: Path) -> None:
    data = load_dataset(str(smoke_log))
    groups = 1 if arch == "single" else 3
    configs = [TrainConfig(arch=arch, epochs=3, hidden=(h,) * groups, lr=lr, optimizer=o) for h, lr, o in TRIALS]
    alone = [train(data, c) for c in configs]
    side = train_side_by_side(data, configs)
    for a, b in zip(alone, side, strict=True):
        assert b.config == a.config and b.arch_kwargs == a.arch_kwargs  # each at its own size
        np.testing.assert_allclose(b.history["train_loss"][0], a.history["train_loss"][0], rtol=1e-5)
        np.testing.assert_allclose(b.history["train_loss"], a.history["train_loss"], rtol=1e-4)
        assert b.metrics["test_mse"] == pytest.approx(a.metrics["test_mse"], rel=1e-4)
        assert sum(p.numel() for p in b.model.parameters()) == a.metrics["n_parameters"]
        rows = np.arange(0, len(data), 97)
        np.testing.assert_allclose(b.predict(rows), a.predict(rows), rtol=1e-3, atol=1e-3)


def test_side_by_side_refuses_what_cannot_share_a_pass(smoke_log: Path) -> None:
    data = load_dataset(str(smoke_log))
    base = TrainConfig(arch="single", epochs=1)
    for other, message in [
        (TrainConfig(arch="cascade", epochs=1), "differ in arch"),
        (TrainConfig(arch="single", epochs=2), "differ in epochs"),
        (TrainConfig(arch="single", epochs=1, hidden=((30, 30),)), "number of layers"),
        (TrainConfig(arch="single", epochs=1, dropout=0.1), "differ in dropout"),
    ]:
        with pytest.raises(LearnError, match=message):
            train_side_by_side(data, [base, other])
    with pytest.raises(LearnError, match="dropout > 0"):
        train_side_by_side(data, [TrainConfig(arch="single", epochs=1, dropout=0.1)])
    assert train_side_by_side(data, []) == []


def test_the_losses_asked_are_the_only_ones_computed_and_the_weights_do_not_change(smoke_log: Path) -> None:
    """A search reads only its objective's loss each epoch (``losses=("val",)``): the other
    split's pass is skipped, and the networks, their final test metrics and the losses kept are
    those of a run that computes both, alone or side by side."""
    data = load_dataset(str(smoke_log))
    configs = [TrainConfig(arch="single", epochs=2, hidden=(h,), lr=lr, optimizer=o) for h, lr, o in TRIALS]
    full = train(data, configs[0])
    val_only = train(data, configs[0], losses=("val",))
    assert len(val_only.history["val_loss"]) == 2 and val_only.history["test_loss"] == []
    assert val_only.history["val_loss"] == full.history["val_loss"]
    assert val_only.history["train_loss"] == full.history["train_loss"]
    assert val_only.metrics["test_mse"] == full.metrics["test_mse"]  # the same weights
    assert np.isnan(val_only.metrics["average_test_mse"])  # it needs every epoch's test loss
    side_full = train_side_by_side(data, configs)
    side_test = train_side_by_side(data, configs, losses=("test",))
    for a, b in zip(side_full, side_test, strict=True):
        assert b.history["val_loss"] == [] and b.history["test_loss"] == a.history["test_loss"]
        assert b.metrics["test_mse"] == a.metrics["test_mse"]
    # an epoch's loss on the kept (standardised once) inputs is the one computed afresh
    np.testing.assert_allclose(side_full[0].history["val_loss"], full.history["val_loss"], rtol=1e-5)
    # early stopping reads the validation loss, asked for or not
    stopped = train(data, TrainConfig(arch="single", epochs=2, patience=1), losses=("test",))
    assert len(stopped.history["val_loss"]) == len(stopped.history["train_loss"])
    with pytest.raises(LearnError, match="losses: train not one of val, test"):
        train(data, configs[0], losses=("train",))


def test_several_networks_test_metrics_in_one_pass_are_each_ones_own(smoke_log: Path) -> None:
    """evaluate_many (a side-by-side run's test metrics, one pass over the test rows) gives each
    network what evaluate gives it alone, every figure bit for bit, truth and delivered too."""
    from racer5.learn.train import evaluate, evaluate_many

    data = load_dataset(str(smoke_log))
    results = [
        train(data, TrainConfig(arch="cascade", epochs=1, hidden=((h,),) * 3, lr=lr))
        for h, lr in ((8, 1e-3), (20, 3e-3))
    ]
    r0 = results[0]
    rows = r0.split.test
    together = evaluate_many([r.model for r in results], r0.scalers, r0.eval_scale, data, rows)
    for r, metrics in zip(results, together, strict=True):
        alone = evaluate(r.model, r0.scalers, r0.eval_scale, data, rows)
        assert metrics == alone and "nmse_truth" in alone and "nmse_delivered" in alone
    assert together[0]["test_mse"] != together[1]["test_mse"]


def test_adams_fused_step_and_its_formula_train_the_same_networks(smoke_log: Path, monkeypatch) -> None:
    """Side by side, Adam's rows step through torch's fused kernel (a unit rate, then each
    network's); where torch has no such kernel, through the formula: the same training."""
    from racer5.learn.backprop import FusedAdam

    data = load_dataset(str(smoke_log))
    configs = [
        TrainConfig(arch="single", epochs=2, hidden=((h,),), lr=lr, optimizer="adam")
        for h, lr in ((9, 1e-3), (30, 1e-2))
    ]
    fused = train_side_by_side(data, configs)
    monkeypatch.setattr(FusedAdam, "available", staticmethod(lambda: False))
    formula = train_side_by_side(data, configs)
    for a, b in zip(fused, formula, strict=True):
        np.testing.assert_allclose(b.history["train_loss"], a.history["train_loss"], rtol=1e-5)
        assert b.metrics["test_mse"] == pytest.approx(a.metrics["test_mse"], rel=1e-5)
