"""Small, strict configuration dataclasses shared by every package.

A configuration is a frozen dataclass. ``from_mapping`` builds one from a TOML/JSON mapping,
rejecting unknown fields and values of the wrong type, and each class validates its ranges in
``__post_init__``. Every failure raises :class:`ConfigError` with a one-line message that names
the field by its dotted path and the allowed range, e.g.
``effects.friction.viscous.joint_2: -1.0 is out of range, allowed >= 0``.

Per-joint values are tuples of six floats. In a mapping they may be written as a list of six
numbers, as one number (used for every joint), or as a table keyed by joint name
(``{joint_2 = 4.0}``), which overrides only the joints it names.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from racer5.errors import UserError

JOINT_NAMES: tuple[str, ...] = tuple(f"joint_{i}" for i in range(1, 7))
NJ = len(JOINT_NAMES)

JointVector = tuple[float, float, float, float, float, float]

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
        check_range(f"{path}.{JOINT_NAMES[i]}", float(v), los[i], his[i], lo_open=lo_open)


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


def from_mapping(cls: type[T], data: Mapping[str, Any] | None, path: str = "") -> T:
    """Build the dataclass ``cls`` from a mapping, recursively; unknown keys are errors."""
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path or 'config'}: expected a table, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f"{path}." if path else ""
        raise ConfigError(f"{where}{unknown[0]}: unknown field; known fields are {', '.join(sorted(fields))}")
    kwargs: dict[str, Any] = {}
    defaults = cls()  # every field has a default
    for name, value in data.items():
        sub = f"{path}.{name}" if path else name
        kwargs[name] = _coerce(hints[name], value, sub, getattr(defaults, name))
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
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        return from_mapping(hint, value, path)  # type: ignore[arg-type]
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        non_none = [a for a in args if a is not type(None)]
        return _coerce(non_none[0], value, path, default)
    if hint is JointVector or (origin is tuple and len(args) == NJ and all(a is float for a in args)):
        return _joint_vector_from(value, path, default)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {type(value).__name__}")
        inner = args[0] if args else Any
        return tuple(_coerce(inner, v, f"{path}[{i}]", None) for i, v in enumerate(value))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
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
    if isinstance(value, Mapping):
        base = list(default) if default is not None else [0.0] * NJ
        for key, v in value.items():
            if key not in JOINT_NAMES:
                raise ConfigError(f"{path}.{key}: unknown joint; joints are {', '.join(JOINT_NAMES)}")
            base[JOINT_NAMES.index(key)] = _number(v, f"{path}.{key}")
        return tuple(base)  # type: ignore[return-value]
    if isinstance(value, (list, tuple)):
        if len(value) != NJ:
            raise ConfigError(f"{path}: expected {NJ} per-joint values, got {len(value)}")
        return tuple(_number(v, f"{path}.{JOINT_NAMES[i]}") for i, v in enumerate(value))  # type: ignore[return-value]
    return (_number(value, path),) * NJ  # type: ignore[return-value]


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{path}: expected a number, got {value!r}")
    return float(value)


def to_mapping(config: Any) -> dict[str, Any]:
    """The dataclass as plain JSON-ready data (tuples become lists)."""
    return _plain(dataclasses.asdict(config))


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML config file as a mapping; every way it can be unreadable is one ConfigError line."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a config file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: malformed TOML: {str(exc).splitlines()[0]}") from None


def merge_mappings(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """``top`` over ``base``, tables merged key by key (a file over a preset, flags over a file)."""
    out = dict(base)
    for k, v in top.items():
        out[k] = merge_mappings(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out
