"""Task motions (``--protocol pick-place``): what an industrial arm does all day.

Point-to-point moves of every joint at once between random configurations, each followed by a
dwell at rest (the gripper closing or opening; no payload). A move is **synchronised**: every
joint follows one profile ``s(t)`` from 0 to 1 (the sweep's ``profile``, an s-curve by default,
:mod:`racer5.acquisition.profiles`), ``q_j = start_j + d_j s(t)``, so every joint starts and
arrives together, on a straight line in joint space. ``s`` runs under the speed limit
``min_j v_j / |d_j|`` and the acceleration limit ``min_j a_j / |d_j|`` (``v_j`` the episode's
speed level of joint j's max speed, ``a_j`` the ``acceleration_fraction`` of its max
acceleration), so the slowest joint sets the time and no joint exceeds its own limits.

Targets are drawn (the sweep's seed) in each joint's range less ``pick_place.margin`` of it at
either end and within one turn about zero, and kept only where the target and every instant of the
straight line to it (every degree of the largest joint's travel) touch nothing: the same check as
the optimised excitation's (the arm's own geometry and the floor, :class:`ContactCheck`). Episodes
follow one another without a jump (each starts where the last ended; the first at the grid's
centre) and cycle through the speed levels.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from racer5.acquisition.excitation import ContactCheck
from racer5.acquisition.profiles import move_duration, sample_move
from racer5.errors import UserError
from racer5.sim.robot import JointLimits

_TRIES = 200  # draws of a target before the task gives up (the reachable space is then too small)


class TaskError(UserError, ValueError):
    """Task motions cannot be planned as asked. The message is one line."""


def synchronised_move(
    start: np.ndarray, target: np.ndarray, v: np.ndarray, a: np.ndarray, profile: str, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q, qd, qdd (n, J) at dt, 2 dt, ... of a move of every joint at once (the start excluded; the
    last sample is ``target`` at rest)."""
    d = target - start
    moving = np.abs(d) > 0
    if not moving.any():
        z = np.zeros((1, len(start)))
        return target[None].copy(), z, z.copy()
    vs = float(np.min(v[moving] / np.abs(d[moving])))
    as_ = float(np.min(a[moving] / np.abs(d[moving])))
    s, sd, sdd = sample_move(1.0, vs, as_, profile, dt)
    q = start + np.outer(s, d)
    q[-1] = target
    return q, np.outer(sd, d), np.outer(sdd, d)


def move_samples(start: np.ndarray, target: np.ndarray, v: np.ndarray, a: np.ndarray, profile: str,
                 dt: float) -> int:  # fmt: skip
    """len(synchronised_move(...)), without sampling it."""
    d = np.abs(target - start)
    moving = d > 0
    if not moving.any():
        return 1
    t = move_duration(1.0, float(np.min(v[moving] / d[moving])), float(np.min(a[moving] / d[moving])), profile)
    return max(1, math.ceil(t / dt - 1e-9))


def sampling_box(limits: JointLimits, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Where targets are drawn: each joint's range less ``margin`` of it at either end, within a turn."""
    span = limits.position_upper - limits.position_lower
    lo = np.maximum(limits.position_lower + margin * span, -np.pi)
    hi = np.minimum(limits.position_upper - margin * span, np.pi)
    return lo, hi


def targets(start: np.ndarray, rng: np.random.Generator, box: tuple[np.ndarray, np.ndarray],
            contact: ContactCheck) -> Iterator[np.ndarray]:  # fmt: skip
    """Endless collision-free targets, each reachable from the one before on a straight line."""
    current = start
    while True:
        for _ in range(_TRIES):
            target = rng.uniform(*box)
            if _clear(current, target, contact):
                break
        else:
            raise TaskError(
                f"pick-place: no collision-free target reachable from {np.degrees(current).round(1)} deg in {_TRIES} "
                "draws; lower pick_place.margin or check the arm's geometry"
            )
        yield target
        current = target


def _clear(start: np.ndarray, target: np.ndarray, contact: ContactCheck) -> bool:
    """No contact at the target nor anywhere on the straight line to it (a degree apart)."""
    steps = max(1, math.ceil(np.degrees(np.abs(target - start).max())))
    return all(not contact.contacts(start + f * (target - start)) for f in np.linspace(0, 1, steps + 1)[1:])
