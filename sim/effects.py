"""The non-ideal effects between a motor command and the joint: friction, deadzone, saturation.

Conventions (per joint, N m and rad/s):

* **Friction** opposes motion. With ``s(v) = tanh(v / smoothing_velocity)``,

      tau_f(v) = [F_c(v) + (F_s(v) - F_c(v)) exp(-(v / v_s)^2)] s(v) + F_v v

  where ``F_c(v)`` blends the positive- and negative-direction Coulomb levels smoothly,
  ``F_s = stribeck_ratio * F_c`` is the breakaway level at low speed and ``v_s`` the Stribeck
  velocity. The tanh makes friction smooth (C-infinity) and zero at v = 0; below
  ``smoothing_velocity`` it acts like a steep viscous term. That is the documented price of a
  smooth model: true stiction (holding a load at exactly zero speed) is not represented.
* **Deadzone** of the drive: a commanded torque u with |u| <= threshold delivers nothing;
  above it the drive delivers ``u - sign(u) * threshold``. The motor current (and so the
  measured torque) follows u; the difference is ``tau_deadzone``. The drive's compensation
  lifts commands over it along a continuous ramp (``compensate_deadzone``).
* **Saturation**: the command is clipped to the joint's torque limit before the deadzone.

The drive between motor and link (an elastic gear, friction rising with load and falling with
temperature, torque ripple) is ``drive`` (:mod:`racer5.sim.drive`, docs/drive.md), off by default.

Every effect can be switched off (``enabled = false``) and has plausible, *chosen* defaults
(no public source measures them for the Racer-5; see assets/README.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from racer5.config import JointVector, check_joint_range, check_range
from racer5.sim.drive import DriveConfig


@dataclass(frozen=True)
class FrictionConfig:
    """Joint friction: asymmetric Coulomb, Stribeck breakaway and viscous, smoothed at zero."""

    enabled: bool = True
    coulomb_positive: JointVector = (6.0, 6.0, 3.0, 1.0, 0.8, 0.4)  # N m, moving in +q
    coulomb_negative: JointVector = (6.0, 5.4, 2.8, 1.0, 0.8, 0.4)  # N m, moving in -q
    stribeck_ratio: JointVector = (1.4, 1.4, 1.4, 1.3, 1.3, 1.3)  # breakaway / Coulomb
    stribeck_velocity: JointVector = (0.15, 0.15, 0.15, 0.2, 0.2, 0.2)  # rad/s
    viscous: JointVector = (4.0, 4.0, 2.0, 0.6, 0.5, 0.3)  # N m s/rad
    smoothing_velocity: JointVector = (0.05, 0.05, 0.05, 0.05, 0.05, 0.05)  # rad/s

    def __post_init__(self) -> None:
        for name in ("coulomb_positive", "coulomb_negative", "viscous"):
            check_joint_range(f"friction.{name}", getattr(self, name), 0.0)
        check_joint_range("friction.stribeck_ratio", self.stribeck_ratio, 1.0, 5.0)
        check_joint_range("friction.stribeck_velocity", self.stribeck_velocity, 0.0, lo_open=True)
        check_joint_range("friction.smoothing_velocity", self.smoothing_velocity, 0.0, lo_open=True)


@dataclass(frozen=True)
class DeadzoneConfig:
    """Drive deadzone: commands below ``threshold`` (N m) in magnitude move nothing.

    The drive compensates it (``Effects.compensate_deadzone``): a command ``u`` is lifted by
    ``threshold * clip(u / compensation_band, -1, 1)``, a ramp through zero instead of the
    jump ``threshold * sign(u)`` that an exact inverse would be (0 restores that jump).
    """

    enabled: bool = True
    threshold: JointVector = (1.5, 1.5, 0.8, 0.3, 0.25, 0.15)  # N m
    # N m, the ramp's half-width: 0.3 x threshold (chosen; a drive compensating more sharply
    # settles closer, a wider ramp is smoother)
    compensation_band: JointVector = (0.45, 0.45, 0.24, 0.09, 0.075, 0.045)

    def __post_init__(self) -> None:
        check_joint_range("deadzone.compensation_band", self.compensation_band, 0.0)


@dataclass(frozen=True)
class SaturationConfig:
    """Torque saturation. ``limit`` overrides the model's joint torque limits (N m)."""

    enabled: bool = True
    limit: JointVector | None = None


@dataclass(frozen=True)
class SensorConfig:
    """Encoders, the controller's velocity/acceleration estimate, and motor-current torque."""

    enabled: bool = True
    encoder_resolution: JointVector = (6e-6,) * 6  # rad per count (about 2^20 counts/turn)
    position_noise: JointVector = (2e-6,) * 6  # rad, standard deviation, before quantization
    velocity_cutoff_hz: float = 80.0  # first-order low-pass after the backward difference
    acceleration_cutoff_hz: float = 25.0  # first-order low-pass after differencing velocity
    torque_noise: JointVector = (0.8, 0.7, 0.35, 0.12, 0.08, 0.06)  # N m, standard deviation

    def __post_init__(self) -> None:
        check_joint_range("sensors.encoder_resolution", self.encoder_resolution, 0.0)
        check_joint_range("sensors.position_noise", self.position_noise, 0.0)
        check_joint_range("sensors.torque_noise", self.torque_noise, 0.0)
        check_range("sensors.velocity_cutoff_hz", self.velocity_cutoff_hz, 0.0, 249.0, lo_open=True)
        check_range("sensors.acceleration_cutoff_hz", self.acceleration_cutoff_hz, 0.0, 249.0, lo_open=True)


@dataclass(frozen=True)
class EffectsConfig:
    """All non-ideal effects of the simulated robot, in one validated configuration."""

    friction: FrictionConfig = field(default_factory=FrictionConfig)
    deadzone: DeadzoneConfig = field(default_factory=DeadzoneConfig)
    saturation: SaturationConfig = field(default_factory=SaturationConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    # the elastic gear, load- and temperature-dependent friction, ripple (sim/drive.py; off by default)
    drive: DriveConfig = field(default_factory=DriveConfig)

    @classmethod
    def ideal(cls) -> EffectsConfig:
        """Everything off: a rigid-body robot with perfect sensors."""
        return cls(
            friction=FrictionConfig(enabled=False),
            deadzone=DeadzoneConfig(enabled=False),
            saturation=SaturationConfig(enabled=False),
            sensors=SensorConfig(enabled=False),
        )

    def validate_against(self, torque_limit: np.ndarray) -> None:
        """Checks that need the robot: deadzone and saturation below the torque limits."""
        check_joint_range("deadzone.threshold", self.deadzone.threshold, 0.0, list(0.5 * torque_limit))
        if self.saturation.limit is not None:
            check_joint_range("saturation.limit", self.saturation.limit, 0.0, list(torque_limit), lo_open=True)
            check_joint_range(
                "deadzone.threshold",
                self.deadzone.threshold,
                0.0,
                list(0.5 * np.array(self.saturation.limit)),
            )


class Effects:
    """The effects as vectorized functions over (..., joints) arrays."""

    def __init__(self, config: EffectsConfig, torque_limit: np.ndarray) -> None:
        config.validate_against(torque_limit)
        self.config = config
        nj = len(torque_limit)
        f = config.friction
        self._fc_mean = 0.5 * (np.array(f.coulomb_positive) + np.array(f.coulomb_negative))
        self._fc_half_diff = 0.5 * (np.array(f.coulomb_positive) - np.array(f.coulomb_negative))
        self._ratio = np.array(f.stribeck_ratio)
        self._vs = np.array(f.stribeck_velocity)
        self._fv = np.array(f.viscous)
        self._vc = np.array(f.smoothing_velocity)
        self._inv_vc, self._inv_vs, self._ratio_m1 = 1.0 / self._vc, 1.0 / self._vs, self._ratio - 1.0
        self.deadzone_threshold = np.array(config.deadzone.threshold) if config.deadzone.enabled else np.zeros(nj)
        band = np.array(config.deadzone.compensation_band)
        # a zero band is the sharp inverse: u * 1e300 saturates the ramp at +-1 for any u != 0
        self._inv_band = np.where(band > 0, 1.0 / np.where(band > 0, band, 1.0), 1e300)
        limit = config.saturation.limit
        self.torque_limit = np.array(limit) if limit is not None else np.asarray(torque_limit, dtype=float)
        if not config.saturation.enabled:
            self.torque_limit = np.full(nj, np.inf)

    def friction(self, qd: np.ndarray) -> np.ndarray:
        """Friction torque at joint velocity ``qd`` (it opposes motion: same sign as qd)."""
        if not self.config.friction.enabled:
            return np.zeros(np.shape(qd))
        s = np.tanh(qd * self._inv_vc)
        x = qd * self._inv_vs
        fc = self._fc_mean + self._fc_half_diff * s
        return fc * (1.0 + self._ratio_m1 * np.exp(-(x * x))) * s + self._fv * qd

    def max_friction_slope(self) -> np.ndarray:
        """An upper bound of d tau_f / d qd (per joint), for the explicit-step stability check."""
        if not self.config.friction.enabled:
            return np.zeros(len(self.torque_limit))
        fc_max = self._fc_mean + np.abs(self._fc_half_diff)
        return self._ratio * fc_max / self._vc + self._fv

    def saturate(self, u: np.ndarray) -> np.ndarray:
        # two ufuncs, not np.clip: this runs every servo step, and np.clip's wrapper costs more
        return np.minimum(np.maximum(u, -self.torque_limit), self.torque_limit)

    def deadzone(self, u: np.ndarray) -> np.ndarray:
        """Torque the drive delivers for command ``u``: u - sign(u) threshold beyond it, else 0."""
        th = self.deadzone_threshold
        return u - np.minimum(np.maximum(u, -th), th)

    def compensate_deadzone(self, u: np.ndarray) -> np.ndarray:
        """The drive's deadzone compensation: ``u + threshold * clip(u / band, -1, 1)``.

        Beyond the band it is the exact inverse of :meth:`deadzone` (the drive delivers ``u``);
        inside it the lift ramps, so the command is a continuous function of ``u``: a torque
        needed near zero, whose sign flips with noise, does not flip the command by twice the
        threshold. Inside the band the drive delivers less than ``u`` (nothing below
        ``threshold * band / (threshold + band)``).
        """
        ramp = np.minimum(np.maximum(u * self._inv_band, -1.0), 1.0)
        return u + self.deadzone_threshold * ramp

    def uncompensate_deadzone(self, command: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`compensate_deadzone` (both are increasing and piecewise linear)."""
        th = self.deadzone_threshold
        band = np.where(self._inv_band < 1e299, 1.0 / self._inv_band, 0.0)
        knee = band + th  # the command at the end of the ramp
        inside = command * band / np.where(knee > 0, knee, 1.0)
        outside = command - np.sign(command) * th
        return np.where(np.abs(command) >= knee, outside, np.where(band > 0, inside, 0.0))
