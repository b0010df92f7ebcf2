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

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sklearn.preprocessing import StandardScaler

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
from racer5.learn.metrics import PARTS

__all__ = [
    "CHANNELS",
    "SOURCES",
    "SPLITS",
    "Dataset",
    "FeatureSpec",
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


@dataclass
class Dataset:
    x: np.ndarray  # (N, F) inputs
    y: np.ndarray  # (N, T) targets, N m
    y_truth: np.ndarray | None  # (N, T) noise-free motor torque, when the log has it
    y_delivered: np.ndarray | None  # (N, T) what the drive delivered (truth minus the deadzone part)
    state: np.ndarray  # (N, 3, J) q, qd, qdd of every joint, from the inputs' source (for physics models)
    episode: np.ndarray  # (N,) unique across the logs given
    speed: np.ndarray  # (N,) max |qd| over joints, rad/s (of the truth where known)
    moving_joint: np.ndarray  # (N,)
    input_names: list[str]
    target_names: list[str]
    joint_groups: list[list[int]]  # 0-based, from the logs' configuration
    sources: list[str]
    attrs: dict[str, Any]  # the first log's root attributes (mjcf, config): what physics models need
    speed_level: np.ndarray | None = None  # (N,) where the log has it
    start_q: np.ndarray | None = None  # (N, J) the start configuration of each row's episode
    joint_names: list[str] = field(default_factory=list)  # the logs' names of joints 1..J
    spec: FeatureSpec = field(default_factory=FeatureSpec)  # the features, resolved for these logs
    truth_parts: dict[str, np.ndarray] | None = None  # part -> (N, T) truth/tau_PART, where asked and known
    split_column: np.ndarray | None = None  # (N,) a given train/test assignment (0 train, 1 test), if any
    imported: bool = False  # from a user's log (no truth, no sweep protocol)
    time: np.ndarray | None = None  # (N,) s, each log's own clock

    def __post_init__(self) -> None:
        if self.spec.n_joints is None:  # a Dataset built by hand: the names it was given are the Racer-5's
            self.spec = self.spec.resolve(self.state.shape[2], RACER5_DROP_INPUTS)
        if not self.joint_names:
            self.joint_names = [f"joint_{j}" for j in range(1, self.state.shape[2] + 1)]

    @property
    def target_joints(self) -> list[int]:
        """0-based joint of each target column."""
        return joints_of(self.target_names)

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
    # lazily: each dataset is read when its columns are taken, so the whole log is never in memory
    logs = read_logs(paths, needed_channels(spec, parts), missing_ok=True, lazy=True)
    first = logs[0]
    for log in logs[1:]:
        if log.joint_names != first.joint_names:
            raise LearnError(f"{log.path}: joints {log.joint_names} differ from {first.path}'s {first.joint_names}")
        if log.joint_groups != first.joint_groups:
            raise LearnError(f"{log.path}: joint groups differ from {first.path}")
    spec = spec.resolve(first.n_joints, first.default_drop_inputs)
    try:
        arrays = [_arrays(log, spec, parts) for log in logs]
    except LogError as exc:  # a dataset found damaged when read
        raise LearnError(str(exc)) from None
    offset = 0
    episodes = []
    for part in arrays:
        episodes.append(part["episode"] + offset)
        offset = int(episodes[-1].max()) + 1 if len(episodes[-1]) else offset

    def cat(k: str) -> np.ndarray:  # one log: its arrays as they are (a copy would double the peak)
        return arrays[0][k] if len(arrays) == 1 else np.concatenate([p[k] for p in arrays])

    def optional(k: str) -> np.ndarray | None:  # only where every log has it
        return cat(k) if all(p[k] is not None for p in arrays) else None

    truth_parts = None
    if parts and all(p["truth_parts"] is not None for p in arrays):
        truth_parts = {k: np.concatenate([p["truth_parts"][k] for p in arrays]) for k in PARTS}
    arrays_episode = episodes[0] if len(episodes) == 1 else np.concatenate(episodes)
    return Dataset(
        x=cat("x"),
        y=cat("y"),
        y_truth=optional("y_truth"),
        y_delivered=optional("y_delivered"),
        state=cat("state"),
        episode=arrays_episode,
        speed=cat("speed"),
        moving_joint=cat("moving_joint"),
        input_names=spec.input_names(),
        target_names=spec.target_names(),
        joint_groups=first.joint_groups,
        sources=[str(p) for p in paths],
        attrs=first.attrs,
        speed_level=optional("speed_level"),
        start_q=optional("start_q"),
        joint_names=first.joint_names,
        spec=spec,
        truth_parts=truth_parts,
        split_column=optional("split"),
        imported=all(log.imported for log in logs),
        time=cat("time"),
    )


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
    prefix = {"measured": "", "truth": "truth/"}
    state = np.stack([_column(log, prefix[spec.inputs] + c, list(range(log.n_joints))) for c in CHANNELS], axis=1)
    features = [parse_feature(name) for name in spec.input_names()]
    channels, joints = [CHANNELS.index(c) for c, _ in features], [j for _, j in features]
    x = np.ascontiguousarray(state[:, channels, joints]) if features else np.zeros((len(log), 0))
    targets = joints_of(spec.target_names())
    y = _column(log, prefix[spec.targets] + "tau", targets)
    y_truth = np.ascontiguousarray(log["truth/tau"][:, targets]) if "truth/tau" in log else None
    y_delivered = None
    if y_truth is not None and "truth/tau_deadzone" in log:
        y_delivered = y_truth - log["truth/tau_deadzone"][:, targets]
    qd = log["truth/qd"] if "truth/qd" in log else log["qd"]
    for name, a in (("inputs", x), ("targets", y)):
        bad = ~np.isfinite(a)
        if bad.any():
            raise LearnError(f"{log.path}: {int(bad.sum())} NaN or inf values in the {name}")
    episode = log["episode"].astype(np.int64)
    known = parts and all(f"truth/tau_{p}" in log for p in PARTS)
    return {
        "x": x,
        "y": y,
        "y_truth": y_truth,
        "y_delivered": y_delivered,
        "state": state,
        "episode": episode,
        "speed": np.abs(qd).max(axis=1),
        "moving_joint": log["moving_joint"].astype(np.int64),
        "speed_level": log["speed_level"].astype(np.int64) if "speed_level" in log else None,
        "start_q": _start_q(log, episode),
        "truth_parts": {p: log[f"truth/tau_{p}"][:, targets] for p in PARTS} if known else None,
        "split": log["split"].astype(np.int8) if "split" in log else None,
        "time": log["time"],
    }


def _start_q(log: Log, episode: np.ndarray) -> np.ndarray | None:
    """Each row's episode start configuration, from the episode table."""
    table = log.episodes
    if "index" not in table or "start_q" not in table or not len(episode):
        return None
    index = np.asarray(table["index"])
    order = np.argsort(index, kind="stable")
    pos = np.clip(np.searchsorted(index[order], episode), 0, len(index) - 1)
    rows = order[pos]
    if not np.array_equal(index[rows], episode):
        return None
    return np.asarray(table["start_q"], dtype=np.float64).reshape(len(index), -1)[rows]


def _column(log: Log, channel: str, joint: int | list[int]) -> np.ndarray:
    if channel not in log:
        raise LearnError(f"{log.path}: missing dataset '{channel}'")
    return np.asarray(log[channel][:, joint], dtype=np.float64)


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
    * ``given``: the logs' own assignment (``racer5 import --split-column`` or ``--test-files``):
      every row marked test held out, validation from the training episodes.

    ``val_fraction`` of the training part is held out for validation (tuning, early stopping).
    """
    if not 0 <= test_fraction < 1:
        raise LearnError(f"test_fraction: {test_fraction} must be in [0, 1)")
    if test_fraction == 0 and how not in ("sample", "episode", "chronological"):
        raise LearnError(f"test_fraction: 0 (everything trains; score on another log) does not apply to split {how}")
    if not 0 <= val_fraction < 1:
        raise LearnError(f"val_fraction: {val_fraction} must be in [0, 1)")
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7,)))
    if how == "sample":
        order = rng.permutation(len(data))
        n_test = round(test_fraction * len(order))
        test, rest = order[:n_test], order[n_test:]
        n_val = round(val_fraction * len(rest))
        return Split(np.sort(rest[n_val:]), np.sort(rest[:n_val]), np.sort(test))
    if how == "episode":
        episodes = rng.permutation(np.unique(data.episode))
        if len(episodes) < 3:
            raise LearnError(f"split: episode needs at least 3 episodes, the data has {len(episodes)}")
        n_test = max(1, round(test_fraction * len(episodes))) if test_fraction > 0 else 0
        test_ep, rest_ep = episodes[:n_test], episodes[n_test:]
        n_val = round(val_fraction * len(rest_ep)) if val_fraction > 0 else 0
        n_val = min(max(n_val, 1 if val_fraction > 0 else 0), len(rest_ep) - 1)
        val_ep, train_ep = rest_ep[:n_val], rest_ep[n_val:]
        member = lambda eps: np.flatnonzero(np.isin(data.episode, eps))  # noqa: E731
        return Split(member(train_ep), member(val_ep), member(test_ep))
    if how == "chronological":
        n_test = round(test_fraction * len(data))
        n_val = round(val_fraction * (len(data) - n_test))
        if (n_test < 1 and test_fraction > 0) or len(data) - n_test - n_val < 1:
            raise LearnError(f"split: chronological leaves no test or no training rows of {len(data)}")
        rows = np.arange(len(data))
        cut, val_cut = len(data) - n_test, len(data) - n_test - n_val
        return Split(rows[:val_cut], rows[val_cut:cut], rows[cut:])
    if how == "given":
        if data.split_column is None:
            raise LearnError("split: given needs logs with a train/test assignment (racer5 import --split-column)")
        return _held_out(data, np.flatnonzero(data.split_column == 1), val_fraction, rng)
    if how == "speed":
        return _held_out(data, _top_speed_rows(data), val_fraction, rng)
    if how == "configuration":
        return _held_out(data, _configuration_rows(data, test_fraction, rng), val_fraction, rng)
    raise LearnError(f"split: {how!r} is not one of {', '.join(SPLITS)}")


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
    if data.start_q is None:
        raise LearnError("split: configuration needs the logs' episode table (start_q)")
    joints = data.joint_groups[1] if len(data.joint_groups) > 1 else data.joint_groups[0]
    key = np.round(data.start_q[:, joints], 6)
    configs, which = np.unique(key, axis=0, return_inverse=True)
    if len(configs) < 3:
        raise LearnError(f"split: configuration needs at least 3 start configurations, the data has {len(configs)}")
    held = rng.permutation(len(configs))[: max(1, round(fraction * len(configs)))]
    return np.flatnonzero(np.isin(which.ravel(), held))


@dataclass
class Scalers:
    """Input and target standardisation fitted on training rows only (or identity)."""

    x: StandardScaler
    y: StandardScaler

    @classmethod
    def fit(cls, x: np.ndarray, y: np.ndarray, enabled: bool = True) -> Scalers:
        sx = StandardScaler(with_mean=enabled, with_std=enabled).fit(x)
        sy = StandardScaler(with_mean=enabled, with_std=enabled).fit(y)
        return cls(sx, sy)

    def state(self) -> dict[str, list[float]]:
        def stats(s: StandardScaler, n: int) -> tuple[list[float], list[float]]:
            mean = s.mean_ if s.mean_ is not None else np.zeros(n)
            scale = s.scale_ if s.scale_ is not None else np.ones(n)
            return list(map(float, mean)), list(map(float, scale))

        xm, xs = stats(self.x, self.x.n_features_in_)
        ym, ys = stats(self.y, self.y.n_features_in_)
        return {"x_mean": xm, "x_scale": xs, "y_mean": ym, "y_scale": ys}
