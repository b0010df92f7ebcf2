"""``racer5 import``: a user's robot log into the racer5 HDF5 format (measured channels only).

The steps, in order, each refusing bad input with one line (or, where asked, fixing it and
saying how much):

1. read each source file (:mod:`racer5.acquisition.sources`) and pick the channels from its
   columns (``--map q=pos_*,tau=effort_*``; common names are found without a map);
2. units to SI (``--angles deg``, ``--time-units ms``), motor current to joint torque
   (``tau = current x torque constant x gear ratio``), joint signs and zero offsets to match a model;
3. rows with NaN or inf refused (or dropped with ``--drop-nan``, counted);
4. trajectories: one per file, or by a trajectory column (``--map episode=run``); time must
   increase within each; an irregular clock is refused with its count of gaps, or resampled
   onto a uniform period by linear interpolation (``--resample``);
5. missing channels derived: qd from q and qdd from qd (or from q): a 4th-order Butterworth
   low-pass at ``--cutoff`` Hz run forwards and backwards (zero phase, ``scipy.signal.sosfiltfilt``),
   then central differences (``numpy.gradient``); each trajectory on its own;
6. written as a log: the measured channels, labels, a given train/test assignment (``split``:
   ``--map split=COL`` or ``--test-files``), the joint names and groups, and the MJCF where given
   (``--mjcf``: the physics baselines then run). No ``truth/`` group: the log says it is imported.
"""

from __future__ import annotations

import datetime as dt
import fnmatch
import hashlib
import json
import re
import sys
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from racer5 import __version__
from racer5.acquisition.log import FORMAT, MAGNITUDE_LIMIT, PERIOD_RANGE, SCHEMA_VERSION, write_log
from racer5.acquisition.sources import SEPARATORS, ImportError_, Table, read_table
from racer5.sim.arm import RobotError
from racer5.sim.description import RACER5, RobotDescription, describe_robot

CHANNEL_NAMES = ("time", "q", "qd", "qdd", "tau", "current", "episode", "split")
ANGLE_UNITS = ("rad", "deg")
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
MIN_CUTOFF_RATIO = 1e-6  # the derivative filter's cutoff over Nyquist: Butterworth's design is singular near 1e-9
DERIVATIONS = ("zero-phase", "causal")
NOISE_MARGIN = 10.0  # the qd spectrum's band ends where it last exceeds this many times its noise floor (10 dB)
BAND_MARGIN = 1.5  # the cutoff over the band's edge: at the cutoff the zero-phase pass halves an amplitude
MAX_RESAMPLE_GROWTH = 100  # --resample makes at most this many times the samples it was given
TEST_VALUES = {"test", "testing", "1", "1.0", "true"}
TRAIN_VALUES = {"train", "training", "val", "validation", "0", "0.0", "false"}

# Names a log commonly uses, tried in order where --map does not say (case-insensitive globs).
DEFAULT_NAMES: dict[str, tuple[str, ...]] = {
    "time": ("time", "t", "timestamp", "stamp", "time_s", "time [s]", "time[s]"),
    "q": ("q", "q_*", "q[0-9]*", "pos", "pos_*", "pos[0-9]*", "position", "position_*", "position[0-9]*",
          "joint*_pos*", "angle_*", "angle[0-9]*"),
    "qd": ("qd", "qd_*", "qd[0-9]*", "dq", "dq_*", "dq[0-9]*", "vel", "vel_*", "vel[0-9]*", "velocity",
           "velocity_*", "velocity[0-9]*", "joint*_vel*"),
    "qdd": ("qdd", "qdd_*", "qdd[0-9]*", "ddq", "ddq_*", "ddq[0-9]*", "acc", "acc_*", "acc[0-9]*", "acceleration",
            "acceleration_*", "acceleration[0-9]*", "joint*_acc*"),
    "tau": ("tau", "tau_*", "tau[0-9]*", "effort", "effort_*", "effort[0-9]*", "torque", "torque_*", "torque[0-9]*",
            "joint*_torque*", "joint*_eff*"),
    "current": ("current", "current_*", "current[0-9]*", "cur_*", "cur[0-9]*", "joint*_cur*"),
    "episode": ("episode", "trajectory", "traj", "run", "trial"),
    "split": ("split", "set", "fold", "partition"),
}  # fmt: skip


@dataclass(frozen=True)
class ImportConfig:
    """How a user's files become a log; stored in the log (its ``config`` attribute) as given."""

    format: str | None = None  # csv, tsv, npz, mat, hdf5, mcap; None: from each file's extension
    sep: str | None = None  # text files' separator (",", "\t", ";", " " for whitespace); None: detected per file
    mapping: dict[str, str] = field(default_factory=dict)  # channel -> column pattern (see parse_mapping)
    header: bool | None = None  # CSV/TSV: None detects a header line (a field that is not a number)
    topic: str | None = None  # MCAP: the JointState topic, where there are several
    angles: str = "rad"  # units of q, qd, qdd in the files: rad or deg
    time_units: str = "s"
    torque_constant: tuple[float, ...] | None = None  # N m/A, per joint (or one for all): tau from current
    gear_ratio: tuple[float, ...] | None = None  # motor turns per joint turn
    signs: tuple[float, ...] | None = None  # +1/-1 per joint, applied before offsets
    offsets: tuple[float, ...] | None = None  # rad added to q (after units and signs): the model's zero
    cutoff_hz: float | None = None  # the derivation filter's cutoff; None: from the log's qd spectrum
    derive: str = "zero-phase"  # zero-phase (offline: no lag) or causal (what a running robot can compute)
    resample: bool = False  # irregular time: interpolate onto a uniform period instead of refusing
    period: float | None = None  # s; None: the median time step
    drop_nan: bool = False  # rows with NaN/inf: drop them (counted) instead of refusing
    joint_names: tuple[str, ...] | None = None
    groups: tuple[tuple[int, ...], ...] | None = None  # 1-based; None: one group per joint
    mjcf: str | None = None  # path of the arm's MJCF; "racer5": the packaged Racer-5
    test_files: tuple[str, ...] = ()  # sources whose rows are the test part (split = 1)

    def __post_init__(self) -> None:
        if self.sep is not None and self.sep not in SEPARATORS:
            raise ImportError_(f"--sep: {self.sep!r} is not one of comma, tab, semicolon, space")
        unknown = [k for k in self.mapping if k not in CHANNEL_NAMES]
        if unknown:
            raise ImportError_(f"--map: unknown channel {unknown[0]!r}; channels are {', '.join(CHANNEL_NAMES)}")
        if self.angles not in ANGLE_UNITS:
            raise ImportError_(f"--angles: {self.angles!r} is not one of rad, deg")
        if self.time_units not in TIME_UNITS:
            raise ImportError_(f"--time-units: {self.time_units!r} is not one of {', '.join(TIME_UNITS)}")
        if self.cutoff_hz is not None and not (np.isfinite(self.cutoff_hz) and self.cutoff_hz > 0):
            raise ImportError_(f"--cutoff: {self.cutoff_hz} must be a positive frequency in Hz")
        if self.derive not in DERIVATIONS:
            raise ImportError_(f"--derive: {self.derive!r} is not one of {', '.join(DERIVATIONS)}")
        if self.period is not None and not (np.isfinite(self.period) and self.period > 0):
            raise ImportError_(f"--period: {self.period} must be a positive time in seconds")
        for name in ("torque_constant", "gear_ratio"):
            values = getattr(self, name)
            if values is not None and not all(np.isfinite(v) and v > 0 for v in values):
                raise ImportError_(f"--{name.replace('_', '-')}: {list(values)} must be positive numbers")
        if self.signs is not None and any(s not in (1.0, -1.0) for s in self.signs):
            raise ImportError_(f"--signs: {list(self.signs)} must each be 1 or -1")
        if self.offsets is not None and not all(np.isfinite(v) for v in self.offsets):
            raise ImportError_(f"--offsets: {list(self.offsets)} must be finite numbers (rad)")


def parse_mapping(text: str | Sequence[str] | None) -> dict[str, str]:
    """``"q=pos_*,tau=effort_*"`` (or several such strings) -> ``{"q": "pos_*", "tau": "effort_*"}``.

    A pattern is a glob over column names (natural order: pos_2 before pos_10), explicit names
    joined by ``|`` (``q=a|b|c``, that order), or a 0-based column range ``START:STOP`` (a file
    without header). A 2-D array (NPZ, MAT, HDF5) is named as one column.
    """
    items = [text] if isinstance(text, str) else list(text or [])
    out: dict[str, str] = {}
    for item in items:
        for part in re.split(r",(?=\s*[a-z_]+\s*=)", item):
            if not part.strip():
                continue
            key, eq, value = part.partition("=")
            if not eq or not key.strip() or not value.strip():
                raise ImportError_(f"--map: {part.strip()!r} is not CHANNEL=PATTERN (e.g. q=pos_*)")
            out[key.strip()] = value.strip()
    return out


def parse_groups(text: str | None) -> tuple[tuple[int, ...], ...] | None:
    """``"1;2,3;4,5,6"`` -> ``((1,), (2, 3), (4, 5, 6))``."""
    if text is None:
        return None
    try:
        groups = tuple(tuple(int(j) for j in g.split(",")) for g in text.split(";") if g.strip())
    except ValueError:
        raise ImportError_(f'--groups: {text!r} must be joint numbers, e.g. "1;2,3;4,5,6"') from None
    if not groups:
        raise ImportError_("--groups: give at least one group")
    return groups


@dataclass
class ImportResult:
    out: Path
    samples: int
    episodes: int
    joints: list[str]
    derived: dict[str, str]
    notes: list[str]  # what was fixed or assumed, with counts (printed as warnings)
    mapping: list[dict[str, str]] = field(default_factory=list)  # per joint: channel -> the first file's column
    reading: dict[str, str] = field(default_factory=dict)  # text file -> how its fields were separated


def import_logs(
    sources: Sequence[str | Path],
    out: str | Path,
    config: ImportConfig | None = None,
    log: Callable[[str], None] = lambda line: print(line, file=sys.stderr),
) -> ImportResult:
    """Import ``sources`` (and ``config.test_files``) into one log at ``out`` (written atomically)."""
    config = config or ImportConfig()
    files = [Path(s) for s in sources] + [Path(s) for s in config.test_files]
    if not files:
        raise ImportError_("give at least one file to import")
    _refuse_repeated(files)
    read = _read_sources(files, config)
    trajectories, notes = read.trajectories, read.notes
    derived: dict[str, str] = {}
    n_joints = {t["q"].shape[1] for t in trajectories}
    if len(n_joints) != 1:
        raise ImportError_(f"the files have different joint counts: {sorted(n_joints)}")
    (nj,) = n_joints
    for t in trajectories:
        if len(t["time"]) < 30:
            raise ImportError_(f"{t['where']}: {len(t['time'])} samples; a trajectory needs at least 30")
    # one sample period for the log: the given one, else the median step over every trajectory
    period = config.period or float(np.median([np.median(np.diff(t["time"])) for t in trajectories]))
    if not PERIOD_RANGE[0] <= period <= PERIOD_RANGE[1]:
        given = "--period" if config.period else f"the median time step (time in {config.time_units})"
        raise ImportError_(f"{given}: a sample period of {period:g} s is outside [{PERIOD_RANGE[0]:g}, "
                           f"{PERIOD_RANGE[1]:g}] s; check --time-units and --period")  # fmt: skip
    where = [str(t.pop("where")) for t in trajectories]
    for t, at in zip(trajectories, where, strict=True):
        notes += _regular_time(t, period, config.resample, at)
    cutoff, derivation = _cutoff(trajectories, period, config)
    for t, at in zip(trajectories, where, strict=True):
        derived |= _derive(t, period, cutoff, at, config.derive, derivation.get("chosen", ""))
    robot = _robot(config.mjcf, nj)
    names = _joint_names(config, read.joint_names, robot, nj)
    if robot is not None:
        check_joint_names(names, robot, str(config.mjcf))
    mjcf, racer5 = (robot.mjcf, robot.name == RACER5) if robot is not None else (None, False)
    groups = _groups(config.groups, nj, robot)
    columns, episodes = _assemble(trajectories, nj)
    attrs = _attributes(config, files, names, groups, period, derived, mjcf, racer5, len(columns["time"]))
    attrs["import_notes"] = json.dumps(notes)
    if derived:
        attrs["derivation"] = json.dumps(derivation)
    write_log(Path(out), attrs, columns, episodes)
    for note in notes:
        log(f"racer5: warning: {note}")
    joints = _joint_mapping(read.mapping, names, derived)
    return ImportResult(Path(out), len(columns["time"]), len(trajectories), names, derived, notes, joints, read.reading)


@dataclass
class _Sources:
    """The files read: their trajectories (in SI units, with where each came from), the first
    file's joint names and per-joint columns, how text files were separated, and notes."""

    trajectories: list[dict[str, np.ndarray]] = field(default_factory=list)
    joint_names: list[str] | None = None
    mapping: list[dict[str, str]] = field(default_factory=list)
    reading: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def _read_sources(files: list[Path], config: ImportConfig) -> _Sources:
    """Each file read, its channels picked, in SI units, finite, cut into trajectories."""
    test = {str(Path(s)) for s in config.test_files}
    read = _Sources()
    for path in files:
        table = read_table(path, config.format, header=config.header, topic=config.topic, sep=config.sep)
        read.notes += [f"{path}: {n}" for n in table.notes if n.startswith("ignored")]
        if table.separator is not None:
            read.reading[str(path)] = f"{SEPARATORS[table.separator]}-separated"
        channels, columns_used, said = resolve_channels(table, config)
        read.notes += said
        read.mapping = read.mapping or columns_used
        read.joint_names = read.joint_names or table.joint_names
        _to_si(channels, config, table.path)
        read.notes += _finite_rows(channels, config, table.path)
        if str(path) in test:
            channels["split"] = np.ones(len(channels["time"]), np.int8)
        for traj in _trajectories(channels, table.path):
            traj["where"] = np.array(f"{table.path} trajectory {len(read.trajectories)}")
            read.trajectories.append(traj)
    return read


def _joint_mapping(columns: list[dict[str, str]], names: list[str], derived: dict[str, str]) -> list[dict[str, str]]:
    """Per joint, the column each of q, qd, qdd, tau came from (the first file's), or "derived"."""
    out = []
    for j, name in enumerate(names):
        row = {"joint": name, **(columns[j] if j < len(columns) else {})}
        for channel in derived:
            row[channel] = "derived"
        out.append(row)
    return out


def _joint_names(config: ImportConfig, from_files: list[str] | None, robot: Any, nj: int) -> list[str]:
    """The log's joint names: ``--joint-names``, else the files', else the MJCF's, else joint_1..;
    ``nj`` distinct, non-empty names, or one line naming them."""
    model_names = list(robot.joint_names) if robot is not None else None
    names = list(config.joint_names or from_files or model_names or [f"joint_{j}" for j in range(1, nj + 1)])
    given = "--joint-names" if config.joint_names else "the joint names"
    if len(names) != nj:
        raise ImportError_(f"{given}: {len(names)} names for {nj} joints")
    if any(not str(n).strip() for n in names) or len(set(names)) != len(names):
        raise ImportError_(f"{given}: {','.join(map(str, names))!r} must be {nj} distinct, non-empty names")
    return names


def _refuse_repeated(files: Sequence[Path]) -> None:
    """One file named twice (as a source and a test file, or twice: its rows in both parts, or
    twice over) is refused; also through links (device and inode)."""
    from racer5.acquisition.files import first_repeat

    repeat = first_repeat(files)
    if repeat is not None:
        raise ImportError_(f"{repeat[0]}: given twice (as {repeat[1]} too); the same rows would be imported twice, "
                           "or in the training and the test part both")  # fmt: skip


def select_channels(table: Table, config: ImportConfig) -> dict[str, np.ndarray]:
    """The channels' arrays from a table: ``config.mapping``'s patterns, else the common names."""
    return resolve_channels(table, config)[0]


def resolve_channels(
    table: Table, config: ImportConfig
) -> tuple[dict[str, np.ndarray], list[dict[str, str]], list[str]]:
    """The channels' arrays from a table (``config.mapping``'s patterns, else the common names),
    the columns each joint's channels came from, and notes (a time built from ``--period``, a
    channel's columns put in q's order by name)."""
    picked: dict[str, list[str]] = {}
    patterns: dict[str, str | None] = {}
    for channel in CHANNEL_NAMES:
        pattern = config.mapping.get(channel)
        if pattern is not None:
            names = match(table, pattern)
            if not names:
                raise ImportError_(
                    f"{table.path}: --map {channel}={pattern} matches no column; columns are {_listing(table)}"
                )
        else:
            pattern, names = _default_names(table, channel)
        if names:
            picked[channel], patterns[channel] = names, pattern
    _require(table, picked, config)
    notes = _pair_by_name(table, picked, patterns)
    out = {channel: _stack(table, names, channel) for channel, names in picked.items()}
    if "time" not in out:  # --period given: row k of the file is at k periods
        out["time"] = np.arange(len(table), dtype=np.float64) * (config.period or 0.0) / TIME_UNITS[config.time_units]
        notes.append(f"{table.path}: no time column: the time built from --period {config.period:g} s "
                     "(row k at k periods)")  # fmt: skip
    _check_shapes(out, table.path)
    per_joint: list[dict[str, str]] = [{c: picked[c][j] for c in ("q", "qd", "qdd", "tau", "current") if c in picked
                  and len(picked[c]) == len(picked["q"])} for j in range(len(picked["q"]))]  # fmt: skip
    return out, per_joint, notes


def _require(table: Table, picked: dict[str, list[str]], config: ImportConfig) -> None:
    """Positions, torques (or current) and a time (or ``--period``) must be there."""
    if "q" not in picked:
        raise ImportError_(
            f"{table.path}: no joint positions found; map them with --map q=PATTERN (columns: {_listing(table)})"
        )
    if "tau" not in picked and "current" not in picked:
        raise ImportError_(
            f"{table.path}: no joint torques found; map them with --map tau=PATTERN or current=PATTERN "
            f"(columns: {_listing(table)})"
        )
    if "time" not in picked and config.period is None:
        raise ImportError_(f"{table.path}: no time column found; map it with --map time=NAME, or give the sample "
                           f"period with --period S (columns: {_listing(table)})")  # fmt: skip


def _check_shapes(out: dict[str, np.ndarray], path: str) -> None:
    """Every joint channel as wide as q; time, episode and split one column each (made 1-D)."""
    nj = out["q"].shape[1] if out["q"].ndim == 2 else 1
    out["q"] = out["q"].reshape(len(out["q"]), nj)
    for channel in ("qd", "qdd", "tau", "current"):
        if channel in out:
            out[channel] = out[channel].reshape(len(out[channel]), -1)
            if out[channel].shape[1] != nj:
                raise ImportError_(f"{path}: {channel} has {out[channel].shape[1]} columns, q has {nj}")
    for channel in ("time", "episode", "split"):
        if channel in out and out[channel].ndim == 2 and out[channel].shape[1] != 1:
            raise ImportError_(f"{path}: {channel} must be one column, {channel} matched {out[channel].shape[1]}")
        if channel in out:
            out[channel] = out[channel].reshape(-1)
    if "split" in out:
        out["split"] = _split_values(out["split"], path)


def _pair_by_name(table: Table, picked: dict[str, list[str]], patterns: dict[str, str | None]) -> list[str]:
    """The columns of qd, qdd, tau and current put in q's order by the part of their names a glob's
    wildcards matched (``ang_left_s0`` pairs with ``vel_left_s0``); a glob whose columns do not
    pair with q's by name is refused. Named lists, ranges and 2-D arrays are taken as given."""
    q_keys = _keys(picked["q"], patterns["q"])
    notes = []
    for channel in ("qd", "qdd", "tau", "current"):
        if channel not in picked or q_keys is None or len(picked[channel]) != len(picked["q"]):
            continue
        keys = _keys(picked[channel], patterns[channel])
        if keys is None:
            continue
        order = _pairing(q_keys, keys)
        if order is None:
            shown = lambda cols: ", ".join(cols[:8]) + (", ..." if len(cols) > 8 else "")  # noqa: E731
            raise ImportError_(f"{table.path}: the {channel} columns ({shown(picked[channel])}) do not pair with the "
                               f"q columns ({shown(picked['q'])}) by name; name each channel's columns in joint "
                               f"order (--map {channel}=a|b|c)")  # fmt: skip
        if order != list(range(len(order))):
            picked[channel] = [picked[channel][k] for k in order]
            notes.append(f"{table.path}: the {channel} columns put in the q columns' order by name "
                         f"({', '.join(picked[channel])})")  # fmt: skip
    return notes


def _keys(columns: list[str], pattern: str | None) -> list[str] | None:
    """What a glob's wildcards matched in each column (None: not a glob, or one column)."""
    if pattern is None or len(columns) < 2 or "|" in pattern or not re.search(r"[*?[]", pattern):
        return None
    regex = ""
    for token in re.split(r"(\*|\?|\[!?\]?[^\]]*\])", pattern):
        if token == "*":
            regex += "(.*)"
        elif token == "?":
            regex += "(.)"
        elif token.startswith("[") and token.endswith("]") and len(token) > 2:
            body = token[1:-1]
            regex += "([" + ("^" + body[1:] if body.startswith("!") else body).replace("\\", "\\\\") + "])"
        else:
            regex += re.escape(token)
    out = []
    for col in columns:
        m = re.fullmatch(regex, col, flags=re.IGNORECASE | re.DOTALL)
        out.append("".join(m.groups()).lower() if m else col.lower())
    return out


def _pairing(q_keys: list[str], keys: list[str]) -> list[int] | None:
    """The order that puts ``keys`` in ``q_keys``' order, or None where they are not the same
    names; a suffix every key of a channel shares (``joint*_pos*``: "ition", "ocity") is left out."""
    for a, b in ((q_keys, keys), (_strip_suffix(q_keys), _strip_suffix(keys))):
        if sorted(a) == sorted(b) and len(set(a)) == len(a):
            return [b.index(k) for k in a]
    return None


def _strip_suffix(keys: list[str]) -> list[str]:
    n = 0
    while all(len(k) > n for k in keys) and len({k[len(k) - n - 1] for k in keys}) == 1:
        n += 1
    return [k[: len(k) - n] for k in keys]


def match(table: Table, pattern: str) -> list[str]:
    """Column names a pattern picks, in order (see :func:`parse_mapping`): a glob's in the file's
    column order."""
    names = list(table.columns)
    if re.fullmatch(r"\d+:\d+", pattern):
        start, stop = (int(v) for v in pattern.split(":"))
        return names[start:stop] if stop <= len(names) else []
    if "|" in pattern or pattern in table.columns:
        picked = [p.strip() for p in pattern.split("|")]
        return picked if all(p in table.columns for p in picked) else []
    return fnmatch.filter(names, pattern)


def _default_names(table: Table, channel: str) -> tuple[str | None, list[str]]:
    """The first common name pattern that matches, and its columns in the file's order."""
    lower = {n.lower(): n for n in table.columns}
    for pattern in DEFAULT_NAMES[channel]:
        hits = [lower[n] for n in fnmatch.filter(list(lower), pattern)]
        if hits:
            return pattern, hits
    return None, []


def _listing(table: Table) -> str:
    names = list(table.columns)
    shown = ", ".join(names[:12]) + (f", ... ({len(names)} in all)" if len(names) > 12 else "")
    return shown or "none"


def _stack(table: Table, names: list[str], channel: str) -> np.ndarray:
    parts = []
    for n in names:
        a = table.columns[n]
        if channel not in ("episode", "split") and a.dtype.kind not in "iufb":
            raise ImportError_(f"{table.path}: column {n!r} ({channel}) is not numeric")
        parts.append(a.reshape(len(a), -1))
    return np.concatenate(parts, axis=1) if len(parts) > 1 else parts[0]


def _split_values(values: np.ndarray, path: str) -> np.ndarray:
    text = np.char.lower(np.asarray(values).astype(str))
    unknown = sorted(set(np.unique(text)) - TEST_VALUES - TRAIN_VALUES)
    if unknown:
        raise ImportError_(f"{path}: split values {unknown[:5]} are not train/test (or 0/1)")
    return np.isin(text, list(TEST_VALUES)).astype(np.int8)


def _per_joint(values: tuple[float, ...] | None, nj: int, flag: str, default: float) -> np.ndarray:
    if values is None:
        return np.full(nj, default)
    if len(values) == 1:
        return np.full(nj, values[0])
    if len(values) != nj:
        raise ImportError_(f"{flag}: {len(values)} values for {nj} joints (give one, or one per joint)")
    return np.asarray(values, dtype=np.float64)


def _to_si(c: dict[str, np.ndarray], config: ImportConfig, path: str) -> None:
    nj = c["q"].shape[1]
    c["time"] = np.asarray(c["time"], dtype=np.float64) * TIME_UNITS[config.time_units]
    scale = np.pi / 180.0 if config.angles == "deg" else 1.0
    signs = _per_joint(config.signs, nj, "--signs", 1.0)
    offsets = _per_joint(config.offsets, nj, "--offsets", 0.0)
    for k in ("q", "qd", "qdd"):
        if k in c:
            c[k] = c[k] * scale * signs
    with np.errstate(all="ignore"):  # an overflow (a huge offset) is refused with the values, by joint and row
        c["q"] = c["q"] + offsets
    if "tau" in c and (config.torque_constant is not None or config.gear_ratio is not None):
        raise ImportError_(f"{path}: --torque-constant and --gear-ratio turn a motor current into torque, but the "
                           "torque is read from its own columns (tau); leave them out, or map the current alone "
                           "(--map current=PATTERN, without tau)")  # fmt: skip
    if "tau" not in c:
        if config.torque_constant is None or config.gear_ratio is None:
            raise ImportError_(
                f"{path}: the torque comes from motor current: give --torque-constant (N m/A) and --gear-ratio"
            )
        kt = _per_joint(config.torque_constant, nj, "--torque-constant", 1.0)
        gear = _per_joint(config.gear_ratio, nj, "--gear-ratio", 1.0)
        c["tau"] = c["current"] * kt * gear
    c["tau"] = c["tau"] * signs
    c.pop("current", None)


def _finite_rows(c: dict[str, np.ndarray], config: ImportConfig, path: str) -> list[str]:
    """Rows with NaN/inf refused (or dropped with ``--drop-nan``); values beyond the log's limit
    refused, naming the channel, joint and row."""
    notes = _drop_nonfinite(c, config, path)
    for k in ("time", "q", "qd", "qdd", "tau"):
        if k in c:
            check_values(c[k], k, k, path)
    return notes


def _drop_nonfinite(c: dict[str, np.ndarray], config: ImportConfig, path: str) -> list[str]:
    signals = [c[k].reshape(len(c[k]), -1) for k in ("time", "q", "qd", "qdd", "tau") if k in c]
    bad = ~np.all(np.isfinite(np.concatenate(signals, axis=1)), axis=1)
    n_bad = int(bad.sum())
    if not n_bad:
        return []
    if not config.drop_nan:
        first = int(np.flatnonzero(bad)[0])
        raise ImportError_(f"{path}: {n_bad} rows with NaN or inf (first at row {first}); drop them with --drop-nan")
    if n_bad == len(bad):
        raise ImportError_(f"{path}: every row has NaN or inf")
    for k in list(c):
        c[k] = c[k][~bad]
    return [f"{path}: dropped {n_bad} rows with NaN or inf ({100 * n_bad / len(bad):.2g}%)"]


def _trajectories(c: dict[str, np.ndarray], path: str) -> list[dict[str, np.ndarray]]:
    """One trajectory per file, or one per value of the trajectory column (order of first appearance)."""
    if "episode" not in c:
        return [c]
    values = np.asarray(c["episode"])
    values = values if values.dtype.kind in "iuf" else values.astype(str)  # numbers as they are: 20x faster
    _, first, inverse = np.unique(values, return_index=True, return_inverse=True)
    out = []
    for k in np.argsort(first):
        rows = np.flatnonzero(inverse.ravel() == k)
        out.append({name: a[rows] for name, a in c.items() if name != "episode"})
    return out


def _regular_time(t: dict[str, np.ndarray], period: float, resample: bool, where: str) -> list[str]:
    """Refuse time that does not increase; resample (or refuse) a clock off the log's period."""
    time = t["time"]
    step = np.diff(time)
    repeated, backwards = int((step == 0).sum()), int((step < 0).sum())
    if repeated or backwards:
        raise ImportError_(
            f"{where}: time is not increasing ({repeated} repeated and {backwards} backward steps, first at row "
            f"{int(np.flatnonzero(step <= 0)[0]) + 1})"
        )
    gaps = int((step > 1.5 * period).sum())
    jitter = int((np.abs(step - period) > 0.01 * period).sum()) - gaps
    if not gaps and jitter <= 0:
        return []
    what = f"{gaps} gaps over 1.5 periods, {max(jitter, 0)} steps off the {period * 1e3:.4g} ms period by over 1%"
    median = float(np.median(step))
    if not resample and abs(median - period) > 0.01 * period:  # a regular clock of another period: --period is wrong
        raise ImportError_(f"{where}: --period {period * 1e3:.4g} ms, but the time column steps by "
                           f"{median * 1e3:.4g} ms (median): give that period or none")  # fmt: skip
    if not resample:
        raise ImportError_(
            f"{where}: irregular time: {what}; pass --resample (linear interpolation onto it) or fix the log"
        )
    n_grid = int(np.floor((time[-1] - time[0]) / period + 1e-6)) + 1
    if n_grid > MAX_RESAMPLE_GROWTH * len(time):
        raise ImportError_(f"{where}: --resample at {period:g} s would make {n_grid:,} samples of {len(time):,} "
                           f"(over {MAX_RESAMPLE_GROWTH}x); check --period and --time-units")  # fmt: skip
    grid = time[0] + period * np.arange(n_grid)
    for name, a in list(t.items()):
        if name == "time":
            continue
        if name == "split":
            t[name] = a[np.clip(np.searchsorted(time, grid), 0, len(time) - 1)]
        else:
            t[name] = np.stack([np.interp(grid, time, a[:, j]) for j in range(a.shape[1])], axis=1)
    t["time"] = grid
    return [f"{where}: resampled onto {len(grid)} samples at {period * 1e3:.4g} ms ({what})"]


def _cutoff(trajectories: list[dict[str, np.ndarray]], period: float, config: ImportConfig) -> tuple[float, dict]:
    """The derivation filter's cutoff: ``--cutoff``, else the end of the log's qd band
    (:func:`spectrum_cutoff`); with how it was chosen (the log's ``derivation`` attribute)."""
    if config.cutoff_hz is not None:
        return config.cutoff_hz, {"cutoff_hz": config.cutoff_hz, "filter": config.derive, "chosen": "--cutoff"}
    if all("qd" in t and "qdd" in t for t in trajectories):
        return 0.25 / period, {}
    logged = all("qd" in t for t in trajectories)
    # a forward difference: its noise's power rises to the Nyquist frequency (a central difference's falls to 0 there)
    velocity = [t["qd"] if logged else np.diff(t["q"], axis=0) / period for t in trajectories]
    cutoff, edges, resolution = spectrum_cutoff(velocity, period, logged)
    source = "qd" if logged else "q's differences"
    chosen = (f"chosen from the spectrum of {source}: where it falls to {NOISE_MARGIN:g}x its noise floor (the "
              f"median power above half the Nyquist frequency), {BAND_MARGIN:g}x the highest joint's, at "
              f"{resolution:.2g} Hz resolution; --cutoff overrides")  # fmt: skip
    return cutoff, {"cutoff_hz": cutoff, "filter": config.derive, "chosen": chosen,
                    "band_edge_hz": [float(e) for e in edges]}  # fmt: skip


def spectrum_cutoff(velocity: list[np.ndarray], period: float, logged: bool = True) -> tuple[float, np.ndarray, float]:
    """The cutoff where the joint velocity's power falls to its noise floor: Welch spectra (4 s
    segments, or the longest trajectory's length; shorter trajectories left out) averaged over
    trajectories by their length and over 1 Hz
    (at least 3 bins); per joint the
    floor is the median power above half the Nyquist frequency (white measurement noise is flat
    there, the motion is not), the band's edge the last frequency above :data:`NOISE_MARGIN` times
    it. The cutoff is :data:`BAND_MARGIN` times the highest joint's edge (no joint's motion cut),
    within [2 frequency bins, 0.4 Nyquist] (a joint at rest has no band). Returns the cutoff, each
    joint's edge, the bin width."""
    from scipy.signal import welch

    n = max(len(v) for v in velocity)  # the longest trajectory sets the resolution (a short one would for all)
    segment = int(min(n, 2 ** int(np.ceil(np.log2(max(64.0, 4.0 / period))))))
    total = np.zeros((segment // 2 + 1, velocity[0].shape[1]))
    for v in (v for v in velocity if len(v) >= segment):  # those shorter than a segment are left out
        freq, power = welch(v, fs=1.0 / period, nperseg=segment, axis=0, detrend="linear")
        total += power * len(v)
    nyquist = 0.5 / period
    width = max(3, int(np.ceil(1.0 / (freq[1] - freq[0]))))  # a 1 Hz running mean: a periodogram's bins scatter
    total = np.stack([np.convolve(p, np.ones(width) / width, mode="same") for p in total.T], axis=1)
    floor = np.median(total[freq >= 0.5 * nyquist], axis=0)
    edges = np.zeros(total.shape[1])
    for j in range(total.shape[1]):
        above = np.flatnonzero(total[:, j] > NOISE_MARGIN * max(floor[j], np.finfo(float).tiny))
        edges[j] = freq[above[-1]] if len(above) else 0.0
    resolution = float(freq[1] - freq[0])
    cutoff = float(np.clip(BAND_MARGIN * edges.max(), 2 * resolution, 0.4 * nyquist))
    if logged and BAND_MARGIN * edges.max() >= 0.4 * nyquist:  # (q's differences: a noise-free log)
        warnings.warn(
            f"the qd spectrum falls to no noise floor below 0.4 Nyquist ({0.4 * nyquist:g} Hz): a velocity that"
            " was itself filtered or differenced, or vibration? The derivation's cutoff sits at that limit; give"
            " --cutoff (or import without the qd column, so that qd is derived from q)",
            UserWarning,
            stacklevel=2,
        )
    return float(f"{cutoff:.2g}"), edges, resolution


def _derive(t: dict[str, np.ndarray], period: float, cutoff: float, where: str, how: str = "zero-phase",
            chosen: str = "") -> dict[str, str]:  # fmt: skip
    """qd from q, qdd from qd (each filtered, then differentiated: zero-phase, or causal: the filter
    run forwards from rest at the first sample, then backward differences), each checked like a
    channel read (:func:`check_values`); returns what was derived."""
    from scipy.signal import butter, sosfilt, sosfilt_zi, sosfiltfilt

    nyquist = 0.5 / period
    if cutoff >= nyquist:
        raise ImportError_(f"--cutoff: {cutoff:g} Hz is not below the Nyquist frequency {nyquist:g} Hz of the log")
    if "qd" in t and "qdd" in t:
        return {}
    if cutoff / nyquist < MIN_CUTOFF_RATIO:
        raise ImportError_(f"--cutoff: {cutoff:g} Hz is below {MIN_CUTOFF_RATIO:g} of the Nyquist frequency "
                           f"{nyquist:g} Hz of the log (its sample period {period:g} s): the filter cannot be built; "
                           "check --time-units and --period, or raise --cutoff")  # fmt: skip
    try:
        sos = butter(4, cutoff, fs=1.0 / period, output="sos")
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ImportError_(f"--cutoff: {cutoff:g} Hz at a sample period of {period:g} s: the filter cannot be built "
                           f"({exc}); check --time-units and --period") from None  # fmt: skip
    said = f" ({chosen})" if chosen else ""
    text = (f"zero-phase 4th-order Butterworth low-pass at {cutoff:g} Hz{said}, then central differences (offline: "
            "it reads later samples)" if how == "zero-phase" else
            f"causal 4th-order Butterworth low-pass at {cutoff:g} Hz{said}, run forwards only (a lag of about "
            f"{1e3 * 2.613 / (2 * np.pi * cutoff):.3g} ms), then backward differences")  # fmt: skip
    derived = {}
    pad = int(min(len(t["time"]) - 1, max(3 * (2 * len(sos) + 1), 3.0 / (cutoff * period))))  # 3 time constants
    fit = int(min(len(t["time"]), max(5, 0.5 / (cutoff * period))))
    for target, source in (("qd", "q"), ("qdd", "qd")):
        if target in t:
            continue
        with np.errstate(all="ignore"):  # an overflow is refused just below, by channel, joint and row
            x = t[source]
            if how == "zero-phase":
                smooth = sosfiltfilt(sos, _extended(x, pad, fit), axis=0, padtype=None)[pad : pad + len(x)]
                t[target] = np.gradient(smooth, t["time"], axis=0)
            else:
                zi = sosfilt_zi(sos)[:, :, None] * x[0][None, None, :]
                smooth = sosfilt(sos, x, axis=0, zi=zi)[0]
                t[target] = (
                    np.diff(smooth, axis=0, prepend=smooth[:1])
                    / np.diff(t["time"], prepend=t["time"][0] - period)[:, None]
                )
        check_values(t[target], target, f"derived {target} (from {source})", where)
        derived[target] = f"from {source}: {text}"
    return derived


def _extended(x: np.ndarray, pad: int, fit: int) -> np.ndarray:
    """``x`` (N, J) with ``pad`` samples before and after, a quadratic fitted to its first and last
    ``fit`` samples extrapolated: the zero-phase filter's start and end transients stay small (an odd
    reflection keeps the slope but flips the curvature, which the acceleration then shows)."""
    k = np.arange(fit, dtype=np.float64)
    outside = -np.arange(pad, 0, -1, dtype=np.float64)

    def ahead(edge: np.ndarray) -> np.ndarray:
        coef = np.polynomial.polynomial.polyfit(k, edge, 2)
        return np.asarray(np.polynomial.polynomial.polyval(outside, coef)).T.reshape(pad, -1)

    return np.concatenate([ahead(x[:fit]), x, ahead(x[::-1][:fit])[::-1]])


def check_values(a: np.ndarray, channel: str, what: str, where: str, names: Sequence[str] | None = None) -> None:
    """Refuse a channel holding NaN/inf or a value beyond the log's +-limit, naming the column and
    row (every reader of the log refuses those: an import must not write what they refuse)."""
    a2 = a.reshape(len(a), -1)
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(a2) <= MAGNITUDE_LIMIT)
    if not bad.any():
        return
    row = int(np.flatnonzero(bad.any(axis=1))[0])
    col = int(np.flatnonzero(bad[row])[0])
    column = "" if a.ndim == 1 else f", joint {names[col] if names else col + 1}"
    value = a2[row, col]
    raise ImportError_(f"{where}: {what}{column} is {value:g} at row {row} ({int(bad.sum())} such values); every "
                       f"{channel} must be finite and within +-{MAGNITUDE_LIMIT:g} (check the units and scaling: "
                       "--angles, --time-units, --torque-constant, --gear-ratio)")  # fmt: skip


def robot_for(path: str | None, names: Sequence[str]) -> RobotDescription | None:
    """The arm of ``--mjcf`` for a log of joints ``names``: as many hinges, of the same names in the
    same order (a log's generated names, ``joint_1``.., match any); one line where they do not."""
    robot = _robot(path, len(names))
    if robot is not None:
        check_joint_names(list(names), robot, str(path))
    return robot


def check_joint_names(names: list[str], robot: RobotDescription, path: str) -> None:
    """The log's joints must be the MJCF's, by name and in order (the model's torque of joint j is
    compared with the log's joint j); generated names (``joint_1``..) are matched by order."""
    model = list(robot.joint_names)
    if names == model or names == [f"joint_{j}" for j in range(1, len(names) + 1)]:
        return
    shown = lambda n: ",".join(n[:8]) + (",..." if len(n) > 8 else "")  # noqa: E731
    if sorted(names) == sorted(model):
        raise ImportError_(f"--mjcf: {path} has the log's joints in another order ({shown(model)}; the log: "
                           f"{shown(names)}): the torques would land on the wrong joints; map the columns in the "
                           "MJCF's order")  # fmt: skip
    raise ImportError_(f"--mjcf: {path} names its joints {shown(model)}, the log {shown(names)}; give the arm's own "
                       "MJCF, or name the log's joints as the MJCF does (import --joint-names)")  # fmt: skip


def _robot(path: str | None, nj: int) -> RobotDescription | None:
    """The arm of ``--mjcf`` (one description and one set of checks with ``sweep --robot``)."""
    if path is None:
        return None
    try:
        robot = describe_robot(path)
    except RobotError as exc:
        raise ImportError_(f"--mjcf: {path}: {exc.reason}") from None
    if robot.n_joints != nj:
        raise ImportError_(f"--mjcf: {path} has {robot.n_joints} joints ({robot.n_joints} hinges), the log has {nj}")
    return robot


def _groups(groups: tuple[tuple[int, ...], ...] | None, nj: int, robot: RobotDescription | None) -> list[list[int]]:
    if groups is None:
        return robot.groups_1based if robot is not None else [[j] for j in range(1, nj + 1)]
    flat = sorted(j for g in groups for j in g)
    if flat != list(range(1, nj + 1)):
        raise ImportError_(f"--groups: {';'.join(','.join(map(str, g)) for g in groups)} must hold each of the "
                           f"{nj} joints once")  # fmt: skip
    return [list(g) for g in groups]


def _assemble(
    trajectories: list[dict[str, np.ndarray]], nj: int
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The log's columns and episode table from the trajectories, in order."""
    counts = [len(t["time"]) for t in trajectories]
    cat = lambda k: np.concatenate([t[k] for t in trajectories])  # noqa: E731
    episode = np.concatenate([np.full(n, i, np.int32) for i, n in enumerate(counts)])
    columns: dict[str, np.ndarray] = {
        "time": cat("time"),
        "q": cat("q"),
        "qd": cat("qd"),
        "qdd": cat("qdd"),
        "tau": cat("tau"),
        "episode": episode,
        "segment": episode.copy(),
        "moving_joint": np.full(len(episode), -1, np.int8),  # not a one-joint-at-a-time protocol
        "speed_level": np.zeros(len(episode), np.int8),
    }
    if any("split" in t for t in trajectories):
        columns["split"] = np.concatenate([t.get("split", np.zeros(len(t["time"]), np.int8)) for t in trajectories])
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    table: dict[str, np.ndarray] = {
        "index": np.arange(len(trajectories), dtype=np.int32),
        "group": np.full(len(trajectories), -1, np.int32),
        "speed_level": np.zeros(len(trajectories), np.int32),
        "n_samples": np.asarray(counts, np.int64),
        "start_time": np.array([t["time"][0] for t in trajectories]),
        "start_q": np.stack([t["q"][0] for t in trajectories]).reshape(-1, nj),
        "kind": np.array(["imported"] * len(trajectories)).astype("S"),
        "start_row": start,
    }
    return columns, table


def _attributes(config: ImportConfig, files: list[Path], names: list[str], groups: list[list[int]], period: float,
                derived: dict[str, str], mjcf: str | None, racer5: bool, n: int) -> dict[str, Any]:  # fmt: skip
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()}
    config_json = json.dumps({"protocol": "imported", "mode": "measured", "import": settings}, sort_keys=True)
    digest = hashlib.sha256(config_json.encode())
    for f in files:
        for p in sorted(f.rglob("*")) if f.is_dir() else [f]:
            if p.is_file():
                digest.update(p.read_bytes())
    attrs: dict[str, Any] = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "config": config_json,
        "seed": 0,
        "protocol": "imported",
        "mode": "measured",
        "sample_period": period,
        "joint_names": json.dumps(names),
        "joint_groups": json.dumps(groups),
        "drop_inputs": json.dumps(["q1"] if racer5 else []),  # an arm's own base axis may not be vertical
        "sweep_id": digest.hexdigest()[:16],
        "sources": json.dumps([str(f) for f in files]),
        "derived": json.dumps(derived),
        "imported": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "racer5_version": __version__,
        "mujoco_version": mujoco.__version__,
    }
    if mjcf is not None:
        attrs["mjcf"] = mjcf
    return attrs
