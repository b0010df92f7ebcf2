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


def test_training_holds_float32_learner_columns_and_never_reads_the_deferred_ones(
    smoke_log: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The memory contract (benchmarks/scaling.py measures it): the network's columns are the
    log's values in float32; the float64 joint state, the clock and the delivered torque are read
    only when used, and scoring reads the delivered torque for the test rows alone (where it is
    larger than _READ_WHOLE: here, every log is)."""
    from racer5.acquisition.log import read_log
    from racer5.learn import data as data_module
    from racer5.learn.data import Deferred

    monkeypatch.setattr(data_module, "_READ_WHOLE", 0)

    log = read_log(smoke_log)
    data = load_dataset(str(smoke_log))
    assert data.x.dtype == data.y.dtype == data.y_truth.dtype == np.float32
    np.testing.assert_array_equal(data.y, log["tau"].astype(np.float32))
    np.testing.assert_array_equal(data.x[:, data.input_names.index("qd3")], log["qd"][:, 2].astype(np.float32))
    deferred = ("_state", "_time", "_y_delivered")
    assert all(isinstance(data.__dict__[k], Deferred) for k in deferred)
    result = train(data, TrainConfig(arch="single", hidden=((8,),), epochs=1))
    assert all(isinstance(data.__dict__[k], Deferred) for k in deferred)  # scored without reading them whole
    assert np.isfinite(result.metrics["nmse_delivered"]["tau2"])
    delivered = (log["truth/tau"] - log["truth/tau_deadzone"]).astype(np.float32)
    rows = np.random.default_rng(1).choice(len(data), 500, replace=False)  # unsorted
    np.testing.assert_allclose(data.rows_of("y_delivered", rows), delivered[rows], rtol=0, atol=1e-5)
    assert isinstance(data.__dict__["_y_delivered"], Deferred)
    np.testing.assert_allclose(data.y_delivered, delivered, rtol=0, atol=1e-5)  # read whole on first use
    assert not isinstance(data.__dict__["_y_delivered"], Deferred)
    np.testing.assert_array_equal(data.state, np.stack([log["q"], log["qd"], log["qdd"]], axis=1))  # float64
    np.testing.assert_array_equal(data.time, log["time"])


def test_log_take_reads_rows_across_blocks(smoke_log: Path) -> None:
    from racer5.acquisition.log import read_log

    full = read_log(smoke_log)["truth/tau"]
    lazy = read_log(smoke_log, lazy=True)
    rng = np.random.default_rng(2)
    for rows in (np.sort(rng.choice(len(full), 300, replace=False)), np.array([], dtype=np.int64), np.array([0, 5])):
        got = lazy.columns.take("truth/tau", [1, 4], np.float64, rows, block=97)  # type: ignore[attr-defined]
        np.testing.assert_array_equal(got, full[rows][:, [1, 4]])
    np.testing.assert_array_equal(lazy.take("truth/tau", None, np.float32), full.astype(np.float32))


def test_streamed_metrics_equal_the_textbook_formulas() -> None:
    from racer5.learn.metrics import SPEED_BINS, error_metrics

    rng = np.random.default_rng(3)
    n, names = 200_003, ["tau1", "tau2"]  # several blocks and a ragged last one
    truth = rng.normal(40, 5, (n, 2))
    y, pred = truth + rng.normal(0, 0.5, (n, 2)), truth + rng.normal(0, 1.0, (n, 2))
    speed, scale = rng.uniform(0, 1, n), np.array([2.0, 3.0])
    m = error_metrics(pred, y, truth, scale, speed, names)
    assert m["test_mse"] == pytest.approx(np.mean(((pred - y) / scale) ** 2), rel=1e-12)
    assert m["nmse_truth"]["tau2"] == pytest.approx(np.mean((pred - truth)[:, 1] ** 2) / truth[:, 1].var(), rel=1e-12)
    assert m["noise_rmse_nm"]["tau1"] == pytest.approx(np.sqrt(np.mean((y - truth)[:, 0] ** 2)), rel=1e-12)
    label, lo, hi = SPEED_BINS[1]
    sel = (speed >= lo) & (speed < hi)
    assert m["by_speed"][label]["n"] == int(sel.sum())
    want = np.sqrt(np.mean((pred - truth)[sel, 0] ** 2))
    assert m["by_speed"][label]["rmse_truth_nm"]["tau1"] == pytest.approx(want, rel=1e-12)


def test_log_blocks_stream_every_row(smoke_log: Path) -> None:
    from racer5.acquisition.log import read_log

    full = read_log(smoke_log)
    names = ["q", "truth/tau", "episode"]
    for log in (read_log(smoke_log, lazy=True), full):
        starts, pieces = [], {n: [] for n in names}
        for start, block in log.blocks(names, rows=1000):  # several blocks and a ragged last one
            starts.append(start)
            for n in names:
                pieces[n].append(block[n])
        assert starts == list(range(0, len(full), 1000))
        for n in names:
            np.testing.assert_array_equal(np.concatenate(pieces[n]), full[n])


def test_a_log_changed_after_loading_is_refused_when_a_deferred_column_is_read(
    smoke_log: Path, synthetic_log, tmp_path: Path
) -> None:
    import shutil

    from racer5.learn.errors import LearnError

    path = tmp_path / "mine.h5"
    shutil.copy(smoke_log, path)
    data = load_dataset(str(path))
    shutil.copy(synthetic_log(), path)  # another log under the same name
    with pytest.raises(LearnError, match="the log changed since it was loaded"):
        _ = data.state
    path.unlink()
    with pytest.raises(LearnError, match="no such file"):
        _ = data.time


def test_a_large_datasets_state_and_parts_are_read_for_the_rows_asked_and_never_whole(
    smoke_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Above _READ_WHOLE (here 0) the float64 joint state and the truth's parts are read for the
    rows a caller asks (in any order, across logs) and never kept whole: a hybrid trains, the
    physics parts are scored and the numbers equal those from the arrays read whole."""
    import shutil

    from racer5.acquisition.log import read_log
    from racer5.learn import data as data_module
    from racer5.learn.data import PARTS, Deferred
    from racer5.learn.metrics import component_nmse
    from racer5.learn.physics import oracle_from_log

    second = tmp_path / "second.h5"
    shutil.copy(smoke_log, second)
    paths = [str(smoke_log), str(second)]
    whole = load_dataset(paths, parts=True)  # the default threshold: these logs are read whole
    log = read_log(smoke_log)
    n = len(log["q"])
    monkeypatch.setattr(data_module, "_READ_WHOLE", 0)
    data = load_dataset(paths, parts=True)
    rows = np.random.default_rng(4).choice(len(data), 700, replace=False)  # unsorted, in both logs
    assert (rows < n).any() and (rows >= n).any()
    state = np.stack([log["q"], log["qd"], log["qdd"]], axis=1)
    np.testing.assert_array_equal(data.joint_state(rows), np.concatenate([state, state])[rows])
    parts = data.parts_of(rows)
    assert parts is not None and set(parts) == set(PARTS)
    for p in PARTS:
        np.testing.assert_array_equal(parts[p], np.concatenate([log[f"truth/tau_{p}"]] * 2)[rows])
    oracle = oracle_from_log(data.attrs)
    variance = np.ones(len(data.target_names))
    sorted_rows = np.sort(rows)
    got = component_nmse(oracle, data, sorted_rows, variance)
    want = component_nmse(oracle, whole, sorted_rows, variance)
    assert got is not None and want is not None
    for p in PARTS:
        assert got[p] == pytest.approx(want[p], rel=1e-12, abs=1e-15)
    hybrid = train(data, TrainConfig(arch="cascade", prior="identified", epochs=1))
    reference = train(whole, TrainConfig(arch="cascade", prior="identified", epochs=1))
    assert hybrid.metrics["test_mse"] == reference.metrics["test_mse"]  # the same numbers
    assert isinstance(data.__dict__["_state"], Deferred) and isinstance(data.__dict__["_truth_parts"], Deferred)
