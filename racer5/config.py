"""Small, strict configuration dataclasses shared by every package.

A configuration is a frozen dataclass. ``from_mapping`` builds one from a TOML/JSON mapping,
rejecting unknown fields and values of the wrong type, and each class validates its ranges in
``__post_init__``. Every failure raises :class:`ConfigError` with a one-line message that names
the field by its dotted path and the allowed range, e.g.
``effects.friction.viscous.joint_2: -1.0 is out of range, allowed >= 0``.

Per-joint values are tuples of one float per joint of the robot (six for the Racer-5; as many
as a ``racer5 sweep --robot ARM.xml`` arm has). In a mapping they may be written as a list of
one number per joint, as one number (used for every joint), or as a table keyed by joint name
(``{joint_2 = 4.0}``), which overrides only the joints it names. Which joints there are is
:func:`joint_context`'s (the Racer-5's ``joint_1`` .. ``joint_6`` unless a robot says otherwise).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, TypeVar

import numpy as np

from racer5.errors import UserError

JOINT_NAMES: tuple[str, ...] = tuple(f"joint_{i}" for i in range(1, 7))
NJ = len(JOINT_NAMES)

# One float per joint. The annotation marks the field as per-joint for the parser (a plain
# ``tuple[float, ...]`` such as ``speed_levels`` is a list of any length).
PER_JOINT = "per-joint"
JointVector = Annotated[tuple[float, ...], PER_JOINT]

_JOINTS: contextvars.ContextVar[tuple[str, ...]] = contextvars.ContextVar("racer5_joints", default=JOINT_NAMES)


def current_joints() -> tuple[str, ...]:
    """The joint names per-joint values refer to (the Racer-5's unless in a :func:`joint_context`)."""
    return _JOINTS.get()


@contextlib.contextmanager
def joint_context(names: Sequence[str]) -> Iterator[None]:
    """Parse and check per-joint values of a robot with these joints (in order)."""
    token = _JOINTS.set(tuple(names))
    try:
        yield
    finally:
        _JOINTS.reset(token)


def joint_label(i: int) -> str:
    names = current_joints()
    return names[i] if i < len(names) else f"joint_{i + 1}"


T = TypeVar("T")


class ConfigError(UserError, ValueError):
    """A configuration value a user wrote is invalid. The message is one line."""


def check_joint_range(
    path: str,
    values: Sequence[float] | np.ndarray,
    lo: float | Sequence[float] | np.ndarray | None = None,
    hi: float | Sequence[float] | np.ndarray | None = None,
    *,
    lo_open: bool = False,
) -> None:
    """Raise ConfigError naming ``path.joint_i`` if a per-joint value leaves [lo, hi]."""
    n = len(values)
    los = [None] * n if lo is None else np.broadcast_to(np.asarray(lo, dtype=float), (n,)).tolist()
    his = [None] * n if hi is None else np.broadcast_to(np.asarray(hi, dtype=float), (n,)).tolist()
    for i, v in enumerate(values):
        check_range(f"{path}.{joint_label(i)}", float(v), los[i], his[i], lo_open=lo_open)


def check_range(
    path: str,
    value: float,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
) -> None:
    """Raise ConfigError if ``value`` is not finite or leaves [lo, hi] (or (lo, hi])."""
    if not math.isfinite(value):
        raise ConfigError(f"{path}: {value} is not a finite number")
    bad_lo = lo is not None and (value <= lo if lo_open else value < lo)
    bad_hi = hi is not None and value > hi
    if bad_lo or bad_hi:
        raise ConfigError(f"{path}: {value:g} is out of range, allowed {_describe(lo, hi, lo_open)}")


def _describe(lo: float | None, hi: float | None, lo_open: bool) -> str:
    op = ">" if lo_open else ">="
    if lo is not None and hi is not None:
        return f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
    if lo is not None:
        return f"{op} {lo:g}"
    return f"<= {hi:g}"


def from_mapping(cls: type[T], data: Mapping[str, Any] | None, path: str = "", defaults: T | None = None) -> T:
    """Build the dataclass ``cls`` from a mapping, recursively; unknown keys are errors.

    A field the mapping does not name takes its value from ``defaults`` (an instance; by default
    ``cls()``, whose every field has a default), and a table of per-joint values or a nested
    table overrides only what it names, over that default.
    """
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path or 'config'}: expected a table, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    hints = typing.get_type_hints(cls, include_extras=True)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f"{path}." if path else ""
        raise ConfigError(f"{where}{unknown[0]}: unknown field; known fields are {', '.join(sorted(fields))}")
    base = defaults if defaults is not None else cls()
    kwargs: dict[str, Any] = {name: getattr(base, name) for name in fields} if defaults is not None else {}
    for name, value in data.items():
        sub = f"{path}.{name}" if path else name
        kwargs[name] = _coerce(hints[name], value, sub, getattr(base, name))
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(qualify(path, str(exc))) from None


def qualify(path: str, message: str) -> str:
    """Prefix ``message`` (which names a field relative to some level) with the rest of ``path``.

    >>> qualify("effects.friction", "friction.viscous: bad")
    'effects.friction.viscous: bad'
    """
    if not path:
        return message
    parts = path.split(".")
    for i in range(len(parts)):
        tail = ".".join(parts[i:])
        if message.startswith((tail + ".", tail + ":")):
            return ".".join([*parts[:i], message]) if i else message
    return f"{path}.{message}"


def _coerce(hint: Any, value: Any, path: str, default: Any) -> Any:
    if typing.get_origin(hint) is Annotated:
        if PER_JOINT in hint.__metadata__:
            return _joint_vector_from(value, path, default)
        hint = typing.get_args(hint)[0]
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if isinstance(hint, type) and hasattr(hint, "from_table"):  # a table type that parses itself
        return hint.from_table(value, path, default)
    if dataclasses.is_dataclass(hint):
        return from_mapping(hint, value, path, default if isinstance(default, hint) else None)  # type: ignore[arg-type]
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        non_none = [a for a in args if a is not type(None)]
        return _coerce(non_none[0], value, path, default)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {type(value).__name__}")
        inner = args[0] if args else Any
        return tuple(_coerce(inner, v, f"{path}[{i}]", None) for i, v in enumerate(value))
    if hint is float:
        return _number(value, path)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        if not -INT_LIMIT < value < INT_LIMIT:
            raise ConfigError(f"{path}: {value} is out of range, allowed beyond -2**63 and below 2**63")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    return value


def _joint_vector_from(value: Any, path: str, default: Any) -> JointVector:
    names = current_joints()
    if isinstance(value, Mapping):
        if default is None or len(default) != len(names):
            raise ConfigError(f"{path}: give all {len(names)} joints' values (a list or one number), not a table")
        base = list(default)
        for key, v in value.items():
            if key not in names:
                raise ConfigError(f"{path}.{key}: unknown joint; joints are {', '.join(names)}")
            base[names.index(key)] = _number(v, f"{path}.{key}")
        return tuple(base)
    if isinstance(value, (list, tuple)):
        if len(value) != len(names):
            raise ConfigError(f"{path}: expected {len(names)} per-joint values, got {len(value)}")
        return tuple(_number(v, f"{path}.{names[i]}") for i, v in enumerate(value))
    return (_number(value, path),) * len(names)


def check_joint_counts(config: Any, n: int, path: str = "") -> None:
    """Raise ConfigError where a per-joint field of ``config`` (recursively) does not hold ``n`` values."""
    hints = typing.get_type_hints(type(config), include_extras=True)
    for f in dataclasses.fields(config):
        value, sub = getattr(config, f.name), f"{path}.{f.name}" if path else f.name
        hint = hints[f.name]
        per_joint = any(
            typing.get_origin(h) is Annotated and PER_JOINT in h.__metadata__ for h in (hint, *typing.get_args(hint))
        )
        if per_joint and value is not None and len(value) != n:
            raise ConfigError(f"{sub}: {len(value)} per-joint values for a robot of {n} joints")
        if dataclasses.is_dataclass(value):
            check_joint_counts(value, n, sub)


def _number(value: Any, path: str) -> float:
    """A config number: an int or float, finite (TOML writes nan and inf; every field's own range
    is its class's to check)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{path}: expected a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:  # an integer beyond a float
        raise ConfigError(f"{path}: {value} is not a finite number") from None
    if not math.isfinite(number):
        raise ConfigError(f"{path}: {value} is not a finite number")
    return number


def to_mapping(config: Any) -> dict[str, Any]:
    """The dataclass as plain JSON-ready data (tuples become lists)."""
    plain: dict[str, Any] = _plain(config)
    return plain


def _plain(x: Any) -> Any:
    if hasattr(x, "to_table"):
        return _plain(x.to_table())
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, Mapping):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


INT_LIMIT = 2**63  # an integer field beyond int64 overflows numpy
MAX_CONFIG_BYTES = 1 << 20  # a config file is a page of settings, not data
MAX_DEPTH = 16  # tables and lists nested deeper than any config's fields


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML config file as a mapping; every way it can be unreadable is one ConfigError line
    (also one larger than :data:`MAX_CONFIG_BYTES` or nested deeper than :data:`MAX_DEPTH`)."""
    try:
        with open(path, "rb") as fh:
            text = fh.read(MAX_CONFIG_BYTES + 1)
        if len(text) > MAX_CONFIG_BYTES:
            raise ConfigError(f"{path}: over {MAX_CONFIG_BYTES >> 20} MB; a config file is at most that")
        data = tomllib.loads(text.decode("utf-8"))
        depth = _depth(data)
        if depth > MAX_DEPTH:
            raise ConfigError(f"{path}: nested {depth} deep; a config nests at most {MAX_DEPTH} tables and lists")
        return data
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a config file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: malformed TOML: {str(exc).splitlines()[0]}") from None
    except RecursionError:  # tables nested thousands deep: no config is
        raise ConfigError(f"{path}: malformed TOML: nested too deeply") from None


def _depth(x: Any, limit: int = MAX_DEPTH + 1) -> int:
    """How deep tables and lists nest in ``x`` (counted up to ``limit``)."""
    if limit <= 0 or not isinstance(x, dict | list):
        return 0
    items = x.values() if isinstance(x, dict) else x
    return 1 + max((_depth(v, limit - 1) for v in items), default=0)


def merge_mappings(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """``top`` over ``base``, tables merged key by key (a file over a preset, flags over a file)."""
    out = dict(base)
    for k, v in top.items():
        out[k] = merge_mappings(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out
