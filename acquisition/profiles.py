"""Point-to-point motion profiles of one joint, sampled at the servo period.

Every profile starts and ends at rest and respects a speed limit ``v`` and an acceleration
limit ``a``. Durations are rounded *up* to whole sample periods, which only lowers the peaks
(by at most one period over the move's duration).

* ``s-curve`` (the presets' profile): the speed ramps to ``v`` along a cubic smoothstep
  ``v (3s^2 - 2s^3)`` over ``Ta = 1.5 v / a``, cruises at ``v``, and ramps down the same way.
  Acceleration is continuous (a bell peaking at ``a``), as on industrial controllers with
  jerk limiting. Reaches ``v`` only on moves of at least ``1.5 v^2 / a``.
* ``trapezoidal``: constant acceleration, cruise, constant deceleration (triangular when the
  move is too short to reach ``v``). Acceleration jumps between 0 and +-a.
* ``quintic``: the minimum-jerk polynomial 10s^3 - 15s^4 + 6s^5, no cruise. Peak speed
  15D/(8T), peak acceleration 10D/(sqrt(3) T^2).

On a move too short for the requested speed a profile peaks below it; the sweep refuses such
a configuration before running (:func:`reachable_speed` tells what a move can reach).
"""

from __future__ import annotations

import math

import numpy as np

PROFILES = ("s-curve", "quintic", "trapezoidal")

# Peak speed reachable on a move of length d under acceleration limit a is C * sqrt(a d).
_REACH = {
    "s-curve": math.sqrt(2.0 / 3.0),
    "trapezoidal": 1.0,
    "quintic": 15.0 / 8.0 * math.sqrt(math.sqrt(3.0) / 10.0),
}


def _check(profile: str) -> None:
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")


def reachable_speed(distance: float, a: float, profile: str) -> float:
    """The highest peak speed a move of ``distance`` can reach under acceleration ``a``."""
    _check(profile)
    return _REACH[profile] * math.sqrt(a * abs(distance))


def distance_to_reach(v: float, a: float, profile: str) -> float:
    """The shortest move on which ``profile`` reaches speed ``v`` under acceleration ``a``."""
    _check(profile)
    return (v / _REACH[profile]) ** 2 / a


def move_duration(distance: float, v: float, a: float, profile: str) -> float:
    """Shortest duration of a move of ``distance`` (rad) under the limits, before rounding."""
    _check(profile)
    d = abs(distance)
    if d == 0:
        return 0.0
    if profile == "quintic":
        return max(15 * d / (8 * v), math.sqrt(10 * d / (math.sqrt(3) * a)))
    if profile == "trapezoidal":
        if d <= v * v / a:  # triangular
            return 2 * math.sqrt(d / a)
        return d / v + v / a
    vc = min(v, reachable_speed(d, a, profile))
    return d / vc + 1.5 * vc / a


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
    elif profile == "trapezoidal":
        p, pd, pdd = _trapezoid(d, v, a, duration, t)
    else:
        p, pd, pdd = _s_curve(d, min(v, reachable_speed(d, a, profile)), a, duration, t)
    p[-1], pd[-1], pdd[-1] = d, 0.0, 0.0
    return sign * p, sign * pd, sign * pdd


def _s_curve(d: float, v: float, a: float, duration: float, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Smoothstep ramps of ``Ta = 1.5 v / a`` around a cruise, stretched to ``duration``.

    The ramps keep their length; the rounding up of the duration lowers the cruise speed to
    ``vc = d / (duration - Ta)`` (a ramp covers ``vc Ta / 2``), so the peak acceleration
    ``1.5 vc / Ta`` stays within ``a``.
    """
    ta = min(1.5 * v / a, 0.5 * duration)
    vc = d / (duration - ta)

    def ramp(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = np.clip(tau / ta, 0.0, 1.0)
        return vc * ta * (s**3 - 0.5 * s**4), vc * (3 * s**2 - 2 * s**3), vc / ta * 6 * s * (1 - s)

    up_p, up_v, up_a = ramp(t)
    dn_p, dn_v, dn_a = ramp(duration - t)
    rising, falling = t < ta, t > duration - ta
    pos = np.where(rising, up_p, np.where(falling, d - dn_p, 0.5 * vc * ta + vc * (t - ta)))
    vel = np.where(rising, up_v, np.where(falling, dn_v, vc))
    acc = np.where(rising, up_a, np.where(falling, -dn_a, 0.0))
    return pos, vel, acc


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
