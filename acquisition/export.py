"""Logs as tables: one row per sample, named columns with units, for pandas, Parquet and CSV.

A per-joint channel ``C`` becomes one column per joint, ``C/joint_1`` ... (the log's joint names);
labels and ``time`` keep their names. Units travel in ``DataFrame.attrs["units"]`` and, in a
Parquet file, in its schema metadata (``racer5`` key: units, sweep_id, schema version).

>>> df = read_log("sweep.h5").to_dataframe()            # doctest: +SKIP
>>> df["truth/tau_gravity/joint_2"].describe()           # doctest: +SKIP
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from racer5.acquisition.files import atomic_output
from racer5.acquisition.log import Log, LogError, read_log

FORMATS = ("parquet", "csv")


def dataframe(log: Log, channels: Sequence[str] | None = None) -> Any:
    """The log (or the named channels of it) as a pandas DataFrame, one row per sample
    (:meth:`Log.to_dataframe`)."""
    return log.to_dataframe(channels)


def export_table(log_path: str | Path, out: str | Path, fmt: str, channels: Sequence[str] | None = None) -> int:
    """Write the log as a Parquet or CSV table (atomically); returns the number of rows."""
    if fmt not in FORMATS:
        raise LogError(f"format: {fmt!r} is not one of {', '.join(FORMATS)}")
    log = read_log(log_path, channels=channels)
    df = dataframe(log, channels)
    out = Path(out)
    with atomic_output(out) as tmp:
        if fmt == "csv":
            df.to_csv(tmp, index=False)
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.Table.from_pandas(df, preserve_index=False)
            meta = {
                "units": df.attrs["units"],
                "sweep_id": df.attrs["sweep_id"],
                "schema_version": log.attrs.get("schema_version"),
                "joint_names": df.attrs["joint_names"],
            }
            table = table.replace_schema_metadata({**(table.schema.metadata or {}), b"racer5": json.dumps(meta)})
            pq.write_table(table, tmp)
    return len(df)
