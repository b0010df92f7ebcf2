"""What the controller measures: encoder positions, estimated velocity and acceleration, torque.

* Position: true angle plus white noise, quantized to the encoder resolution.
* Velocity: backward difference of measured positions, then a first-order low-pass
  ``y_k = y_{k-1} + alpha (x_k - y_{k-1})``, ``alpha = 1 - exp(-2 pi f_c dt)``. At low
  frequency the estimate lags the truth by ``dt / 2 + dt (1 - alpha) / alpha`` (half a period
  from the difference, the discrete filter's delay): 1.0 + 1.15 = 2.2 ms at the defaults
  (2 ms servo period, 80 Hz). Where the filter lives: :func:`filter_alpha` is the one place
  ``alpha`` is computed; :func:`differentiate` runs the recurrence over a whole record (scipy's
  ``lfilter``: the ideal mode, and the acceleration of both modes); the closed loop runs it one
  period at a time, compiled (``racer5.sim.kernels.lowpass``, inside ``servo_step``), with
  ``Sensors.velocity_alpha``. ``tests/sim/test_kernels.py`` holds the two forms together.
* Acceleration: the same difference-and-filter applied to the velocity estimate (25 Hz), which
  adds 1.0 + 5.4 ms: 8.6 ms behind the true acceleration in all. This is the ``qdd`` a
  learner sees, as on a real controller. (Both lags are tested on ramps.)
* Torque: there is no torque sensor on the Racer-5; the motor current gives the commanded
  torque, plus white noise.
"""

from __future__ import annotations

import numpy as np

from racer5.sim.effects import SensorConfig


def filter_alpha(cutoff_hz: float, dt: float) -> float:
    """Smoothing factor of the first-order low-pass at ``cutoff_hz``, sampled every ``dt``.

    The one place it is computed: :func:`differentiate` and the closed loop's
    ``racer5.sim.kernels.lowpass`` (through ``Sensors.velocity_alpha``) both take it from here.
    """
    return float(1.0 - np.exp(-2.0 * np.pi * cutoff_hz * dt))


def differentiate(x: np.ndarray, dt: float, cutoff_hz: float) -> np.ndarray:
    """Filtered backward difference of (N, ...) samples along axis 0; starts from rest."""
    raw = np.zeros_like(x)
    raw[1:] = np.diff(x, axis=0) / dt
    alpha = filter_alpha(cutoff_hz, dt)
    from scipy.signal import lfilter  # scipy.signal costs a second to import: here, not at the CLI's start

    return lfilter([alpha], [1.0, alpha - 1.0], raw, axis=0)


class Sensors:
    """The sensor model of one robot, vectorized over (..., joints) arrays."""

    def __init__(self, config: SensorConfig, dt: float) -> None:
        self.config = config
        self.dt = dt
        self.resolution = np.array(config.encoder_resolution)
        self._quantized = bool(np.all(self.resolution > 0))
        self._inv_resolution = 1.0 / np.where(self.resolution > 0, self.resolution, 1.0)
        self.velocity_alpha = filter_alpha(config.velocity_cutoff_hz, dt)

    @property
    def enabled(self) -> bool:
        return self.config.enabled

    def position_noise(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, joints) position noise draws (zeros when sensors are off)."""
        nj = len(self.config.position_noise)
        if not self.enabled:
            return np.zeros((n, nj))
        return rng.standard_normal((n, nj)) * np.array(self.config.position_noise)

    def torque_noise(self, rng: np.random.Generator, n: int) -> np.ndarray:
        nj = len(self.config.torque_noise)
        if not self.enabled:
            return np.zeros((n, nj))
        return rng.standard_normal((n, nj)) * np.array(self.config.torque_noise)

    def encode(self, q: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """Measured position: noisy angle rounded to whole encoder counts."""
        if not self.enabled:
            return q.copy()
        if self._quantized:
            return np.round((q + noise) * self._inv_resolution) * self.resolution
        res = np.where(self.resolution > 0, self.resolution, 1.0)
        counts = np.round((q + noise) / res) * res
        return np.where(self.resolution > 0, counts, q + noise)

    def measure(
        self,
        rng: np.random.Generator,
        q: np.ndarray,
        qd: np.ndarray,
        qdd: np.ndarray,
        tau: np.ndarray,
    ) -> dict[str, np.ndarray]:
        """Measured q, qd, qdd, tau for a whole (N, joints) record (used by the ideal mode)."""
        n = len(q)
        if not self.enabled:
            return {"q": q.copy(), "qd": qd.copy(), "qdd": qdd.copy(), "tau": tau.copy()}
        q_m = self.encode(q, self.position_noise(rng, n))
        qd_m = differentiate(q_m, self.dt, self.config.velocity_cutoff_hz)
        return {
            "q": q_m,
            "qd": qd_m,
            "qdd": self.acceleration(qd_m),
            "tau": tau + self.torque_noise(rng, n),
        }

    def acceleration(self, qd_measured: np.ndarray) -> np.ndarray:
        return differentiate(qd_measured, self.dt, self.config.acceleration_cutoff_hz)
