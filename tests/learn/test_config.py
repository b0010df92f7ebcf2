"""One config system for training and tuning: defaults < file < flags, resolved and typed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from racer5.config import ConfigError
from racer5.learn.config import (
    ARCHITECTURES,
    OPTIMIZER_NAMES,
    TrainConfig,
    TuneConfig,
    config_dict,
    load_train_config,
    load_tune_config,
    train_config_from_mapping,
)
from racer5.learn.errors import LearnError


def test_the_config_module_names_what_the_models_and_optimizers_build() -> None:
    from racer5.learn.config import ACTIVATIONS as NAMED
    from racer5.learn.train import OPTIMIZERS
    from racer5.models import ARCHITECTURES as BUILT
    from racer5.models.architectures import ACTIVATIONS

    assert ARCHITECTURES == BUILT and set(OPTIMIZER_NAMES) == set(OPTIMIZERS) and set(NAMED) == set(ACTIVATIONS)


def test_file_overrides_defaults_and_flags_override_the_file(tmp_path: Path) -> None:
    cfg = tmp_path / "train.toml"
    cfg.write_text('epochs = 3\nlr = 0.01\narch = "cascade"\n[features]\ninputs = "truth"\n')
    from_file = load_train_config(cfg)
    assert (from_file.epochs, from_file.lr, from_file.arch, from_file.features.inputs) == (3, 0.01, "cascade", "truth")
    assert from_file.batch_size == TrainConfig().batch_size  # untouched: the default
    flagged = load_train_config(cfg, {"epochs": 7, "features": {"targets": "truth"}})
    assert flagged.epochs == 7 and flagged.lr == 0.01 and flagged.features.inputs == "truth"
    assert flagged.features.targets == "truth"


def test_a_saved_config_reads_back_equal() -> None:
    config = TrainConfig(arch="multiple", hidden=((5,), (15, 15), (30,)), epochs=4, prior="identified")
    assert train_config_from_mapping(json.loads(json.dumps(config_dict(config)))) == config
    tune = TuneConfig(arch="cascade", trials=3, base=config)
    assert load_tune_config(None, json.loads(json.dumps(config_dict(tune)))) == tune


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("epochs = 0\n", "epochs: 0 must be >= 1"),
        ('activation = "swish"\n', "activation: 'swish' is not one of"),
        ("epoch = 3\n", "epoch: unknown field"),
        ("lr = nan\n", "lr: nan is not a finite number"),
        ('[features]\ninputs = "both"\n', "inputs: 'both' is not one of"),
        ("epochs = [\n", "malformed TOML"),
    ],
)
def test_a_bad_file_is_one_line_naming_the_field(tmp_path: Path, text: str, message: str) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    with pytest.raises((ConfigError, LearnError)) as err:
        load_train_config(cfg)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_train_and_tune_take_a_config_file_on_the_command_line(racer5, smoke_log: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "train.toml"
    cfg.write_text('epochs = 2\narch = "multiple"\nbatch_size = 64\n')
    r = racer5("train", "--data", str(smoke_log), "--config", str(cfg), "--epochs", "1", "--out", str(tmp_path / "m"),
               "--json")  # fmt: skip
    assert r.returncode == 0, r.stderr
    saved = json.loads((tmp_path / "m" / "metrics.json").read_text())
    assert saved["train_config"]["epochs"] == 1 and saved["train_config"]["arch"] == "multiple"
    assert saved["train_config"]["batch_size"] == 64
    assert saved["train_config"]["hidden"] == [[5], [15], [30]]  # resolved, not null
    from racer5.learn.checkpoint import TorquePredictor

    typed = TorquePredictor.load(tmp_path / "m").config
    assert isinstance(typed, TrainConfig) and typed.hidden == ((5,), (15,), (30,)) and typed.batch_size == 64
    tune_cfg = tmp_path / "tune.toml"
    tune_cfg.write_text('trials = 2\narch = "single"\n[base]\nepochs = 1\n[space]\nhidden_min = 8\nhidden_max = 12\n')
    t = racer5("tune", "--data", str(smoke_log), "--config", str(tune_cfg), "--out", str(tmp_path / "t"), "--json")
    assert t.returncode == 0, t.stderr
    summary = json.loads(t.stdout)
    assert summary["trials"]["complete"] + summary["trials"]["pruned"] == 2
    assert 8 <= summary["best_params"]["hidden_0"] <= 12
