"""The HDF5 log format (schema 2; see docs/hdf5-format.md): writing shards, merging, reading.

A log holds one row per sample. Measured channels (what a learner sees) sit at the root,
the exact truth under ``truth/``, the reference under ``reference/``, and per-sample labels
(``episode``, ``segment``, ``moving_joint``, ``speed_level``). Root attributes make the file
self-describing: the exact MJCF, the resolved configuration, the seed and versions.

A directory of ``*.h5`` shards reads as one log (:func:`read_log`).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import mujoco
import numpy as np

from racer5 import __version__
from racer5.acquisition.files import atomic_output
from racer5.acquisition.schema import BY_NAME, CHANNELS, names
from racer5.config import JOINT_NAMES
from racer5.errors import UserError

SCHEMA_VERSION = 2  # what this racer5 writes
READABLE_SCHEMAS = (1, 2)  # 2 changed meanings, not layout (docs/hdf5-format.md): 1 reads as before
FORMAT = "racer5-log"

# Every list below is derived from the one channel table (racer5.acquisition.schema).
MEASURED = names("measured")
TRUTH = names("truth")
REFERENCE = names("reference")
JOINT_CHANNELS = MEASURED + TRUTH + REFERENCE
LABELS = {c.name: c.dtype for c in CHANNELS if c.kind == "label"}
FLAGS = names("flag")
REQUIRED = ("time", *MEASURED, *LABELS)
CHUNK_ROWS = 8192
# Datasets stored chunked but *not* compressed: full-precision float64 signals whose low bits
# are noise. Measured on the demo sweep, shuffle + LZF shrinks these by 4% to 55% (ratio 1.04
# to 1.55) for about 110 ms per 12 MB each, the largest cost of writing a log. The rest (labels,
# flags, time, references, the deadzone and saturation parts) shrinks 2.3x to 87x and is compressed.
INCOMPRESSIBLE = frozenset(c.name for c in CHANNELS if not c.compressed)


class LogError(UserError, ValueError):
    """A file is not a readable racer5 log. The message is one line."""


def sweep_id(config_json: str, mjcf: str) -> str:
    """Identity of a sweep's content: its resolved config and model."""
    return hashlib.sha256((config_json + "\0" + mjcf).encode()).hexdigest()[:16]


def root_attributes(config_json: str, mjcf: str, seed: int) -> dict[str, Any]:
    config = json.loads(config_json)
    return {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "mjcf": mjcf,
        "config": config_json,
        "seed": seed,
        "protocol": config["protocol"],
        "mode": config["mode"],
        "sample_period": config["sample_period"],
        "joint_names": json.dumps(list(JOINT_NAMES)),
        "joint_groups": json.dumps(config["joint_groups"]),
        "sweep_id": sweep_id(config_json, mjcf),
        "racer5_version": __version__,
        "mujoco_version": mujoco.__version__,
    }


def write_log(
    path: Path,
    attrs: Mapping[str, Any],
    columns: Mapping[str, np.ndarray | Callable[[], np.ndarray]],
    episodes: Mapping[str, np.ndarray],
    *,
    compress: bool = True,
    n_samples: int | None = None,
) -> None:
    """Write a complete log atomically: to ``path``.tmp-PID, then rename.

    A column may be a function returning the array, called when that dataset is written, so a
    large log is assembled one dataset at a time (then pass ``n_samples``).
    """
    with atomic_output(path) as tmp, h5py.File(tmp, "w") as f:
        for k, v in attrs.items():
            f.attrs[k] = v
        f.attrs["created"] = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
        time = columns["time"]
        f.attrs["n_samples"] = n_samples if n_samples is not None else len(time() if callable(time) else time)
        f.attrs["n_episodes"] = len(episodes["index"])
        for name, data in columns.items():
            _dataset(f, name, data() if callable(data) else data, compress)
        for name, data in episodes.items():
            f.create_dataset(f"episodes/{name}", data=data)


def _dataset(f: h5py.File, name: str, data: np.ndarray, compress: bool) -> None:
    rows = max(1, min(CHUNK_ROWS, len(data)))
    chunks = (rows, *data.shape[1:])
    opts: dict[str, Any] = {"compression": "lzf", "shuffle": True} if compress and name not in INCOMPRESSIBLE else {}
    dataset = f.create_dataset(name, data=data, chunks=chunks, **opts)
    channel = BY_NAME.get(name)
    if channel is not None:  # self-describing: units, and the column order of per-joint channels
        dataset.attrs["units"] = channel.units
        if channel.per_joint:
            dataset.attrs["joint_names"] = list(JOINT_NAMES[: data.shape[1]])


@dataclass
class Log:
    """A log in memory: attributes, columns (name -> array) and the episode table."""

    attrs: dict[str, Any]
    columns: dict[str, np.ndarray]
    episodes: dict[str, np.ndarray]
    path: str

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def __len__(self) -> int:
        return len(self.columns["time"])

    @property
    def config(self) -> dict[str, Any]:
        return json.loads(self.attrs["config"])

    def to_dataframe(self, channels: Sequence[str] | None = None) -> Any:
        """One row per sample, a named column per channel and joint, units in ``.attrs["units"]``
        (:mod:`racer5.acquisition.export`)."""
        from racer5.acquisition.export import dataframe

        return dataframe(self, channels)

    @property
    def joint_groups(self) -> list[list[int]]:
        """0-based joint groups, from the log's own configuration."""
        return [[j - 1 for j in g] for g in json.loads(self.attrs["joint_groups"])]


def read_log(path: str | Path, channels: Iterable[str] | None = None) -> Log:
    """Read a log file, or a directory of shards as one log. Raises LogError on bad input."""
    p = Path(path)
    if p.is_dir():
        shards = sorted(p.glob("*.h5"))
        if not shards:
            raise LogError(f"{p}: directory holds no *.h5 shards")
        return _concat([_read_file(s, channels) for s in shards], str(p))
    if not p.exists():
        raise LogError(f"{p}: no such file or directory")
    return _read_file(p, channels)


def _read_file(path: Path, channels: Iterable[str] | None) -> Log:
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        reason = str(exc).split("(")[0].strip() or "unreadable"
        raise LogError(f"{path}: not an HDF5 file or truncated ({reason})") from None
    with f:
        attrs = {k: _attr(v) for k, v in f.attrs.items()}
        if attrs.get("format") != FORMAT:
            raise LogError(f"{path}: not a racer5 log (no format='{FORMAT}' attribute)")
        version = attrs.get("schema_version")
        if version not in READABLE_SCHEMAS:
            readable = " and ".join(str(v) for v in READABLE_SCHEMAS)
            raise LogError(f"{path}: schema version {version}, this racer5 reads versions {readable}")
        for name in ("mjcf", "config", "joint_groups"):
            if name not in attrs:
                raise LogError(f"{path}: missing root attribute '{name}'")
        wanted = list(channels) if channels is not None else _all_datasets(f)
        for name in dict.fromkeys([*REQUIRED, *wanted]):
            if name not in f:
                raise LogError(f"{path}: missing dataset '{name}'")
        n = f["time"].shape[0]
        columns: dict[str, np.ndarray] = {}
        for name in dict.fromkeys(["time", *LABELS, *wanted]):
            ds = f[name]
            expected = (n, len(JOINT_NAMES)) if name in JOINT_CHANNELS or name in FLAGS else (n,)
            if ds.shape != expected:
                raise LogError(f"{path}: dataset '{name}' has shape {ds.shape}, expected {expected}")
            try:
                columns[name] = ds[()]
            except OSError:
                raise LogError(f"{path}: dataset '{name}' is truncated or corrupt") from None
        episodes = {k: f[f"episodes/{k}"][()] for k in f.get("episodes", {})}
    return Log(attrs, columns, episodes, str(path))


def _all_datasets(f: h5py.File) -> list[str]:
    names: list[str] = []
    f.visititems(
        lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) and not n.startswith("episodes/") else None
    )
    return names


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _concat(parts: Sequence[Log], path: str) -> Log:
    """Shards of one sweep merge by episode; shards of different sweeps are appended."""
    keys = set(parts[0].columns)
    for p in parts[1:]:
        if set(p.columns) != keys:
            raise LogError(f"{p.path}: datasets differ from {parts[0].path}")
        if p.attrs["joint_groups"] != parts[0].attrs["joint_groups"]:
            raise LogError(f"{p.path}: joint groups differ from {parts[0].path}")
    same_sweep = len({p.attrs.get("sweep_id") for p in parts}) == 1
    offset = 0
    columns: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    for p in parts:
        episode = p.columns["episode"] + (0 if same_sweep else offset)
        offset = int(episode.max()) + 1 if len(episode) else offset
        for k in keys:
            columns[k].append(episode if k == "episode" else p.columns[k])
    merged = {k: np.concatenate(v) for k, v in columns.items()}
    if same_sweep:
        order = np.argsort(merged["episode"], kind="stable")
        merged = {k: v[order] for k, v in merged.items()}
    attrs = dict(parts[0].attrs)
    attrs["n_samples"] = len(merged["time"])
    return Log(attrs, merged, {}, path)
