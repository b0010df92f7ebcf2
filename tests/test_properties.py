"""Property-based tests (Hypothesis) of what reads a user's input: the config loaders, the
importer's column parsing, the log reader's validation, the checkpoint loader.

The property is the same everywhere (issue 28's "one check for every number"): any input either
loads as a valid object or raises the library's own one-line error (a :class:`UserError`); no
other exception, and nothing that loads holds a number its readers would refuse. The budget is
bounded for CI (a few dozen examples each, derandomized so a run is reproducible, no example
database written to the working tree): a few seconds in all.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from racer5.errors import UserError

BUDGET = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

# Numbers a hostile or careless file holds: the edges of float and int, NaN, inf, huge and tiny.
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1e308, 1e10, 1e11, math.nan, math.inf, -math.inf]),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([0, -1, 1, 2**63, -(2**63), 2**64]),
)
SCALARS = st.one_of(NUMBERS, st.booleans(), st.text(max_size=12), st.none())
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=8,
)


def _toml_value(v: Any) -> str:
    """A value as TOML text (NaN and inf as TOML spells them; None has no TOML: an empty string)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return json.dumps("" if v is None else v)


# --- config loaders ------------------------------------------------------------------------------

TRAIN_FIELDS = ["epochs", "lr", "dropout", "batch_size", "test_fraction", "val_fraction", "patience", "seed",
                "hidden", "split", "arch", "prior", "features"]  # fmt: skip
SWEEP_KEYS = ["seed", "sample_period", "payload_kg", "speed_levels", "acceleration_fraction", "dwell",
              "configurations", "batch_size", "robot_time_s", "grid.joint_1.initial", "grid.joint_1.final",
              "grid.joint_1.step", "grid.joint_2", "limits", "effects"]  # fmt: skip


@BUDGET
@given(st.dictionaries(st.sampled_from(TRAIN_FIELDS), VALUES, max_size=3))
def test_a_train_config_loads_or_is_one_user_error(fields) -> None:
    from racer5.learn.config import TrainConfig, load_train_config

    try:
        config = load_train_config(None, fields)
    except UserError as exc:
        assert "\n" not in str(exc) and str(exc)
        return
    assert isinstance(config, TrainConfig)
    assert math.isfinite(config.lr) and config.lr > 0 and config.epochs >= 1 and 0 <= config.test_fraction < 1


@BUDGET
@given(st.dictionaries(st.sampled_from(SWEEP_KEYS), VALUES, max_size=3))
def test_a_sweep_config_file_loads_or_is_one_user_error(tmp_path_factory, fields) -> None:
    from racer5.acquisition.config import SweepConfig, load_config

    path = tmp_path_factory.mktemp("toml") / "c.toml"
    path.write_text("".join(f"{k} = {_toml_value(v)}\n" for k, v in fields.items()))
    try:
        config = load_config(path, preset="smoke")
    except UserError as exc:
        assert "\n" not in str(exc) and str(exc)
        return
    assert isinstance(config, SweepConfig)
    assert math.isfinite(config.sample_period) and config.sample_period > 0 and 0 <= config.seed < 2**63


@BUDGET
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_any_bytes_as_a_config_file_are_a_table_or_one_error(tmp_path_factory, data) -> None:
    from racer5.config import read_toml

    path = tmp_path_factory.mktemp("raw") / "c.toml"
    path.write_bytes(data)
    try:
        assert isinstance(read_toml(path), dict)
    except UserError as exc:
        assert "\n" not in str(exc)


# --- the importer's column parsing ---------------------------------------------------------------

PATTERN_TEXT = st.text(alphabet="qtau_*?[]|:0123456789=,; ", max_size=16)


@BUDGET
@given(st.lists(PATTERN_TEXT, max_size=3), PATTERN_TEXT)
def test_map_and_group_flags_parse_or_are_one_error(maps, groups) -> None:
    from racer5.acquisition.importer import ImportConfig, match, parse_groups, parse_mapping
    from racer5.acquisition.sources import Table

    table = Table({n: np.zeros(3) for n in ["time", "q_1", "q_2", "tau_1", "tau_2", "x"]}, "t.csv")
    try:
        mapping = parse_mapping(maps)
        parsed = parse_groups(groups or None)
        ImportConfig(mapping=mapping, groups=parsed)
    except UserError:
        return
    for pattern in mapping.values():
        assert set(match(table, pattern)) <= set(table.columns)  # a pattern picks only columns that are there
    if parsed is not None:
        assert all(isinstance(j, int) for g in parsed for j in g)


@BUDGET
@given(
    st.lists(st.sampled_from(["time", "q_1", "q_2", "tau_1", "tau_2", "qd_1", "tau_1", "current_1", "", "x"]),
             min_size=1, max_size=6),
    st.sampled_from([0, 1, 2]),
    NUMBERS.filter(lambda v: not isinstance(v, int) or abs(v) < 2**1000),
)  # fmt: skip
def test_an_import_writes_only_what_its_readers_read(tmp_path_factory, header, row, value) -> None:
    """A table with any header and one hostile number: refused in one line, or a log that
    read_log reads back with every value finite and within the log's limit."""
    from racer5.acquisition.importer import ImportConfig, import_logs
    from racer5.acquisition.log import MAGNITUDE_LIMIT, read_log

    tmp = tmp_path_factory.mktemp("imp")
    n = 60
    data = np.column_stack([np.arange(n) * 0.01 if h == "time" else np.sin(np.arange(n) * 0.1 * (i + 1))
                            for i, h in enumerate(header)])  # fmt: skip
    data[row, -1] = float(value)
    lines = [",".join(header)] + [",".join(repr(float(v)) for v in r) for r in data]
    (tmp / "a.csv").write_text("\n".join(lines) + "\n")
    out = tmp / "a.h5"
    try:
        import_logs([str(tmp / "a.csv")], out, ImportConfig(), log=lambda line: None)
    except UserError as exc:
        assert "\n" not in str(exc) and not out.exists()
        return
    log = read_log(out)
    for name in ("time", "q", "qd", "qdd", "tau"):
        assert np.all(np.abs(log[name]) <= MAGNITUDE_LIMIT), name


# --- the log reader's validation -----------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory) -> Path:
    """A 2-joint imported log of 80 rows (made once): small enough to copy per example."""
    from racer5.acquisition.importer import ImportConfig, import_logs

    tmp = tmp_path_factory.mktemp("tiny")
    t = np.arange(80) * 0.01
    rows = np.column_stack([t, np.sin(t), np.cos(t), np.sin(2 * t), np.cos(2 * t)])
    lines = ["time,q_1,q_2,tau_1,tau_2"] + [",".join(repr(float(v)) for v in r) for r in rows]
    (tmp / "a.csv").write_text("\n".join(lines) + "\n")
    import_logs([str(tmp / "a.csv")], tmp / "tiny.h5", ImportConfig(), log=lambda line: None)
    return tmp / "tiny.h5"


ATTRIBUTES = ["sample_period", "joint_names", "joint_groups", "config", "protocol", "schema_version", "format",
              "drop_inputs", "mjcf"]  # fmt: skip
ATTRIBUTE_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**62), max_value=2**62),
    st.text(max_size=20),
    st.sampled_from(['["a"]', '["a", "a"]', "[[1], [2]]", "[[1, 2]]", "{}", "[]", "null", "[[1], [3]]", '"x"']),
)


@BUDGET
@given(
    st.lists(st.tuples(st.sampled_from(ATTRIBUTES), ATTRIBUTE_VALUES), max_size=2),
    st.lists(st.tuples(st.sampled_from(["q", "qd", "qdd", "tau", "time"]), st.integers(0, 79), st.integers(0, 1),
                       st.floats(allow_nan=True, allow_infinity=True)), max_size=2),
    st.booleans(),
)  # fmt: skip
def test_a_tampered_log_reads_valid_or_is_one_log_error(tiny_log, tmp_path_factory, attrs, cells, lazy) -> None:
    from racer5.acquisition.log import MAGNITUDE_LIMIT, read_log

    log_path = tmp_path_factory.mktemp("bad") / "bad.h5"
    shutil.copy(tiny_log, log_path)
    with h5py.File(log_path, "r+") as f:
        for name, value in attrs:
            f.attrs[name] = value
        for name, row, col, value in cells:
            data = f[name][()]
            if data.ndim == 2:
                data[row, col] = value
            else:
                data[row] = value
            f[name][...] = data
    try:
        log = read_log(log_path, lazy=lazy)
        values = {name: log[name] for name in ("time", "q", "qd", "qdd", "tau")}
    except UserError as exc:
        assert "\n" not in str(exc) and str(exc)
        return
    for name, a in values.items():
        assert np.all(np.abs(a) <= MAGNITUDE_LIMIT), name
    assert log.attrs["sample_period"] > 0 and len(set(log.joint_names)) == log.n_joints


# --- the checkpoint loader -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_checkpoint(tiny_log, tmp_path_factory) -> Path:
    from racer5 import api

    out = tmp_path_factory.mktemp("ckpt") / "m"
    api.train_model(tiny_log, {"epochs": 1, "batch_size": 16, "split": "sample"}, out)
    return out


PAYLOAD_KEYS = ["arch", "arch_kwargs", "input_names", "target_names", "scalers", "eval_scale", "prior", "state_dict",
                "joint_groups", "joint_names", "train_config", "scaling", "mjcf", "version", "format"]  # fmt: skip
PAYLOAD_VALUES = st.one_of(
    SCALARS,
    st.lists(SCALARS, max_size=4),
    st.dictionaries(st.sampled_from(["x_mean", "x_scale", "n_inputs", "kind", "features", "a"]),
                    st.one_of(SCALARS, st.lists(NUMBERS, max_size=4)), max_size=3),
)  # fmt: skip


@BUDGET
@given(st.sampled_from(PAYLOAD_KEYS), PAYLOAD_VALUES)
def test_a_tampered_checkpoint_loads_or_is_one_learn_error(tiny_checkpoint, tmp_path_factory, key, value) -> None:
    import torch

    from racer5.learn.checkpoint import TorquePredictor

    bad = tmp_path_factory.mktemp("ck") / "m"
    shutil.copytree(tiny_checkpoint, bad)
    payload = torch.load(bad / "model.pt", weights_only=True)
    payload[key] = value
    torch.save(payload, bad / "model.pt")
    try:
        predictor = TorquePredictor.load(bad)
    except UserError as exc:
        assert "\n" not in str(exc) and str(exc)
        return
    q = np.zeros((3, predictor.n_joints))
    torque = predictor.predict(q, q, q)
    assert torque.shape == (3, len(predictor.target_names)) and np.all(np.isfinite(torque))
