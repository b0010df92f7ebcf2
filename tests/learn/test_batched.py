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
