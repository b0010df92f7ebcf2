"""Sweep configuration: a TOML file, validated in one place, with presets.

Angles in the file are in **degrees** (as an operator would type them on the teach pendant);
everything inside the code is in radians. Joint groups are written with the paper's 1-based
joint numbers, ``[[1], [2, 3], [4, 5, 6]]``. Every field has a default; unknown fields are
errors. ``racer5 sweep --preset smoke|demo|paper`` picks a built-in grid.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from racer5.acquisition.profiles import PROFILES, distance_to_reach, reachable_speed
from racer5.config import JOINT_NAMES, ConfigError, check_range, from_mapping, merge_mappings, read_toml, to_mapping
from racer5.sim.effects import EffectsConfig
from racer5.sim.robot import DEFAULT_JOINT_GROUPS, MAX_PAYLOAD_KG, JointLimits, joint_limits, load_model
from racer5.sim.simulate import ControllerConfig

MODES = ("closed-loop", "ideal")
PROTOCOLS = ("grid", "excitation")


@dataclass(frozen=True)
class JointGrid:
    """Grid of one joint, degrees: initial, initial + step, ... up to and including final."""

    initial: float = 0.0
    final: float = 0.0
    step: float = 10.0

    def points(self, name: str = "joint") -> np.ndarray:
        """Grid points in radians. The final angle is always included."""
        if self.step == 0 or not math.isfinite(self.step):
            raise ConfigError(f"grid.{name}.step: {self.step:g} must be non-zero")
        if self.final != self.initial and (self.final - self.initial) * self.step < 0:
            raise ConfigError(
                f"grid.{name}.step: {self.step:g} has the wrong sign to go from {self.initial:g} to {self.final:g}"
            )
        n = math.floor((self.final - self.initial) / self.step + 1e-9) if self.final != self.initial else 0
        pts = [self.initial + k * self.step for k in range(n + 1)]
        if abs(pts[-1] - self.final) > 1e-9:
            pts.append(self.final)
        return np.radians(pts)


@dataclass(frozen=True)
class GridConfig:
    joint_1: JointGrid = field(default_factory=lambda: JointGrid(-45, 45, 45))
    joint_2: JointGrid = field(default_factory=lambda: JointGrid(-10, 50, 30))
    joint_3: JointGrid = field(default_factory=lambda: JointGrid(-120, -60, 30))
    joint_4: JointGrid = field(default_factory=lambda: JointGrid(-60, 60, 60))
    joint_5: JointGrid = field(default_factory=lambda: JointGrid(30, 110, 40))
    joint_6: JointGrid = field(default_factory=lambda: JointGrid(-90, 90, 90))

    def joint(self, i: int) -> JointGrid:
        grid: JointGrid = getattr(self, JOINT_NAMES[i])
        return grid


@dataclass(frozen=True)
class ExcitationConfig:
    """Finite-Fourier-series excitation (not the paper's protocol; for comparison)."""

    episodes: int = 8
    duration: float = 10.0  # s per episode (one period of the base frequency)
    harmonics: int = 5
    ramp: float = 0.5  # s of smooth fade-in and fade-out so every episode starts and ends at rest
    amplitude: float = 0.5  # fraction of the half-range each joint may use around its centre

    def __post_init__(self) -> None:
        if not 1 <= self.episodes <= 100000:
            raise ConfigError(f"excitation.episodes: {self.episodes} is out of range, allowed [1, 100000]")
        if not 1 <= self.harmonics <= 50:
            raise ConfigError(f"excitation.harmonics: {self.harmonics} is out of range, allowed [1, 50]")
        check_range("excitation.duration", self.duration, 0.5, 3600.0)
        check_range("excitation.ramp", self.ramp, 0.0, 0.5 * self.duration)
        check_range("excitation.amplitude", self.amplitude, 0.0, 1.0, lo_open=True)


@dataclass(frozen=True)
class SweepConfig:
    """Everything that defines a sweep; saved, resolved, in every log."""

    protocol: str = "grid"
    mode: str = "closed-loop"
    seed: int = 0
    shuffle: bool = True
    sample_period: float = 0.002  # s; also the controller's servo period
    payload_kg: float = 0.0
    # fractions of each joint's max speed; every one is reached on every move (checked)
    speed_levels: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4)
    acceleration_fraction: float = 0.8  # fraction of each joint's max acceleration
    profile: str = "s-curve"
    dwell: float = 0.1  # s at rest after every move
    final_dwell: float = 0.4  # s more at rest at the end of every episode, so it ends settled
    joint_groups: tuple[tuple[int, ...], ...] = tuple(tuple(j + 1 for j in g) for g in DEFAULT_JOINT_GROUPS)  # 1-based
    configurations: int = 5  # configurations of the previous group at which groups 3.. are swept
    batch_size: int = 16  # episodes simulated in lock-step (about 2 kB of memory per sample in a batch)
    grid: GridConfig = field(default_factory=GridConfig)
    excitation: ExcitationConfig = field(default_factory=ExcitationConfig)
    effects: EffectsConfig = field(default_factory=EffectsConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)

    def __post_init__(self) -> None:
        _one_of("protocol", self.protocol, PROTOCOLS)
        _one_of("mode", self.mode, MODES)
        _one_of("profile", self.profile, PROFILES)
        check_range("sample_period", self.sample_period, 1e-4, 0.016)
        check_range("payload_kg", self.payload_kg, 0.0, MAX_PAYLOAD_KG)
        check_range("acceleration_fraction", self.acceleration_fraction, 0.0, 1.0, lo_open=True)
        check_range("dwell", self.dwell, 0.0, 10.0)
        check_range("final_dwell", self.final_dwell, 0.0, 60.0)
        if not self.speed_levels:
            raise ConfigError("speed_levels: at least one speed level is needed")
        for i, s in enumerate(self.speed_levels):
            check_range(f"speed_levels[{i}]", s, 0.0, 1.0, lo_open=True)
        if len(set(self.speed_levels)) != len(self.speed_levels):
            raise ConfigError(f"speed_levels: {list(self.speed_levels)} repeats a level")
        if len(self.speed_levels) > 100:
            raise ConfigError(f"speed_levels: {len(self.speed_levels)} levels, at most 100")
        if not 1 <= self.configurations <= 10000:
            raise ConfigError(f"configurations: {self.configurations} is out of range, allowed [1, 10000]")
        if not 1 <= self.batch_size <= 1024:
            raise ConfigError(f"batch_size: {self.batch_size} is out of range, allowed [1, 1024]")
        if not 0 <= self.seed < 2**63:  # stored as an HDF5 int64
            raise ConfigError(f"seed: {self.seed} must be in [0, 2**63)")
        flat = [j for g in self.joint_groups for j in g]
        if any(len(g) == 0 for g in self.joint_groups) or sorted(flat) != list(range(1, 7)):
            raise ConfigError(
                f"joint_groups: {[list(g) for g in self.joint_groups]} must use each joint 1..6 exactly once"
            )
        if self.controller.servo_period != self.sample_period:
            object.__setattr__(self, "controller", replace(self.controller, servo_period=self.sample_period))

    @property
    def groups(self) -> tuple[tuple[int, ...], ...]:
        """Joint groups as 0-based joint indices."""
        return tuple(tuple(j - 1 for j in g) for g in self.joint_groups)

    def validate_against_robot(self) -> None:
        """Grid angles inside the joint ranges, and every speed level reachable on every move."""
        lim = joint_limits(load_model(self.payload_kg))
        if self.protocol != "grid":
            return
        for i, name in enumerate(JOINT_NAMES):
            points = self.grid.joint(i).points(name)
            for p in points:
                if not lim.position_lower[i] <= p <= lim.position_upper[i]:
                    lo, hi = np.degrees([lim.position_lower[i], lim.position_upper[i]])
                    raise ConfigError(
                        f"grid.{name}: {math.degrees(p):g} deg is outside the joint range [{lo:g}, {hi:g}] deg"
                    )
            if len(points) > 1:
                self._check_speeds_reachable(i, float(np.abs(np.diff(points)).min()), lim)

    def reachable_level(self, joint: int, step: float, limits: JointLimits) -> float:
        """The highest speed level (fraction of max speed) a move of ``step`` rad can reach."""
        a = self.acceleration_fraction * limits.acceleration[joint]
        return reachable_speed(step, a, self.profile) / limits.speed[joint]

    def _check_speeds_reachable(self, joint: int, step: float, limits: JointLimits) -> None:
        """A level the shortest grid move cannot reach would silently become a lower one."""
        top = max(self.speed_levels)
        reach = self.reachable_level(joint, step, limits)
        if top <= reach * (1 + 1e-9):
            return
        v, a = top * limits.speed[joint], self.acceleration_fraction * limits.acceleration[joint]
        need_step = math.degrees(distance_to_reach(v, a, self.profile))
        need_accel = distance_to_reach(v, limits.acceleration[joint], self.profile) / step
        fix_accel = f"an acceleration_fraction of at least {need_accel:.2f}, " if need_accel <= 1 else ""
        raise ConfigError(
            f"speed_levels: {top:g} is not reached on {JOINT_NAMES[joint]}: its {math.degrees(step):g} deg grid step "
            f"under the {self.profile} profile at acceleration_fraction {self.acceleration_fraction:g} reaches at "
            f"most {reach:.3f} of its max speed; use a step of at least {need_step:.1f} deg, {fix_accel}"
            f"or levels up to {math.floor(reach * 1000) / 1000:g}"
        )

    def to_json(self) -> str:
        return json.dumps(to_mapping(self), sort_keys=True)


def _one_of(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{name}: {value!r} is not one of {', '.join(allowed)}")


def _grid(*rows: tuple[float, float, float]) -> dict[str, dict[str, float]]:
    return {n: {"initial": a, "final": b, "step": c} for n, (a, b, c) in zip(JOINT_NAMES, rows, strict=True)}


PRESETS: dict[str, dict[str, Any]] = {
    # A few seconds: for tests and a first look.
    "smoke": {
        "speed_levels": [0.15, 0.3],
        "configurations": 1,
        "grid": _grid((-20, 20, 40), (0, 20, 20), (-90, -70, 20), (0, 30, 30), (60, 90, 30), (0, 45, 45)),
    },
    # The README's main job: a few hundred thousand samples.
    "demo": {},
    # A full-size sweep in the spirit of the paper: millions of samples, hours of robot time.
    "paper": {
        "speed_levels": [0.05, 0.1, 0.15, 0.2, 0.25, 0.3],
        "configurations": 10,
        # A batch holds about 2 kB per sample while it runs: 8 of these 250k-sample episodes
        # take about 4 GB per worker.
        "batch_size": 8,
        "grid": _grid((-90, 90, 30), (-30, 90, 15), (-150, -30, 15), (-90, 90, 30), (-90, 90, 30), (-180, 180, 60)),
    },
}


def load_config(path: str | Path | None = None, preset: str | None = None, **overrides: Any) -> SweepConfig:
    """Resolve preset, then file, then command-line overrides into one validated config."""
    if preset is not None and preset not in PRESETS:
        raise ConfigError(f"preset: {preset!r} is not one of {', '.join(PRESETS)}")
    # a file overrides the preset it names, or the defaults (which are the demo preset)
    data: dict[str, Any] = json.loads(json.dumps(PRESETS[preset])) if preset else {}
    if path is not None:
        data = merge_mappings(data, read_toml(path))
    for key, value in overrides.items():
        if value is not None:
            data[key] = value
    config = from_mapping(SweepConfig, data)
    config.validate_against_robot()
    return config


def offset_grid(config: SweepConfig, seed_offset: int = 1) -> SweepConfig:
    """The same sweep on a grid shifted by half a step (a test set of unseen configurations).

    Each joint's initial and final angles move by half its step, up where the joint range
    allows, else down; the seed moves by ``seed_offset`` so the shuffled wrist configurations are
    new too. Another seed alone would repeat most configurations and all of joint 1's motion.
    """
    lim = joint_limits(load_model(config.payload_kg))
    grids = {}
    for i, name in enumerate(JOINT_NAMES):
        g = config.grid.joint(i)
        half = 0.5 * g.step
        lo, hi = np.degrees([lim.position_lower[i], lim.position_upper[i]])
        moved = JointGrid(g.initial + half, g.final + half, g.step)
        if not (lo <= min(moved.initial, moved.final) and max(moved.initial, moved.final) <= hi):
            moved = JointGrid(g.initial - half, g.final - half, g.step)
        grids[name] = moved
    return replace(config, grid=GridConfig(**grids), seed=config.seed + seed_offset)


def config_from_json(text: str) -> SweepConfig:
    return from_mapping(SweepConfig, json.loads(text))
