"""From logs to arrays: feature selection, splits, standardisation.

:func:`load_dataset` is the one path from logs to arrays (training, prediction, the physics
baselines and the generalisation tests all read through it). Inputs are named ``q{j}``,
``qd{j}``, ``qdd{j}`` for joints j = 1..J (J from the log), targets ``tau{j}``. On a Racer-5
sweep the default drops ``q1``: the base joint's angle cannot change any torque (its axis is
vertical), which leaves 17 inputs; an imported arm keeps every input unless told
(:class:`FeatureSpec`). ``drop_joints=(6,)`` also removes joint 6's inputs and its torque
target (the paper's extra experiment).
"""

from __future__ import annotations

import hashlib
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from racer5.acquisition.log import Log, LogError, read_log
from racer5.learn.config import (
    CHANNELS,
    RACER5_DROP_INPUTS,
    SOURCES,
    SPLITS,
    FeatureSpec,
    _joint_of,
    all_inputs,
    joints_of,
    parse_feature,
)
from racer5.learn.errors import LearnError
from racer5.learn.features import base_columns, check_window, input_matrix
from racer5.learn.scaling import Standardiser
from racer5.sim.parts import MODEL_PARTS as PARTS

__all__ = [
    "CHANNELS",
    "SOURCES",
    "SPLITS",
    "Dataset",
    "FeatureSpec",
    "RowsMemo",
    "Scalers",
    "Split",
    "all_inputs",
    "joints_of",
    "load_dataset",
    "parse_feature",
    "read_logs",
    "routing",
    "split",
]


def routing(spec: FeatureSpec, joint_groups: Sequence[Sequence[int]]) -> tuple[list[list[int]], list[list[int]]]:
    """Column indices of each group's inputs and targets (0-based joint groups; ``spec`` resolved
    for the data, as :attr:`Dataset.spec` is).

    Groups left without a target (all their joints dropped) are removed.
    """
    inputs, targets = spec.input_names(), spec.target_names()
    gi, go = [], []
    for group in joint_groups:
        joints = {j + 1 for j in group}
        outs = [i for i, t in enumerate(targets) if _joint_of(t) in joints]
        if not outs:
            continue
        gi.append([i for i, f in enumerate(inputs) if _joint_of(f) in joints])
        go.append(outs)
    return gi, go


_READ_WHOLE = 64 << 20  # bytes: a deferred column up to this size is read whole when rows of it are asked


class Deferred:
    """A :class:`Dataset` column read from its logs the first time it is used, then kept;
    ``rows(r)`` (if given) reads just rows ``r`` of it instead (:meth:`Dataset.rows_of`)."""

    def __init__(self, load: Callable[[], Any], rows: Callable[[np.ndarray], Any] | None = None) -> None:
        self.load, self.rows = load, rows


class _Column:
    """A :class:`Dataset` field that may hold a :class:`Deferred` (a dataclass descriptor field:
    the dataclass stores and reads it through here, its default is None). Reading it gives an
    array or None (typed Any: a Deferred is never seen outside)."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.slot = "_" + name

    def __get__(self, obj: object, owner: type | None = None) -> Any:
        if obj is None:
            return None  # the field's default
        value = obj.__dict__.get(self.slot)
        if isinstance(value, Deferred):
            value = obj.__dict__[self.slot] = value.load()
        return value

    def __set__(self, obj: object, value: Any) -> None:
        obj.__dict__[self.slot] = value


class RowsMemo:
    """Results computed once per dataset object and set of its rows (a fit on the training rows that
    compare asks for again for its baselines, priors and tables). A weak reference to the dataset
    keeps none alive and tells a reused ``id``; ``kind`` keeps different results of the same rows apart."""

    def __init__(self) -> None:
        self._store: dict[tuple[str, int, str], tuple[weakref.ref, Any]] = {}

    def get(self, data: Dataset, rows: np.ndarray, make: Callable[[], Any], kind: str = "") -> Any:
        """``make()`` for these rows of ``data``, or what it gave the first time."""
        key = (kind, id(data), hashlib.sha1(np.ascontiguousarray(rows, dtype=np.int64).tobytes()).hexdigest())
        cached = self._store.get(key)
        if cached is not None and cached[0]() is data:
            return cached[1]
        value = make()
        for stale in [k for k, (ref, _) in self._store.items() if ref() is None]:
            del self._store[stale]
        self._store[key] = (weakref.ref(data), value)
        return value

    def clear(self) -> None:
        """Forget every result (a benchmark that times the fit itself)."""
        self._store.clear()


@dataclass
class Dataset:
    """A learner's rows. The network's arrays (inputs, targets, the truth it is scored against)
    are float32, as the networks compute; the float64 joint state the physics models need, the
    truth's torque parts, the delivered torque and the clock are read from the logs when first
    used (:class:`Deferred`), so training a network holds 130 bytes per sample (the paper
    preset's 8.3M samples: 1.1 GB) and at most 24 more when it is scored. Where they are large,
    the state and the parts are read for the rows asked (:meth:`joint_state`, :meth:`parts_of`)
    and never whole. A deferred column is read from the files the Dataset was
    loaded from: they must still be there (else a one-line LearnError says which is not)."""

    x: np.ndarray  # (N, F) inputs
    y: np.ndarray  # (N, T) targets, N m
    y_truth: np.ndarray | None  # (N, T) noise-free motor torque, when the log has it
    episode: np.ndarray  # (N,) unique across the logs given
    speed: np.ndarray  # (N,) max |qd| over joints, rad/s (of the truth where known)
    moving_joint: np.ndarray  # (N,)
    input_names: list[str]
    target_names: list[str]
    joint_groups: list[list[int]]  # 0-based: the networks' (the logs' configuration, or FeatureSpec.groups)
    sources: list[str]
    attrs: dict[str, Any]  # the first log's root attributes (mjcf, config): what physics models need
    # (N, 3, J) float64 q, qd, qdd of every joint, from the inputs' source (for physics models)
    state: _Column = _Column()
    # (N, T) what the drive delivered (truth minus the deadzone part), when the log has it
    y_delivered: _Column = _Column()
    speed_level: np.ndarray | None = None  # (N,) where the log has it
    start_table: tuple[np.ndarray, np.ndarray] | None = None  # episode ids (sorted), their start q (E, J)
    joint_names: list[str] = field(default_factory=list)  # the logs' names of joints 1..J
    spec: FeatureSpec = field(default_factory=FeatureSpec)  # the features, resolved for these logs
    # part -> (N, T) float64 truth/tau_PART, where asked and known (read per rows: :meth:`parts_of`)
    truth_parts: _Column = _Column()
    split_column: np.ndarray | None = None  # (N,) a given train/test assignment (0 train, 1 test), if any
    imported: bool = False  # from a user's log (no truth, no sweep protocol)
    time: _Column = _Column()  # (N,) s, each log's own clock
    sweep_groups: list[list[int]] | None = None  # 0-based: the logs' own (their sweep's), whatever the networks use
    # (N,) whether each row's history window lies inside its trajectory (None: no history, every row)
    window_full: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.spec.n_joints is None:  # a Dataset built by hand: the names it was given are the Racer-5's
            if self.state is None:
                raise LearnError("Dataset: give the state (or a resolved spec)")
            self.spec = self.spec.resolve(self.state.shape[2], RACER5_DROP_INPUTS)
        if not self.joint_names:
            self.joint_names = [f"joint_{j}" for j in range(1, self.n_joints + 1)]

    @property
    def n_joints(self) -> int:
        return int(self.spec.n_joints or 0)

    def has(self, name: str) -> bool:
        """Whether column ``name`` is known, without reading a deferred one."""
        slot = "_" + name
        return (self.__dict__[slot] if slot in self.__dict__ else getattr(self, name)) is not None

    def rows_of(self, name: str, rows: np.ndarray) -> np.ndarray | None:
        """``getattr(self, name)[rows]``; a deferred column not read yet and larger than
        :data:`_READ_WHOLE` is read for these rows only (the delivered torque of a block of test
        rows when a model is scored); a smaller one is read whole once (several models are
        scored on the same rows)."""
        read = self._rows_from_logs(name, rows, 4 * len(self.target_names))
        if read is not None:
            return read
        values = getattr(self, name)
        return None if values is None else values[rows]

    def _rows_from_logs(self, name: str, rows: np.ndarray, bytes_per_row: int) -> Any:
        """Rows ``rows`` of deferred column ``name`` read from the logs, where it is not read yet,
        can be read by rows and would take more than :data:`_READ_WHOLE` whole; else None."""
        raw = self.__dict__.get("_" + name)
        if isinstance(raw, Deferred) and raw.rows is not None and len(self) * bytes_per_row > _READ_WHOLE:
            return raw.rows(rows)
        return None

    def joint_state(self, rows: np.ndarray | None = None) -> np.ndarray:
        """(N, 3, J) float64 q, qd, qdd of every joint (of ``rows``, or of all rows). Rows of a
        state not read yet and larger than :data:`_READ_WHOLE` are read for those rows only and
        not kept (144 bytes a sample on six joints: 1.2 GB on the paper preset, which no caller
        needs at once)."""
        read = None if rows is None else self._rows_from_logs("state", rows, 3 * 8 * self.n_joints)
        if read is not None:
            return read
        if self.state is None:
            raise LearnError("Dataset: no joint state")
        return self.state if rows is None else self.state[rows]

    def parts_of(self, rows: np.ndarray) -> dict[str, np.ndarray] | None:
        """The truth's decomposition (``truth/tau_PART``, target columns) of ``rows``, or None where
        the dataset has none; read for those rows only where it is large (:meth:`joint_state`)."""
        read = self._rows_from_logs("truth_parts", rows, 8 * len(PARTS) * len(self.target_names))
        if read is not None:
            return read
        parts = self.truth_parts
        return None if parts is None else {k: v[rows] for k, v in parts.items()}

    @property
    def start_q(self) -> np.ndarray | None:
        """(N, J) the start configuration of each row's episode (from the episode table), or None."""
        if self.start_table is None:
            return None
        ids, table = self.start_table
        return table[np.searchsorted(ids, self.episode)]

    @property
    def target_joints(self) -> list[int]:
        """0-based joint of each target column."""
        return joints_of(self.target_names)

    def full_rows(self, rows: np.ndarray | None = None) -> np.ndarray:
        """Of ``rows`` (default: all), those with a full history window (all of them without a history)."""
        rows = np.arange(len(self)) if rows is None else np.asarray(rows)
        return rows if self.window_full is None else rows[self.window_full[rows]]

    def __len__(self) -> int:
        return len(self.x)


def load_dataset(paths: str | Sequence[str], spec: FeatureSpec | None = None, parts: bool = False) -> Dataset:
    """Read one or more logs (files or shard directories) into arrays.

    ``spec`` is resolved for the logs (their joint count and default inputs); ``parts`` also
    reads the truth's decomposition (``truth/tau_PART``) where every log has it.
    """
    spec = spec or FeatureSpec()
    paths = [paths] if isinstance(paths, str) else list(paths)
    if not paths:
        raise LearnError("data: give at least one log")
    _refuse_repeats(paths)
    # lazily: each dataset is read when its columns are taken, so the whole log is never in memory
    logs = read_logs(paths, needed_channels(spec, parts), missing_ok=True, lazy=True)
    _check_alike(logs, groups=spec.groups is None)
    first = logs[0]
    spec = spec.resolve(first.n_joints, first.default_drop_inputs)
    check_window(spec.window, [log["episode"] for log in logs])  # before a window's columns are built
    try:
        arrays = [_arrays(log, spec, parts) for log in logs]
    except LogError as exc:  # a dataset found damaged when read
        raise LearnError(str(exc)) from None
    episode = _renumber_episodes(arrays)
    start_table = _start_table(arrays, episode)
    again = _Reread(paths, needed_channels(spec, parts), logs, [len(p["x"]) for p in arrays])
    truth_parts, y_truth, y_delivered = _truth_columns(logs, arrays, again, spec, parts)
    imported = all(log.imported for log in logs)
    joint_groups, attrs, joint_names = first.joint_groups, _checked_attrs(logs, arrays, start_table), first.joint_names
    del logs, first  # they keep their 1-D columns (the clock, the labels) in memory
    return Dataset(
        x=_joined(arrays, "x"),
        y=_joined(arrays, "y"),
        y_truth=y_truth,
        y_delivered=y_delivered,
        state=again.column(lambda log, r: _state(log, spec, r), rows=True),
        episode=episode,
        speed=_joined(arrays, "speed"),
        moving_joint=_joined(arrays, "moving_joint"),
        input_names=spec.input_names(),
        target_names=spec.target_names(),
        joint_groups=_network_groups(spec, joint_groups),
        sources=[str(p) for p in paths],
        attrs=attrs,
        speed_level=_optional(arrays, "speed_level"),
        start_table=start_table,
        joint_names=joint_names,
        spec=spec,
        truth_parts=truth_parts,
        split_column=_optional(arrays, "split"),
        window_full=_optional(arrays, "window_full"),
        imported=imported,
        time=again.column(lambda log, r: log["time"]),
        sweep_groups=[list(g) for g in joint_groups],
    )


def _truth_columns(
    logs: Sequence[Log], arrays: list[dict[str, Any]], again: _Reread, spec: FeatureSpec, parts: bool
) -> tuple[Any, np.ndarray | None, Any]:
    """The truth's torque parts (``parts``, where every log has them), the noise-free torque and the
    delivered torque (where every log has the deadzone's part), deferred where they can be."""
    targets = joints_of(spec.target_names())
    truth_parts = None
    if parts and all(all(f"truth/tau_{p}" in log for p in PARTS) for log in logs):
        truth_parts = again.column(
            lambda log, r: {p: log.take(f"truth/tau_{p}", targets, np.float64, r) for p in PARTS}, rows=True
        )
    y_truth = _optional(arrays, "y_truth")
    y_delivered = None
    if y_truth is not None and all("truth/tau_deadzone" in log for log in logs):
        y_delivered = _delivered(again, y_truth, targets)
    return truth_parts, y_truth, y_delivered


def _network_groups(spec: FeatureSpec, logs_groups: list[list[int]]) -> list[list[int]]:
    """The networks' joint groups: the features' (``groups``), else the logs' own; ``auto`` is found
    on a split's training rows (:func:`racer5.learn.train.regrouped`), the logs' own until then."""
    if spec.groups in (None, "auto"):
        return logs_groups
    from racer5.learn.groups import parse_groups

    return parse_groups(spec.groups, spec.joints)


MIXED_ARMS = "mixed_arms"  # a dataset's attrs key where its logs' MJCFs differ: what differs, in words


def _checked_attrs(logs: Sequence[Log], arrays: list[dict[str, Any]], start_table: Any) -> dict[str, Any]:
    """The first log's attributes, marked (:data:`MIXED_ARMS`) where another log's MJCF differs (another
    arm or payload: its body is in the MJCF, and one physics model cannot fit both); a sweep's rows of
    an episode its own table lacks are refused (a sweep writes the table with its rows: damage)."""
    tabled = all(p["start_ids"] is not None for p in arrays)
    if start_table is None and tabled and not any(log.imported for log in logs):
        raise LearnError(f"{', '.join(str(log.path) for log in logs)}: a row's episode is not in its log's episode "
                         "table (episodes/index): a damaged log")  # fmt: skip
    first = logs[0]
    other = next((log for log in logs[1:] if log.attrs.get("mjcf") != first.attrs.get("mjcf")), None)
    if other is None:
        return first.attrs
    return {**first.attrs, MIXED_ARMS: f"{other.path} is a log of another arm or payload than {first.path} (their "
                                       "MJCFs differ)"}  # fmt: skip


def _refuse_repeats(paths: Sequence[str]) -> None:
    """Refuse a log given twice (its rows would count twice: twice the robot time, half the prior),
    also through links."""
    from racer5.acquisition.files import first_repeat

    repeat = first_repeat(paths)
    if repeat is not None:
        again, before = repeat
        also = "" if again == before else f" (as {before})"
        raise LearnError(f"data: {again} is given twice{also}; give each log once")


def _check_alike(logs: Sequence[Log], groups: bool = True) -> None:
    """Refuse logs of different arms: every log must have the first one's joints and (``groups``:
    where the features do not give the networks' own) joint groups."""
    first = logs[0]
    for log in logs[1:]:
        if log.joint_names != first.joint_names:
            raise LearnError(f"{log.path}: joints {log.joint_names} differ from {first.path}'s {first.joint_names}")
        if groups and log.joint_groups != first.joint_groups:
            raise LearnError(f"{log.path}: joint groups differ from {first.path}")


def _renumber_episodes(arrays: list[dict[str, Any]]) -> np.ndarray:
    """Every row's episode, unique across the logs (each log's ids shifted past the previous
    logs'); each log's episode table ids (``start_ids``) are shifted alike, in place."""
    offset = 0
    episodes = []
    for part in arrays:
        episodes.append(part["episode"] + offset)
        part["start_ids"] = None if part["start_ids"] is None else part["start_ids"] + offset
        offset = int(episodes[-1].max()) + 1 if len(episodes[-1]) else offset
    return episodes[0] if len(episodes) == 1 else np.concatenate(episodes)


def _joined(arrays: list[dict[str, Any]], key: str) -> np.ndarray:
    """Every log's ``key`` array, concatenated; one log's as it is (a copy would double the peak)."""
    return arrays[0][key] if len(arrays) == 1 else np.concatenate([p[key] for p in arrays])


def _optional(arrays: list[dict[str, Any]], key: str) -> np.ndarray | None:
    """:func:`_joined` where every log has ``key``, else None."""
    return _joined(arrays, key) if all(p[key] is not None for p in arrays) else None


def _start_table(arrays: list[dict[str, Any]], episode: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The episode table (:attr:`Dataset.start_table`: episode ids sorted, their start q), or None
    where a log has none or it lacks a row's episode."""
    start_ids, start_q = _optional(arrays, "start_ids"), _optional(arrays, "start_q")
    if start_ids is None or start_q is None or not _covers(start_ids, episode):
        return None
    order = np.argsort(start_ids, kind="stable")
    return start_ids[order], start_q[order]


class _Reread:
    """The columns of a Dataset that are read again from its logs when first used (the Log
    objects are not kept: they hold their 1-D columns), refused where a log changed since."""

    def __init__(self, paths: Sequence[str], channels: list[str], logs: Sequence[Log], lengths: list[int]) -> None:
        self.paths, self.channels, self.lengths = paths, channels, lengths
        self.identities = [log.attrs.get("sweep_id") for log in logs]
        self.bounds = np.cumsum([0, *lengths])  # each log's first row, and the end

    def logs(self) -> list[Log]:
        """The logs again (lazily), refused where one changed since it was loaded."""
        again = read_logs(self.paths, self.channels, missing_ok=True, lazy=True)
        for log, n, identity in zip(again, self.lengths, self.identities, strict=True):
            if len(log) != n or log.attrs.get("sweep_id") != identity:
                raise LearnError(f"{log.path}: the log changed since it was loaded; load it again")
        return again

    def column(self, read: Callable[[Log, np.ndarray | None], Any], rows: bool = False) -> Deferred:
        """A column read again from the logs when first used, ``read(log, None)`` of each log
        joined; ``rows``: also readable for some rows only (in any order), ``read(log, sorted
        rows of that log)``. A column may be a dict of arrays (the parts)."""

        def load() -> Any:
            try:
                return _join([read(log, None) for log in self.logs()])
            except LogError as exc:
                raise LearnError(str(exc)) from None

        def of_rows(r: np.ndarray) -> Any:
            order = np.argsort(r, kind="stable")
            ordered = np.asarray(r)[order]
            try:
                pieces = []
                for log, lo, hi in zip(self.logs(), self.bounds[:-1], self.bounds[1:], strict=True):
                    a, b = np.searchsorted(ordered, [lo, hi])
                    pieces.append(read(log, ordered[a:b] - lo))
            except LogError as exc:
                raise LearnError(str(exc)) from None
            return _unsort(_join(pieces), order)

        return Deferred(load, of_rows if rows else None)


def _join(pieces: list[Any]) -> Any:
    """One column of several logs, concatenated (arrays, or a dict of arrays joined per key)."""
    if isinstance(pieces[0], dict):
        return {k: _join([p[k] for p in pieces]) for k in pieces[0]}
    return pieces[0] if len(pieces) == 1 else np.concatenate(pieces)


def _delivered(again: _Reread, y_truth: np.ndarray, targets: list[int]) -> Deferred:
    """The delivered torque (:attr:`Dataset.y_delivered`: the truth minus ``truth/tau_deadzone``,
    float32), read whole or by rows when used; the deadzone part read is its buffer (no second copy)."""
    deadzone = again.column(lambda log, r: log.take("truth/tau_deadzone", targets, np.float32, r), rows=True)
    deadzone_rows = deadzone.rows
    assert deadzone_rows is not None

    def delivered_rows(r: np.ndarray) -> np.ndarray:
        out = deadzone_rows(r)
        return np.subtract(y_truth[r], out, out=out)

    def delivered() -> np.ndarray:  # truth minus the deadzone part, in place (no second copy)
        out = deadzone.load()
        return np.subtract(y_truth, out, out=out)

    return Deferred(delivered, delivered_rows)


def needed_channels(spec: FeatureSpec, parts: bool) -> list[str]:
    """The datasets a learner reads (besides the measured signals and labels every log has): the
    inputs' and targets' channels, the truth it is scored against, and the parts if asked. Of the
    demo log's 23 datasets (217 MB) that is 13 without parts: the references, flags and other
    truth parts stay on disk."""
    prefix = {"measured": "", "truth": "truth/"}
    wanted = [prefix[spec.inputs] + c for c in CHANNELS]
    wanted += [prefix[spec.targets] + "tau", "truth/tau", "truth/tau_deadzone", "truth/qd", "split"]
    if parts:
        wanted += [f"truth/tau_{p}" for p in PARTS]
    return list(dict.fromkeys(wanted))


def read_logs(
    paths: Sequence[str], channels: Sequence[str] | None = None, missing_ok: bool = False, lazy: bool = False
) -> list[Log]:
    """Read logs for learning; a bad file is a LearnError (one line), like every learner input."""
    try:
        return [read_log(p, channels, missing_ok=missing_ok, lazy=lazy) for p in paths]
    except LogError as exc:
        raise LearnError(str(exc)) from None


def _arrays(log: Log, spec: FeatureSpec, parts: bool) -> dict[str, Any]:
    """One log's learner arrays, each read a block of rows at a time into its final type."""
    prefix = {"measured": "", "truth": "truth/"}
    for c in CHANNELS:  # the joint state (read later, for physics models) must be there too
        _require(log, prefix[spec.inputs] + c)
    # the speed first, while nothing else is held: its float32 joint velocities are a transient
    qd = _column(log, "truth/qd" if "truth/qd" in log else "qd", list(range(log.n_joints)))
    speed = np.abs(qd, out=qd).max(axis=1)
    del qd
    episode = log["episode"].astype(np.int64)
    names = spec.input_names()
    base: dict[tuple[str, int], np.ndarray] = {}
    for c in CHANNELS:  # each channel's joints read at once, then taken apart into the columns
        joints = [j for ch, j in base_columns(names) if ch == c]
        if joints:
            values = _column(log, prefix[spec.inputs] + c, joints)
            base.update({(c, j): values[:, k] for k, j in enumerate(joints)})
    x, full = input_matrix(names, lambda c, j: base[c, j], len(log), episode)
    targets = joints_of(spec.target_names())
    y = _column(log, prefix[spec.targets] + "tau", targets)
    y_truth = _column(log, "truth/tau", targets) if "truth/tau" in log else None
    table = log.episodes
    has_table = "index" in table and "start_q" in table
    return {
        "x": x,
        "y": y,
        "y_truth": y_truth,
        "episode": episode,
        "speed": speed,
        "moving_joint": log["moving_joint"].astype(np.int8),
        "speed_level": log["speed_level"].astype(np.int8) if "speed_level" in log else None,
        "start_ids": np.asarray(table["index"], dtype=np.int64) if has_table else None,
        "start_q": np.asarray(table["start_q"], dtype=np.float64).reshape(len(table["index"]), -1)
        if has_table
        else None,
        "split": log["split"].astype(np.int8) if "split" in log else None,
        "window_full": full,
    }


def _state(log: Log, spec: FeatureSpec, rows: np.ndarray | None = None) -> np.ndarray:
    """(N, 3, J) float64 q, qd, qdd of the inputs' source (of sorted ``rows``): what physics models compute from."""
    prefix = {"measured": "", "truth": "truth/"}[spec.inputs]
    return np.stack([log.take(prefix + c, dtype=np.float64, rows=rows) for c in CHANNELS], axis=1)


def _unsort(values: Any, order: np.ndarray) -> Any:
    """Rows read in sorted order (``r[order]``) back in the order of ``r`` (arrays or a dict of them)."""
    if isinstance(values, dict):
        return {k: _unsort(v, order) for k, v in values.items()}
    out = np.empty_like(values)
    out[order] = values
    return out


def _covers(ids: np.ndarray, episode: np.ndarray) -> bool:
    """Whether the episode table has a row for every row's episode (ids unique)."""
    if not len(ids) or len(np.unique(ids)) != len(ids):
        return False
    return bool(np.isin(np.unique(episode), ids).all())


def _require(log: Log, channel: str) -> None:
    if channel not in log:
        raise LearnError(f"{log.path}: missing dataset '{channel}'")


def _column(log: Log, channel: str, joints: list[int]) -> np.ndarray:
    """Columns ``joints`` of a per-joint dataset, float32."""
    _require(log, channel)
    return log.take(channel, joints, np.float32)


@dataclass
class Split:
    train: np.ndarray  # row indices
    val: np.ndarray
    test: np.ndarray


def split(
    data: Dataset, how: str = "sample", test_fraction: float = 0.3, val_fraction: float = 0.1, seed: int = 0
) -> Split:
    """Split rows for training, validation and test.

    ``test_fraction`` 0 trains on everything (no test rows here: the model is scored on another log,
    ``compare --test-fraction 0 --test-data LOG``).

    * ``sample``: shuffled samples (the paper's 70:30): the test rows have neighbours in training;
    * ``episode``: whole episodes held out;
    * ``speed``: the highest speed level held out (unseen speeds);
    * ``configuration``: the episodes starting at ``test_fraction`` of the shoulder/elbow
      configurations held out (unseen configurations);
    * ``chronological``: the last ``test_fraction`` of the rows in time (log order) held out, the
      validation rows just before them (a model is used after the data it was fitted on);
    * ``given``: the logs' own assignment (``racer5 import --map split=COLUMN`` or ``--test-files``):
      every row marked test held out, validation from the training episodes.

    ``val_fraction`` of the training part is held out for validation (tuning, early stopping).

    With a history (``--history``), a row whose window does not lie inside its trajectory is in no
    part (:attr:`Dataset.window_full`): every window a model trains or is scored on is whole.
    """
    parts = _split(data, how, test_fraction, val_fraction, seed)
    if data.window_full is None:
        return parts
    return Split(data.full_rows(parts.train), data.full_rows(parts.val), data.full_rows(parts.test))


def _split(data: Dataset, how: str, test_fraction: float, val_fraction: float, seed: int) -> Split:
    """:func:`split`'s parts, before rows without a full window are taken out."""
    _check_fractions(how, test_fraction, val_fraction)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7,)))
    if how == "sample":
        return _sample_split(len(data), test_fraction, val_fraction, rng)
    if how == "episode":
        return _episode_split(data.episode, test_fraction, val_fraction, rng)
    if how == "chronological":
        return _chronological_split(len(data), test_fraction, val_fraction)
    if how == "given":
        if data.split_column is None:
            raise LearnError(
                "split: given needs logs with a train/test assignment (racer5 import --map split=COLUMN "
                "or --test-files)"
            )
        return _held_out(data, np.flatnonzero(data.split_column == 1), val_fraction, rng)
    if how == "speed":
        return _held_out(data, _top_speed_rows(data), val_fraction, rng)
    if how == "configuration":
        return _held_out(data, _configuration_rows(data, test_fraction, rng), val_fraction, rng)
    raise LearnError(f"split: {how!r} is not one of {', '.join(SPLITS)}")


def _check_fractions(how: str, test_fraction: float, val_fraction: float) -> None:
    """Refuse fractions outside [0, 1), and a test fraction of 0 where split ``how`` needs test rows."""
    if not 0 <= test_fraction < 1:
        raise LearnError(f"test_fraction: {test_fraction} must be in [0, 1)")
    if test_fraction == 0 and how not in ("sample", "episode", "chronological"):
        raise LearnError(f"test_fraction: 0 (everything trains; score on another log) does not apply to split {how}")
    if not 0 <= val_fraction < 1:
        raise LearnError(f"val_fraction: {val_fraction} must be in [0, 1)")


def _sample_split(n: int, test_fraction: float, val_fraction: float, rng: np.random.Generator) -> Split:
    """Shuffled samples of ``n`` rows: a ``test_fraction`` of them, then a ``val_fraction`` of the rest."""
    order = rng.permutation(n)
    n_test = round(test_fraction * len(order))
    test, rest = order[:n_test], order[n_test:]
    n_val = round(val_fraction * len(rest))
    return Split(np.sort(rest[n_val:]), np.sort(rest[:n_val]), np.sort(test))


def _episode_split(episode: np.ndarray, test_fraction: float, val_fraction: float, rng: np.random.Generator) -> Split:
    """Whole episodes held out (``episode``: each row's): at least one for test and one for
    validation where their fraction is not 0, and at least one for training."""
    episodes = rng.permutation(np.unique(episode))
    if len(episodes) < 3:
        raise LearnError(
            f"split: episode needs at least 3 episodes, the data has {len(episodes)} (--split "
            "chronological holds out the last rows in time; given, the log's own assignment)"
        )
    n_test = max(1, round(test_fraction * len(episodes))) if test_fraction > 0 else 0
    test_ep, rest_ep = episodes[:n_test], episodes[n_test:]
    n_val = round(val_fraction * len(rest_ep)) if val_fraction > 0 else 0
    n_val = min(max(n_val, 1 if val_fraction > 0 else 0), len(rest_ep) - 1)
    val_ep, train_ep = rest_ep[:n_val], rest_ep[n_val:]
    member = lambda eps: np.flatnonzero(np.isin(episode, eps))  # noqa: E731
    return Split(member(train_ep), member(val_ep), member(test_ep))


def _chronological_split(n: int, test_fraction: float, val_fraction: float) -> Split:
    """The last ``test_fraction`` of ``n`` rows in log order for test, the ``val_fraction`` of the
    rest just before them for validation."""
    n_test = round(test_fraction * n)
    n_val = round(val_fraction * (n - n_test))
    if (n_test < 1 and test_fraction > 0) or n - n_test - n_val < 1:
        raise LearnError(f"split: chronological leaves no test or no training rows of {n}")
    rows = np.arange(n)
    cut, val_cut = n - n_test, n - n_test - n_val
    return Split(rows[:val_cut], rows[val_cut:cut], rows[cut:])


def _held_out(data: Dataset, test: np.ndarray, val_fraction: float, rng: np.random.Generator) -> Split:
    """Train on every row outside ``test`` (a shuffled ``val_fraction`` of them for validation)."""
    if not len(test) or len(test) == len(data):
        raise LearnError("split: the held-out part is empty or everything; the data cannot be split this way")
    rest = rng.permutation(np.setdiff1d(np.arange(len(data)), test))
    n_val = round(val_fraction * len(rest))
    return Split(np.sort(rest[n_val:]), np.sort(rest[:n_val]), np.sort(test))


def _top_speed_rows(data: Dataset) -> np.ndarray:
    """Unseen speeds: every sample of the highest speed level is held out."""
    if data.speed_level is None or len(np.unique(data.speed_level)) < 2:
        raise LearnError("split: speed needs a log with at least two speed levels")
    return np.flatnonzero(data.speed_level == data.speed_level.max())


def _configuration_rows(data: Dataset, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Unseen configurations: the episodes starting at a held-out share of the shoulder/elbow
    configurations (the start angles of the joints of the second group) are held out."""
    if data.start_table is None:
        raise LearnError("split: configuration needs the logs' episode table (start_q)")
    groups = data.sweep_groups or data.joint_groups  # the sweep's shoulder/elbow group, not the networks'
    joints = groups[1] if len(groups) > 1 else groups[0]
    ids, table = data.start_table
    present = np.unique(data.episode)
    key = np.round(table[np.searchsorted(ids, present)][:, joints], 6)
    configs, which = np.unique(key, axis=0, return_inverse=True)
    if len(configs) < 3:
        raise LearnError(f"split: configuration needs at least 3 start configurations, the data has {len(configs)}")
    held = rng.permutation(len(configs))[: max(1, round(fraction * len(configs)))]
    return np.flatnonzero(np.isin(data.episode, present[np.isin(which.ravel(), held)]))


@dataclass
class Scalers:
    """Input and target standardisation fitted on training rows only (or identity)."""

    x: Standardiser
    y: Standardiser

    @classmethod
    def fit(cls, x: np.ndarray, y: np.ndarray, enabled: bool = True) -> Scalers:
        sx = Standardiser(with_mean=enabled, with_std=enabled).fit(x)
        sy = Standardiser(with_mean=enabled, with_std=enabled).fit(y)
        return cls(sx, sy)

    def state(self) -> dict[str, list[float]]:
        def stats(s: Standardiser, n: int | None) -> tuple[list[float], list[float]]:
            mean = s.mean_ if s.mean_ is not None else np.zeros(n or 0)
            scale = s.scale_ if s.scale_ is not None else np.ones(n or 0)
            return list(map(float, mean)), list(map(float, scale))

        xm, xs = stats(self.x, self.x.n_features_in_)
        ym, ys = stats(self.y, self.y.n_features_in_)
        return {"x_mean": xm, "x_scale": xs, "y_mean": ym, "y_scale": ys}
