"""External contacts on the simulated arm: force pulses at a point on a link (``[contacts]``).

A contact is a person pushing the arm: a force of fixed world direction at a point fixed on a
link, its magnitude rising, holding and falling (a smooth ramp each way), while the servo keeps
tracking its reference. :func:`plan_pulses` draws an episode's pulses from its own generator
(:func:`pulse_rng`: independent of the sensor noise, so a sweep with contacts off is today's, bit
for bit); :class:`ContactLoop` applies them in the batched closed loop as MuJoCo's
``xfrc_applied`` of the link (the force at its centre of mass plus the moment ``(p - c) x f``,
which is the force at the point ``p``) and logs what they did:

* ``truth/contact`` (0/1), ``truth/contact_link`` (the link's MJCF body id, -1 none),
  ``truth/contact_force`` (N, world frame), ``truth/contact_point`` (m, world frame);
* ``truth/external_tau`` = ``J_p(q)^T f``: the force's torque on each joint.

It is not a ``truth/tau_*`` part. Those still sum to what the arm's joints get, which now holds
the contact's share: **motor torque = sum of the truth/tau_* parts - external_tau**, with
``truth/tau_inertial`` the rigid arm's ``M(q) qdd``. Pulses are laid out one at a time (a log's
contact channels hold one contact per sample), each ending ``END_MARGIN_S`` before its episode
does so the episode still ends settled.

The point: the link's first site (the flange's ``attachment_site`` on the Racer-5's last link),
else its centre of mass. The default link is the last one, the flange.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from racer5.config import ConfigError, check_range

END_MARGIN_S = 0.3  # s between a pulse's end and its episode's


@dataclass(frozen=True)
class ContactConfig:
    """Force pulses on the arm (``[contacts]``; ``racer5 sweep --contacts`` turns the defaults on)."""

    enabled: bool = False
    force_range_n: tuple[float, float] = (10.0, 100.0)  # N, each pulse's peak force uniform in it
    # s, each pulse's length uniform in it; its rise and its fall take 10-30% of it each (drawn), the rest holds
    duration_s: tuple[float, float] = (0.1, 0.5)
    rate_per_min: float = 6.0  # pulses per minute of robot time (a Poisson process, one pulse at a time)
    links: tuple[str, ...] = ()  # MJCF body names the pulses push on (drawn in turn); empty: the last link
    obstacle: tuple[float, ...] = ()  # reserved: an obstacle sphere (x, y, z, radius, m); not simulated yet

    def __post_init__(self) -> None:
        for name in ("force_range_n", "duration_s"):
            value = getattr(self, name)
            if len(value) != 2 or not 0 < value[0] <= value[1] or not math.isfinite(value[1]):
                raise ConfigError(f"contacts.{name}: {list(value)} must be [low, high] with 0 < low <= high")
        check_range("contacts.force_range_n", self.force_range_n[1], 0.0, 1e4, lo_open=True)
        check_range("contacts.duration_s", self.duration_s[1], 0.0, 10.0, lo_open=True)
        check_range("contacts.rate_per_min", self.rate_per_min, 0.0, 600.0, lo_open=True)
        if self.obstacle:
            raise ConfigError("contacts.obstacle: obstacles are not simulated yet (force pulses only); leave it out")


@dataclass(frozen=True)
class Pulse:
    """One contact: samples ``start`` .. ``start + rise + hold + fall`` of its episode."""

    start: int
    rise: int
    hold: int
    fall: int
    force_n: float  # peak
    direction: tuple[float, float, float]  # unit, world frame
    link: int  # index into the arm's contact links (:attr:`ContactLoop.bodies`)

    @property
    def stop(self) -> int:
        return self.start + self.rise + self.hold + self.fall

    def profile(self) -> np.ndarray:
        """The magnitude over the pulse's samples: smooth (cosine) ramps up and down, a hold between."""
        up = 0.5 - 0.5 * np.cos(np.pi * np.arange(1, self.rise + 1) / (self.rise + 1))
        down = 0.5 - 0.5 * np.cos(np.pi * np.arange(self.fall, 0, -1) / (self.fall + 1))
        return self.force_n * np.concatenate([up, np.ones(self.hold), down])


def pulse_rng(seed: int, episode: int) -> np.random.Generator:
    """An episode's pulse generator: its own stream, apart from the episode's sensor noise."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(25, episode)))


def plan_pulses(
    config: ContactConfig, n_samples: int, dt: float, n_links: int, rng: np.random.Generator
) -> list[Pulse]:
    """An episode's pulses: Poisson arrivals at ``rate_per_min``, one at a time, all inside it."""
    out: list[Pulse] = []
    t, end = 0.0, n_samples * dt - END_MARGIN_S
    mean_gap = 60.0 / config.rate_per_min
    while True:
        t += rng.exponential(mean_gap)
        length = rng.uniform(*config.duration_s)
        if t + length > end:
            return out
        rise, fall = rng.uniform(0.1, 0.3, size=2) * length
        force = rng.uniform(*config.force_range_n)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        r, f = max(1, round(rise / dt)), max(1, round(fall / dt))
        total = max(r + f + 1, round(length / dt))
        out.append(Pulse(round(t / dt), r, total - r - f, f, float(force), (d[0], d[1], d[2]), len(out) % n_links))
        t += length


def pulse_arrays(pulses: Sequence[Pulse], n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """An episode's pulses per sample: the world force (n, 3), N, and the link index (n,), -1 none."""
    force = np.zeros((n_samples, 3))
    link = np.full(n_samples, -1, dtype=np.int32)
    for p in pulses:
        force[p.start : p.stop] = p.profile()[:, None] * np.asarray(p.direction)
        link[p.start : p.stop] = p.link
    return force, link


def contact_bodies(model: mujoco.MjModel, links: Sequence[str]) -> tuple[int, ...]:
    """The MJCF body ids of the contact links (default: the last joint's body, the flange)."""
    if not links:
        return (int(model.jnt_bodyid[model.njnt - 1]),)
    moving = {int(b) for b in model.jnt_bodyid}
    ids = []
    for name in links:
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if body < 0:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in sorted(moving)]
            raise ConfigError(f"contacts.links: {name!r} is not a body of the arm; its links are {', '.join(names)}")
        if body not in moving and not any(_ancestor(model, m, body) for m in moving):
            raise ConfigError(f"contacts.links: {name!r} does not move (no joint carries it); push a moving link")
        ids.append(body)
    return tuple(ids)


def _ancestor(model: mujoco.MjModel, parent: int, body: int) -> bool:
    while body > 0:
        if body == parent:
            return True
        body = int(model.body_parentid[body])
    return False


def contact_points(model: mujoco.MjModel, bodies: Sequence[int]) -> np.ndarray:
    """Each link's contact point in its own frame: its first site, else its centre of mass (m)."""
    points = []
    for b in bodies:
        sites = np.flatnonzero(model.site_bodyid == b)
        points.append(model.site_pos[sites[0]].copy() if len(sites) else model.body_ipos[b].copy())
    return np.array(points).reshape(len(bodies), 3)


def check_holdable(model: mujoco.MjModel, bodies: Sequence[int], force_n: float, torque_limit: np.ndarray,
                   pose: np.ndarray, joint_names: Sequence[str]) -> None:  # fmt: skip
    """Refuse a peak force the drives cannot hold: at ``pose`` (home), on every link, the largest
    torque a force of ``force_n`` in any direction puts on a joint (``force_n |J_j|``) plus the
    gravity torque there must stay under the joint's torque limit."""
    data = mujoco.MjData(model)
    data.qpos[:] = pose
    mujoco.mj_forward(model, data)
    gravity = data.qfrc_bias.copy()
    points = contact_points(model, bodies)
    for b, local in zip(bodies, points, strict=True):
        jac = np.zeros((3, model.nv))
        mujoco.mj_jac(model, data, jac, None, data.xpos[b] + data.xmat[b].reshape(3, 3) @ local, b)
        need = force_n * np.linalg.norm(jac, axis=0) + np.abs(gravity)
        over = np.flatnonzero(need > torque_limit)
        if len(over):
            j = int(over[0])
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)
            most = (torque_limit[j] - abs(gravity[j])) / max(float(np.linalg.norm(jac[:, j])), 1e-12)
            raise ConfigError(
                f"contacts.force_range_n: {force_n:g} N on {name} needs up to {need[j]:.1f} N m on {joint_names[j]}, "
                f"over its {torque_limit[j]:g} N m limit; keep the force under {max(most, 0.0):.0f} N"
            )


class ContactLoop:
    """The pulses of one closed-loop batch, applied step by step (:meth:`apply`) and logged.

    ``force`` (steps, rows, 3) and ``link`` (steps, rows) are the batch's pulses in its
    simulation layout; the contact channels are written into ``logs`` (``contact_force``,
    ``contact_point``, ``contact_link``, ``external_tau``) at the rows in contact.
    """

    def __init__(self, model: mujoco.MjModel, bodies: Sequence[int], force: np.ndarray, link: np.ndarray) -> None:
        self.model, self.bodies = model, tuple(bodies)
        self.points = contact_points(model, bodies)
        self.force, self.link = force, link
        self.data = mujoco.MjData(model)
        self.jac = np.zeros((3, model.nv))
        self.nj = model.nv
        self.columns = {b: slice(2 * self.nj + 6 * b, 2 * self.nj + 6 * b + 6) for b in self.bodies}

    @staticmethod
    def channels(n: int, b: int, nj: int) -> dict[str, np.ndarray]:
        """The contact channels' log arrays for ``n`` steps of ``b`` rows."""
        return {"contact_force": np.zeros((n, b, 3)), "contact_point": np.zeros((n, b, 3)),
                "contact_link": np.full((n, b), -1.0), "external_tau": np.zeros((n, b, nj))}  # fmt: skip

    def apply(self, k: int, q: np.ndarray, control: np.ndarray, logs: dict[str, np.ndarray]) -> None:
        """Step ``k``: the wrench of each active row's pulse into its ``xfrc_applied`` columns of
        ``control`` (every substep; the others zero), computed at the row's pose ``q``."""
        control[: len(q), :, 2 * self.nj :] = 0.0
        m, d = self.model, self.data
        for row in np.flatnonzero(self.link[k, : len(q)] >= 0):
            i = int(self.link[k, row])
            body, f = self.bodies[i], self.force[k, row]
            d.qpos[:] = q[row]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            point = d.xpos[body] + d.xmat[body].reshape(3, 3) @ self.points[i]
            mujoco.mj_jac(m, d, self.jac, None, point, body)
            control[row, :, self.columns[body]] = np.concatenate([f, np.cross(point - d.xipos[body], f)])
            logs["contact_force"][k, row] = f
            logs["contact_point"][k, row] = point
            logs["contact_link"][k, row] = body
            logs["external_tau"][k, row] = self.jac.T @ f


def truth_channels(logs: dict[str, np.ndarray], rows: slice) -> dict[str, np.ndarray]:
    """An episode's contact truth (its ``rows`` of the closed loop's logs) as the record's channels."""
    link = logs["contact_link"][rows]
    return {"truth/contact": (link >= 0).astype(np.uint8), "truth/contact_link": link.astype(np.int32),
            **{f"truth/{c}": logs[c][rows] for c in ("contact_force", "contact_point", "external_tau")}}  # fmt: skip


def contact_events(contact: np.ndarray, episode: np.ndarray | None = None) -> np.ndarray:
    """The contacts of a log as (count, 2) rows ``[first sample, stop)`` from ``truth/contact``;
    a contact never spans two episodes (``episode``: the log's labels, where given)."""
    c = np.asarray(contact).astype(bool)
    cut = np.zeros(max(len(c) - 1, 0), dtype=bool) if episode is None else np.diff(episode) != 0
    new = np.concatenate([[True], ~c[:-1] | cut])  # a contact starts here (where c)
    last = np.concatenate([~c[1:] | cut, [True]])  # a contact ends here (where c)
    return np.stack([np.flatnonzero(c & new), np.flatnonzero(c & last) + 1], axis=1)


def contact_summary(contact: np.ndarray, force: np.ndarray, link: np.ndarray, dt: float,
                    episode: np.ndarray | None = None) -> dict[str, object]:  # fmt: skip
    """What ``racer5 info`` says of a log's contacts: their count, time, peak forces, links."""
    events = contact_events(contact, episode)
    peaks = [float(np.linalg.norm(force[a:b], axis=1).max()) for a, b in events]
    return {
        "contacts": len(events),
        "contact_s": float(np.asarray(contact).astype(bool).sum() * dt),
        "peak_force_n": [min(peaks), max(peaks)] if peaks else None,
        "links": sorted({int(link[a]) for a, _ in events}),
    }
