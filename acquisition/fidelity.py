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
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from racer5.acquisition.log import Log
from racer5.acquisition.protocol import REST_SPEED
from racer5.config import to_mapping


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


# ---- the sweep's own verdict on its log ------------------------------------------------------

CHECK_CHANNELS = (*CHANNELS, "reference/qdd", "truth/qdd", "truth/saturated")
SETTLE_S = 0.25  # s after its reference stops before a joint counts as held (a move settles first)


@dataclass(frozen=True)
class Tolerances:
    """Two-sided bounds a faithful log stays inside (docs/protocol.md, "A sweep checks its own log").

    Ratios are of the true motion to what was commanded; a level reached at 3x the request is as
    wrong as one not reached. Every bound is loose for a healthy servo (the built-in presets stay
    well inside: measured margins in docs/protocol.md) and tight enough for the failures a public
    arm's file brings (no rotor inertia: 250 Hz chatter; servo-tuning damping: levels not reached)."""

    speed_reached: tuple[float, float] = (0.9, 1.1)  # grid: the moving joint's true peak / the requested level
    peak_speed: float = 1.15  # true peak |qd| / max(commanded peak, 5% of the limit), every joint, episode
    speed_limit: float = 1.1  # true peak |qd| / the joint's speed limit
    peak_acceleration: float = 3.0  # true peak |qdd| / max(commanded peak, half the limit)
    at_rest: float = 0.9  # fraction of a held joint's samples with |qd| < REST_SPEED (a heavy payload: 0.967)
    clipped: float = 0.005  # fraction of a joint's samples at its torque limit (saturated)
    chatter: float = 0.02  # peak sample-to-sample alternating |qd| / the speed limit (oscillation near Nyquist)
    servo_band: float = 0.2  # RMS of the tracking error above 2x the servo bandwidth / its RMS (ringing)


@dataclass(frozen=True)
class Problem:
    """One measure of one joint in one episode outside its tolerance, with the likely cause."""

    measure: str
    joint: str
    episode: int
    value: float
    bound: str
    cause: str
    badness: float = field(default=0.0, compare=False)  # how far outside, in multiples of the bound (the worst is kept)

    def line(self) -> str:
        return (f"fidelity: {self.joint}, episode {self.episode}: {self.measure} {self.value:.3g} ({self.bound}); "
                f"likely {self.cause}")  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        return {"measure": self.measure, "joint": self.joint, "episode": self.episode, "value": self.value,
                "bound": self.bound, "cause": self.cause}  # fmt: skip


_INERTIA = "too little rotor inertia for the servo at the explicit step (the file's armature; rotor_inertia)"
_GAINS = "servo gains (controller.bandwidth_hz) too high for this joint's inertia"
_TORQUE = ("the torque limit too low for the motion (viscous friction from a file's servo-tuning damping, gravity): "
           "lower speed_levels or set effects.friction.viscous")  # fmt: skip


def _alternating(x: np.ndarray) -> np.ndarray:
    """|x[k] - (x[k-1] + x[k+1]) / 2|: the part of x that alternates sample to sample (0 at the ends)."""
    out = np.zeros_like(x)
    if len(x) > 2:
        out[1:-1] = np.abs(x[1:-1] - 0.5 * (x[:-2] + x[2:]))
    return out


def _rest_run(reference_qd: np.ndarray) -> np.ndarray:
    """Per sample, how many samples the reference has been at rest (0 while it moves)."""
    still = reference_qd == 0
    idx = np.arange(len(still))
    last_move = np.maximum.accumulate(np.where(still, -1, idx))
    return np.where(still, idx - last_move, 0)


def _high_pass(x: np.ndarray, cutoff_hz: float, period: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    nyquist = 0.5 / period
    if cutoff_hz >= 0.9 * nyquist or len(x) < 64:
        return np.zeros_like(x)
    sos = butter(2, cutoff_hz / nyquist, btype="highpass", output="sos")
    return sosfiltfilt(sos, x, axis=0)


def check(
    log: Log,
    speed: np.ndarray,
    acceleration: np.ndarray,
    levels: list[float],
    bandwidth_hz: np.ndarray | float = 8.0,
    tol: Tolerances = Tolerances(),
) -> list[Problem]:
    """Every fidelity measure against :class:`Tolerances`, per episode and joint: the grid's speed
    levels (the moving joint), and on every protocol the held joints at rest, the true peaks of
    |qd| and |qdd| against the commanded ones and the limits, clipping at the torque limit,
    chatter and ringing in the servo's band, on the motor side where a log has one (the elastic
    drive's ``truth/q_motor``: the encoder's side, where the servo closes its loop; ``racer5 info``
    reports the link side's deflection). Samples in a contact (``truth/contact``) and the
    0.5 s after it are exempt. One :class:`Problem` per measure and joint (its worst episode)."""
    names = log.joint_names
    period = float(log.attrs["sample_period"])
    episode = log["episode"]
    x = _signals(log, period, len(episode))
    bandwidth = np.broadcast_to(np.asarray(bandwidth_hz, dtype=float), (len(names),))
    found: dict[tuple[str, str], Problem] = {}
    starts = np.flatnonzero(np.r_[True, np.diff(episode) != 0])
    ends = np.r_[starts[1:], len(episode)]
    for s, e in zip(starts, ends, strict=True):
        ep, rows = int(episode[s]), slice(s, e)
        if not x.ok[rows].any():
            continue
        for j, name in enumerate(names):
            for measure, value, bound, cause, badness in (
                *_peaks(x, rows, j, speed[j], acceleration[j], tol),
                *_holding(x, rows, j, bandwidth[j], period, tol),
                *_levels_reached(x, rows, j, speed[j], levels, tol),
            ):
                key = (measure, name)
                if key not in found or badness > found[key].badness:  # the worst episode of each measure and joint
                    found[key] = Problem(measure, name, ep, value, bound, cause, badness)
    return sorted(found.values(), key=lambda p: (names.index(p.joint), p.measure))


_Found = tuple[str, float, str, str, float]  # a Problem's measure, value, bound, cause and badness


@dataclass(frozen=True)
class _Signals:
    """What :func:`check` reads of a log: the true motion (the motor side with the elastic drive),
    the reference, the clipping, the labels, and the samples no contact exempts (``ok``)."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    rq: np.ndarray
    rqd: np.ndarray
    rqdd: np.ndarray
    saturated: np.ndarray
    moving: np.ndarray
    level: np.ndarray
    ok: np.ndarray
    elastic: bool


def _signals(log: Log, period: float, n: int) -> _Signals:
    """The log's ``n`` rows' arrays for :func:`check`, the motor side's where it has an elastic drive."""
    q, qd, qdd = log["truth/q"], log["truth/qd"], log["truth/qdd"]
    # the elastic drive (sim/drive.py): measured where the servo closes its loop, the motor side; its held
    # joints are exempt from the at-rest measure (they settle more slowly as the moving axes' reaction changes
    # the gear's load: 0.95 on the smoke preset's joint_3 against 0.97; docs/drive.md)
    elastic = "truth/q_motor" in log
    if elastic:
        q, qd = log["truth/q_motor"], log["truth/qd_motor"]
        qdd = np.vstack([np.diff(qd, axis=0), np.zeros((1, qd.shape[1]))]) / period
    ok = np.ones(n, bool)
    if "truth/contact" in log:
        touched = (np.asarray(log["truth/contact"]) != 0).astype(float)
        ok &= np.convolve(touched, np.ones(round(0.5 / period) + 1))[: len(ok)] == 0
    reference = (log["reference/q"], log["reference/qd"], log["reference/qdd"])
    saturated = log["truth/saturated"].astype(bool)
    return _Signals(q, qd, qdd, *reference, saturated, log["moving_joint"], log["speed_level"], ok, elastic)


def _peaks(x: _Signals, rows: slice, j: int, speed: float, acceleration: float, tol: Tolerances) -> list[_Found]:
    """Joint ``j``'s chatter and true peaks of |qd| and |qdd| against the commanded ones and its speed limit."""
    m = x.ok[rows]
    v, a, rv, ra = x.qd[rows, j], x.qdd[rows, j], x.rqd[rows, j], x.rqdd[rows, j]
    peak_v, peak_rv = float(np.abs(v[m]).max()), float(np.abs(rv[m]).max())
    peak_a, peak_ra = float(np.abs(a[m]).max()), float(np.abs(ra[m]).max())
    out: list[_Found] = []
    chatter = float(_alternating(v)[m].max()) / speed
    if chatter > tol.chatter:
        out.append(("chatter (alternating |qd| / speed limit)", chatter, f"at most {tol.chatter:g}", _INERTIA,
                    chatter / tol.chatter))  # fmt: skip
    ratio = peak_v / max(peak_rv, 0.05 * speed)
    if ratio > tol.peak_speed:
        out.append(("peak |qd| / commanded", ratio, f"at most {tol.peak_speed:g}", _INERTIA, ratio / tol.peak_speed))
    if peak_v > tol.speed_limit * speed:
        r = peak_v / speed
        out.append(("peak |qd| / speed limit", r, f"at most {tol.speed_limit:g}", _INERTIA, r / tol.speed_limit))
    ratio = peak_a / max(peak_ra, 0.5 * acceleration)
    if ratio > tol.peak_acceleration:
        out.append(("peak |qdd| / commanded", ratio, f"at most {tol.peak_acceleration:g}", _INERTIA,
                    ratio / tol.peak_acceleration))  # fmt: skip
    return out


def _holding(x: _Signals, rows: slice, j: int, bandwidth: float, period: float, tol: Tolerances) -> list[_Found]:
    """Joint ``j``'s clipping at the torque limit, its rest while held (not with the elastic drive),
    and its tracking error's share above twice the servo's band."""
    m = x.ok[rows]
    out: list[_Found] = []
    clipped = float(np.mean(x.saturated[rows, j][m]))
    if clipped > tol.clipped:
        out.append(("samples clipped at the torque limit", clipped, f"at most {tol.clipped:g}", _TORQUE,
                    clipped / tol.clipped))  # fmt: skip
    moving = x.moving[rows]
    held = m & (_rest_run(x.rqd[rows, j]) > round(SETTLE_S / period)) & ((moving != j) | (moving < 0))
    if held.sum() >= 50 and not x.elastic:
        still = float(np.mean(np.abs(x.qd[rows, j][held]) < REST_SPEED))
        if still < tol.at_rest:
            out.append(("held samples at rest", still, f"at least {tol.at_rest:g}", _INERTIA,
                        (1 - still) / (1 - tol.at_rest)))  # fmt: skip
    err = x.q[rows, j] - x.rq[rows, j]
    rms = float(np.sqrt(np.mean(err[m] ** 2)))
    if rms > 1e-4:
        band = float(np.sqrt(np.mean(_high_pass(err, 2 * bandwidth, period)[m] ** 2))) / rms
        if band > tol.servo_band:
            out.append(("tracking error above 2x the servo band / its RMS", band, f"at most {tol.servo_band:g}",
                        _GAINS, band / tol.servo_band))  # fmt: skip
    return out


def _levels_reached(x: _Signals, rows: slice, j: int, speed: float, levels: list[float],
                    tol: Tolerances) -> list[_Found]:  # fmt: skip
    """The grid: joint ``j``'s peak speed at each level it moves at, against the requested one."""
    m, v, moving, level = x.ok[rows], x.qd[rows, j], x.moving[rows], x.level[rows]
    out: list[_Found] = []
    for i, requested in enumerate(levels):
        at = (moving == j) & (level == i)
        if not at.any() or not m[at].all():  # no such move, or a contact pushed it
            continue
        reached = float(np.abs(v[at]).max() / speed) / requested
        lo, hi = tol.speed_reached
        if not lo <= reached <= hi:
            out.append((f"speed level {requested:g} reached / requested", reached, f"within {lo:g}..{hi:g}",
                        _TORQUE if reached < lo else _INERTIA, max(lo / max(reached, 1e-9), reached / hi)))  # fmt: skip
    return out


class _Rows:
    """Rows ``[start, stop)`` of a log (whole episodes), read as they are asked (a lazy log: from
    the file, a block at a time), for :func:`check`."""

    def __init__(self, log: Log, start: int, stop: int) -> None:
        self.log, self.rows = log, np.arange(start, stop)
        self.attrs, self.joint_names = log.attrs, log.joint_names

    def __contains__(self, name: str) -> bool:
        return name in self.log

    def __getitem__(self, name: str) -> np.ndarray:
        return self.log.take(name, rows=self.rows)


def log_check(log: Log, block_rows: int = 1 << 20) -> list[Problem]:
    """:func:`check` of a simulated log with its own limits, levels and servo bandwidth; a long log
    whole episodes of about ``block_rows`` rows at a time (the paper preset's 8M samples would
    hold gigabytes), the worst episode of each measure and joint kept over the blocks."""
    config = log.config
    robot = log.robot()
    bandwidth = config.get("controller", {}).get("bandwidth_hz", 8.0)
    args = (robot.speed, robot.acceleration, config.get("speed_levels", []), bandwidth)
    if len(log) <= block_rows:
        return check(log, *args)
    episode = log["episode"]
    starts = np.r_[np.flatnonzero(np.r_[True, np.diff(episode) != 0]), len(episode)]
    found: dict[tuple[str, str], Problem] = {}
    first = 0
    while first < len(starts) - 1:
        last = first + 1
        while last < len(starts) - 1 and starts[last + 1] - starts[first] <= block_rows:
            last += 1
        for p in check(_Rows(log, int(starts[first]), int(starts[last])), *args):  # type: ignore[arg-type]
            key = (p.measure, p.joint)
            if key not in found or p.badness > found[key].badness:
                found[key] = p
        first = last
    names = log.joint_names
    return sorted(found.values(), key=lambda p: (names.index(p.joint), p.measure))


def warning_lines(problems: list[Problem]) -> list[str]:
    """One warning line per joint with problems: each measure outside its bound (value, bound,
    worst episode) and the likely causes."""
    by_joint: dict[str, list[Problem]] = {}
    for p in problems:
        by_joint.setdefault(p.joint, []).append(p)
    lines = []
    for joint, ps in by_joint.items():
        measures = "; ".join(f"{p.measure} {p.value:.3g} ({p.bound}, episode {p.episode})" for p in ps)
        causes = " or ".join(dict.fromkeys(p.cause for p in ps))
        lines.append(f"fidelity: {joint}: {measures}; likely {causes}")
    return lines


def verdict(problems: list[Problem]) -> dict[str, Any]:
    """The check as a log's ``info`` and ``sweep --json`` report it."""
    return {"ok": not problems, "problems": [p.to_dict() for p in problems], "tolerances": to_mapping(Tolerances())}
