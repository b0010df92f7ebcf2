"""Logs as tables: Parquet and CSV that pandas reads back to the same numbers, with units."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from racer5.acquisition.log import LogError, read_log


def test_to_dataframe_has_a_named_column_per_channel_and_joint(smoke_log: Path) -> None:
    log = read_log(smoke_log)
    df = log.to_dataframe()
    assert len(df) == len(log)
    np.testing.assert_array_equal(df["truth/tau_gravity/joint_2"].to_numpy(), log["truth/tau_gravity"][:, 1])
    np.testing.assert_array_equal(df["moving_joint"].to_numpy(), log["moving_joint"])
    assert df.attrs["units"]["qd/joint_3"] == "rad/s" and df.attrs["units"]["time"] == "s"


def test_parquet_round_trip_keeps_every_bit_and_the_units(racer5, smoke_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "sweep.parquet"
    r = racer5("export", str(smoke_log), "--out", str(out))
    assert r.returncode == 0, r.stderr
    df, log = pd.read_parquet(out), read_log(smoke_log)
    for channel in ("q", "truth/tau", "reference/qdd"):
        got = df[[f"{channel}/joint_{j}" for j in range(1, 7)]].to_numpy()
        np.testing.assert_array_equal(got, log[channel])
    meta = json.loads(pq.read_schema(out).metadata[b"racer5"])
    assert meta["units"]["tau/joint_1"] == "N m" and meta["sweep_id"] == log.attrs["sweep_id"]


def test_csv_by_extension_with_chosen_channels(racer5, smoke_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "part.csv"
    r = racer5("export", str(smoke_log), "--out", str(out), "--channels", "time", "q", "moving_joint")
    assert r.returncode == 0, r.stderr
    df = pd.read_csv(out)
    assert list(df.columns) == ["time", *(f"q/joint_{j}" for j in range(1, 7)), "moving_joint"]
    np.testing.assert_allclose(df["q/joint_2"].to_numpy(), read_log(smoke_log)["q"][:, 1], rtol=0, atol=1e-15)


def test_an_unknown_channel_or_the_input_as_output_is_one_line(racer5, smoke_log: Path, tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no channel 'nope'"):
        read_log(smoke_log).to_dataframe(["nope"])
    r = racer5("export", str(smoke_log), "--out", str(smoke_log), "--force")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "is an input" in r.stderr
