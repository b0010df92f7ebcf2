"""Point-to-point motion profiles of one joint, sampled at the servo period.

Both start and end at rest and respect a speed limit ``v`` and an acceleration limit ``a``.
Durations are rounded *up* to whole sample periods, which only lowers the peaks.

* ``trapezoidal``: constant acceleration, cruise, constant deceleration (triangular when the
  move is too short to reach ``v``). Acceleration jumps between 0 and +-a, as on most
  industrial controllers.
* ``quintic``: the minimum-jerk polynomial 10s^3 - 15s^4 + 6s^5; acceleration is continuous.
  Peak speed 15D/(8T), peak acceleration 10D/(sqrt(3) T^2).
"""

from __future__ import annotations

import math

import numpy as np

PROFILES = ("quintic", "trapezoidal")


def move_duration(distance: float, v: float, a: float, profile: str) -> float:
    """Shortest duration of a move of ``distance`` (rad) under the limits, before rounding."""
    d = abs(distance)
    if d == 0:
        return 0.0
    if profile == "quintic":
        return max(15 * d / (8 * v), math.sqrt(10 * d / (math.sqrt(3) * a)))
    if profile == "trapezoidal":
        if d <= v * v / a:  # triangular
            return 2 * math.sqrt(d / a)
        return d / v + v / a
    raise ValueError(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")


def sample_move(
    distance: float, v: float, a: float, profile: str, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Offsets, speeds and accelerations at t = dt, 2 dt, ..., T (the start sample excluded).

    The last sample is exactly ``distance`` at rest.
    """
    t_min = move_duration(distance, v, a, profile)
    n = max(1, math.ceil(t_min / dt - 1e-9))
    duration = n * dt
    t = np.arange(1, n + 1) * dt
    sign = 1.0 if distance >= 0 else -1.0
    d = abs(distance)
    if d == 0:
        z = np.zeros(n)
        return z, z.copy(), z.copy()
    if profile == "quintic":
        s = t / duration
        p = d * (10 * s**3 - 15 * s**4 + 6 * s**5)
        pd = d * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
        pdd = d * (60 * s - 180 * s**2 + 120 * s**3) / duration**2
    else:
        p, pd, pdd = _trapezoid(d, v, a, duration, t)
    p[-1], pd[-1], pdd[-1] = d, 0.0, 0.0
    return sign * p, sign * pd, sign * pdd


def _trapezoid(d: float, v: float, a: float, duration: float, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Symmetric trapezoid of total time ``duration`` (>= the minimum) covering ``d``.

    With the duration fixed, keep the acceleration limit and solve for the cruise speed:
    d = vc (T - vc / a)  =>  vc = (a T - sqrt(a^2 T^2 - 4 a d)) / 2.
    """
    disc = max(a * a * duration * duration - 4 * a * d, 0.0)
    vc = min(v, 0.5 * (a * duration - math.sqrt(disc)))
    ta = vc / a
    acc = np.where(t < ta, a, np.where(t > duration - ta, -a, 0.0))
    vel = np.where(t < ta, a * t, np.where(t > duration - ta, a * (duration - t), vc))
    pos = np.where(
        t < ta,
        0.5 * a * t**2,
        np.where(t > duration - ta, d - 0.5 * a * (duration - t) ** 2, 0.5 * a * ta**2 + vc * (t - ta)),
    )
    return pos, vel, acc
