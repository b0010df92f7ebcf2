"""Datasets: features, joint groups from the log, splits, bad logs refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from racer5.learn.data import FeatureSpec, load_dataset, routing, split
from racer5.learn.train import TrainConfig, train

torch.set_num_threads(1)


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
        (_nan, "dataset 'qd' holds 1 NaN or inf values (first at row 5)"),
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
