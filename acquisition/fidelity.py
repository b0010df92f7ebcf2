"""How faithful a sweep was to its protocol and to a real arm, measured on the log alone.

Pure functions of a :class:`~racer5.acquisition.log.Log` holding the truth and the reference
(``racer5 info`` shows them; the tests assert the bounds on generated logs):

* :func:`speeds_reached`: per speed level and joint, the peak speed of the moving joint against
  the requested one (reference and true motion);
* :func:`boundary_jumps`: how far the true arm moves between the last sample of an episode and
  the first of the next (a real arm cannot teleport);
* :func:`settling`: the true position error at the end of every move's dwell, per joint;
* :func:`creep`: how often a held joint (not the moving one, reference at rest) moves;
* :func:`tracking`: every joint's tracking error while any joint's reference moves (any protocol).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from racer5.acquisition.log import Log
from racer5.acquisition.protocol import REST_SPEED


def speeds_reached(log: Log, max_speed: np.ndarray, levels: list[float]) -> list[dict[str, Any]]:
    """Per level: requested fraction, and per joint the peak |qd| / max speed over its moves."""
    moving, level = log["moving_joint"], log["speed_level"]
    out = []
    for i, requested in enumerate(levels):
        row: dict[str, Any] = {"level": i, "requested": float(requested), "reference": {}, "truth": {}}
        for j in range(len(max_speed)):
            rows = (moving == j) & (level == i)
            if not rows.any():
                continue
            name = log.joint_names[j]
            row["reference"][name] = float(np.abs(log["reference/qd"][rows, j]).max() / max_speed[j])
            row["truth"][name] = float(np.abs(log["truth/qd"][rows, j]).max() / max_speed[j])
        out.append(row)
    return out


def boundary_jumps(log: Log) -> dict[str, Any]:
    """Largest true |q| change (rad) and |qd| (rad/s) across episode boundaries, per joint."""
    episode = log["episode"]
    first = np.flatnonzero(np.diff(episode) != 0) + 1
    if not len(first):
        nj = log["truth/q"].shape[1]
        return {"boundaries": 0, "max_jump": [0.0] * nj, "max_speed": [0.0] * nj}
    q, qd = log["truth/q"], log["truth/qd"]
    jump = np.abs(q[first] - q[first - 1]).max(axis=0)
    speed = np.maximum(np.abs(qd[first]), np.abs(qd[first - 1])).max(axis=0)
    return {"boundaries": len(first), "max_jump": jump.tolist(), "max_speed": speed.tolist()}


def _segment_ends(log: Log) -> np.ndarray:
    """Row of the last sample of every segment (one move and its dwell)."""
    segment = log["segment"]
    return np.append(np.flatnonzero(np.diff(segment) != 0), len(segment) - 1) if len(segment) else np.zeros(0, int)


def settling(log: Log) -> dict[str, Any]:
    """|truth q - reference q| (rad) at the last sample of every move's dwell: median and max."""
    ends = _segment_ends(log)
    ends = ends[np.abs(log["reference/qd"][ends]).max(axis=1) == 0] if len(ends) else ends
    if not len(ends):
        nj = log["truth/q"].shape[1]
        return {"moves": 0, "median": [0.0] * nj, "max": [0.0] * nj}
    err = np.abs(log["truth/q"][ends] - log["reference/q"][ends])
    return {"moves": len(ends), "median": np.median(err, axis=0).tolist(), "max": err.max(axis=0).tolist()}


def creep(log: Log) -> dict[str, Any]:
    """Per joint, the fraction of its held samples with true |qd| < REST_SPEED."""
    held = (log["moving_joint"][:, None] != np.arange(log["truth/q"].shape[1])[None, :]) & (log["reference/qd"] == 0)
    still = np.abs(log["truth/qd"]) < REST_SPEED
    n = held.sum(axis=0)
    frac = np.where(n > 0, (held & still).sum(axis=0) / np.maximum(n, 1), 1.0)
    return {"held_samples": n.tolist(), "still_fraction": frac.tolist()}


def tracking(log: Log) -> dict[str, Any]:
    """Per joint, |truth q - reference q| (rad) while any joint's reference moves (any protocol): RMS
    and max; and ``moving_rms``, the moving joint's RMS while its own reference moves (grid moves)."""
    ref_q, true_q, ref_qd = log["reference/q"], log["truth/q"], log["reference/qd"]
    moving_any = np.any(ref_qd != 0, axis=1)
    err = (true_q[moving_any] - ref_q[moving_any]) if moving_any.any() else np.zeros((1, ref_q.shape[1]))
    moving = log["moving_joint"]
    own = []
    for j in range(ref_q.shape[1]):  # NaN where the joint never moved alone (excitation, pick-place)
        rows = (moving == j) & (ref_qd[:, j] != 0)
        e = true_q[rows, j] - ref_q[rows, j]
        own.append(float(np.sqrt(np.mean(e**2))) if rows.any() else math.nan)
    return {
        "rms": np.sqrt(np.mean(err**2, axis=0)).tolist(),
        "max": np.abs(err).max(axis=0).tolist(),
        "moving_rms": own,
        "samples": int(moving_any.sum()),
    }


CHANNELS = ("episode", "segment", "moving_joint", "speed_level", "truth/q", "truth/qd", "reference/q", "reference/qd")


def fidelity(log: Log, max_speed: np.ndarray, levels: list[float]) -> dict[str, Any]:
    """Every measure above in one JSON-ready mapping (grid protocol; excitation has no moves)."""
    return {
        "speeds": speeds_reached(log, max_speed, levels),
        "boundaries": boundary_jumps(log),
        "settling": settling(log),
        "creep": creep(log),
        "tracking": tracking(log),
    }
