"""The paper's grouped grid-sweep protocol (and a Fourier excitation protocol), as plans.

A :class:`SweepPlan` is a list of :class:`Episode` s; each episode starts at rest at a known
configuration and is a sequence of single-joint moves between *neighbouring* grid points,
each followed by a dwell at rest. The plan is pure data, computed up front from the config
and its seed, so that episodes can be simulated in any order or in parallel.

For each speed level, in order:

1. the first group (joint 1 by default) sweeps its grid: joint 1 changes configuration only
   here, i.e. when the speed level changes;
2. the second group (joints 2, 3) sweeps its grid in serpentine order from its nearest corner
   (no reset: each move starts where the last one ended);
3. every later group (the wrist, 4, 5, 6) is swept at ``configurations`` configurations of
   the group before it, so the same wrist motion is seen under different gravity directions.
   The previous group reaches each configuration by neighbour moves, one joint at a time.
   With ``shuffle``, which configurations and in what order are drawn from the seeded
   generator; without, they are spread evenly along the serpentine.

Joints outside the moving group hold still throughout.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from racer5.acquisition import excitation, tasks
from racer5.acquisition.config import ExcitationConfig, SweepConfig
from racer5.acquisition.excitation import FourierPath
from racer5.acquisition.excitation import window as _window
from racer5.acquisition.profiles import move_duration, sample_move
from racer5.config import ConfigError
from racer5.sim.dynamics import RigidBodyModel
from racer5.sim.robot import JointLimits, load_model
from racer5.sim.simulate import Reference

EXCITATION_ALL_JOINTS = -2  # moving_joint of excitation samples: every joint moves
TASK_ALL_JOINTS = -3  # segment joint of a task move (pick-place): moving_joint -2 while any joint moves, else -1
REST_SPEED = 0.01  # rad/s: below it a joint is at rest (the moving_joint labels, creep)


@dataclass(frozen=True)
class Move:
    joint: int  # 0-based
    target: float  # rad


@dataclass(frozen=True)
class Motion:
    """What turns a planned episode into its reference trajectory: the parts of a sweep's config
    that :func:`episode_reference` reads (a sweep's workers get this, not the whole config).
    A :class:`SweepConfig` has the same fields and may be passed instead."""

    sample_period: float
    speed_levels: tuple[float, ...]
    acceleration_fraction: float
    dwell: float
    final_dwell: float
    profile: str
    excitation: ExcitationConfig

    @classmethod
    def of(cls, config: SweepConfig) -> Motion:
        return cls(config.sample_period, tuple(config.speed_levels), config.acceleration_fraction, config.dwell,
                   config.final_dwell, config.profile, config.excitation)  # fmt: skip


@dataclass
class Episode:
    index: int
    kind: str  # e.g. "group 1 sweep", "group 3 at configuration 2", "excitation"
    group: int  # index into the joint groups of the group that is swept (-1: excitation)
    speed_level: int
    start: np.ndarray  # (joints,) rad, at rest
    moves: list[Move] = field(default_factory=list)
    fourier: np.ndarray | None = None  # excitation only: (joints, 2, harmonics) coefficients
    path: FourierPath | None = None  # excitation-optimal only: the optimised path at the top level
    waypoints: list[np.ndarray] | None = None  # pick-place only: the targets of its synchronised moves
    task_dwell: float = 0.0  # pick-place: s at rest after each move
    rate: float = 1.0  # excitation-optimal: the path's time runs at this rate (level / top level)
    first_segment: int = 0
    start_time: float = 0.0
    n_samples: int = 0


@dataclass
class SweepPlan:
    config: SweepConfig
    episodes: list[Episode]
    # what the plan says about itself: lines for the sweep's output (a cut grid, a budget beyond the
    # protocol's length) and the log attributes it adds (excitation_criterion, robot_time)
    notes: list[str] = field(default_factory=list)
    attributes: dict[str, str] = field(default_factory=dict)

    @property
    def n_samples(self) -> int:
        return sum(e.n_samples for e in self.episodes)

    @property
    def duration(self) -> float:
        return self.n_samples * self.config.sample_period


def episode_rng(seed: int, episode: int) -> np.random.Generator:
    """The generator of one episode: independent of every other and of the worker count."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1, episode)))


def plan_sweep(config: SweepConfig, limits: JointLimits) -> SweepPlan:
    """The whole sweep as episodes of moves, with sample counts and global offsets.

    With ``robot_time_s`` the episodes are planned until it is spent (:mod:`racer5.acquisition.budget`),
    with a ``mix`` each protocol until its share is; the plan's ``notes`` say what was cut or is short.
    """
    plan = SweepPlan(config, [])
    if config.robot_time_s is None:
        plan.episodes = protocol_episodes(config.protocol, config, limits, plan)
    else:
        _plan_within(plan, limits)
    _place(plan.episodes, config, limits)
    if any(ep.path is not None for ep in plan.episodes):
        optimal = [ep for ep in plan.episodes if ep.path is not None]
        plan.attributes["excitation_criterion"] = json.dumps(plan_criterion(optimal, config, limits))
    return plan


def protocol_episodes(name: str, config: SweepConfig, limits: JointLimits, plan: SweepPlan,
                      episodes: int | None = None) -> list[Episode]:  # fmt: skip
    """One protocol's episodes (``episodes``: of a stream protocol, instead of the config's count);
    their sample counts set (:func:`episode_length`), their offsets not."""
    if name == "excitation":
        out = _plan_excitation(config, limits, episodes)
    elif name == "excitation-optimal":
        out = _plan_optimal(config, limits, episodes, plan.notes)
    elif name == "pick-place":
        out = list(itertools.islice(_pick_place(config, limits), config.pick_place.episodes))
    else:
        out = _plan_grid(config)
    for ep in out:
        ep.n_samples = episode_length(ep, config, limits)
    return out


def _place(episodes: list[Episode], config: SweepConfig, limits: JointLimits) -> None:
    segment, time = 0, 0.0
    for i, ep in enumerate(episodes):
        if config.robot_time_s is not None:  # a budget's protocols, one after another
            ep.index = i
        ep.first_segment, ep.start_time = segment, time
        ep.n_samples = episode_length(ep, config, limits)
        segment += max(1, len(ep.moves) or len(ep.waypoints or ()))
        time += ep.n_samples * config.sample_period


def _plan_grid(config: SweepConfig, configurations: Sequence[int] | None = None) -> list[Episode]:
    """The grouped grid; ``configurations``: per speed level, how many configurations of the group
    before groups 3.. are swept at (default: the config's at every level; fewer levels: the first)."""
    groups = config.groups
    nj = config.n_joints
    grids = [config.joint_grid(j).points(config.joint_names[j]) for j in range(nj)]
    index = [0] * nj  # current grid index of every joint; the sweep starts at the initial angles
    rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(0,)))
    episodes: list[Episode] = []

    def configuration() -> np.ndarray:
        return np.array([grids[j][index[j]] for j in range(nj)])

    def new_episode(kind: str, group: int, level: int) -> Episode:
        ep = Episode(len(episodes), kind, group, level, configuration())
        episodes.append(ep)
        return ep

    def go(ep: Episode, joints: Sequence[int], targets: Sequence[int]) -> None:
        """Neighbour moves, one joint at a time, to the target grid indices."""
        for j, t in zip(joints, targets, strict=True):
            while index[j] != t:
                index[j] += 1 if t > index[j] else -1
                ep.moves.append(Move(j, float(grids[j][index[j]])))

    def sweep(ep: Episode, joints: Sequence[int]) -> None:
        sizes = [len(grids[j]) for j in joints]
        go(ep, joints, [_nearest_corner(index[j], n) for j, n in zip(joints, sizes, strict=True)])
        flip = [index[j] != 0 for j in joints]
        for point in _serpentine(sizes):
            target = [n - 1 - p if f else p for p, n, f in zip(point, sizes, flip, strict=True)]
            go(ep, joints, target)

    counts = list(configurations) if configurations is not None else [config.configurations] * len(config.speed_levels)
    for level in range(len(counts)):
        for g, joints in enumerate(groups):
            if g < 2:
                ep = new_episode(f"group {g + 1} sweep", g, level)
                sweep(ep, joints)
                continue
            previous = groups[g - 1]
            sizes = [len(grids[j]) for j in previous]
            points = list(_serpentine(sizes))
            k = min(counts[level], len(points))
            if config.shuffle:
                chosen = [points[i] for i in rng.permutation(len(points))[:k]]
            else:
                chosen = [points[round(i * (len(points) - 1) / max(k - 1, 1))] for i in range(k)]
            for c, point in enumerate(chosen):
                ep = new_episode(f"group {g + 1} at configuration {c + 1}", g, level)
                go(ep, previous, list(point))
                sweep(ep, joints)
    return [e for e in episodes if e.moves]


def _nearest_corner(i: int, n: int) -> int:
    return 0 if i <= (n - 1) / 2 else n - 1


def _serpentine(sizes: Sequence[int]) -> Iterator[tuple[int, ...]]:
    """All index tuples of a grid, consecutive ones differing by 1 in exactly one coordinate."""
    if not sizes:
        yield ()
        return
    rest = list(_serpentine(sizes[1:]))
    for i in range(sizes[0]):
        for r in rest if i % 2 == 0 else reversed(rest):
            yield (i, *r)


def _plan_excitation(config: SweepConfig, limits: JointLimits, count: int | None = None) -> list[Episode]:
    exc = config.excitation
    rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(0,)))
    nj = config.n_joints
    box = np.array([[config.joint_grid(j).points()[0], config.joint_grid(j).points()[-1]] for j in range(nj)])
    lo, hi = box.min(axis=1), box.max(axis=1)
    episodes = []
    for e in range(exc.episodes if count is None else count):
        centre = rng.uniform(lo, hi) if config.shuffle else 0.5 * (lo + hi)
        coeffs = rng.standard_normal((nj, 2, exc.harmonics)) / np.arange(1, exc.harmonics + 1)
        level = e % len(config.speed_levels)
        episodes.append(Episode(e, "excitation", -1, level, centre, fourier=coeffs))
    return episodes


def _grid_box(config: SweepConfig) -> tuple[np.ndarray, np.ndarray]:
    """Each joint's lowest and highest grid angle (rad): where the excitations are centred."""
    nj = config.n_joints
    box = np.array([[config.joint_grid(j).points()[0], config.joint_grid(j).points()[-1]] for j in range(nj)])
    return box.min(axis=1), box.max(axis=1)


def _plan_optimal(config: SweepConfig, limits: JointLimits, count: int | None, notes: list[str]) -> list[Episode]:
    """One optimised path (:mod:`racer5.acquisition.excitation`) centred in the grid's box, optimised
    at the top speed level and run at every level in turn (slowed down below the top)."""
    exc, xml = config.excitation, config.robot_xml()
    lo, hi = _grid_box(config)
    top = max(config.speed_levels)
    problem = excitation.problem_for(xml, limits, (lo, hi), top, config.acceleration_fraction, exc)
    rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(2,)))
    contact = excitation.ContactCheck(xml)
    centres = [0.5 * (lo + hi)]  # the first path about the grid's centre, the others about seeded poses in its box
    while len(centres) < exc.paths:
        pose = rng.uniform(lo, hi)
        centres.append(pose if not contact.contacts(pose) else centres[0])
    touching = contact.contacts(centres[0])
    if touching:
        raise excitation.ExcitationError(f"excitation-optimal: the grid's centre pose touches ({touching[0]}); move "
                                         "the grid")  # fmt: skip
    result = excitation.optimise(problem, centres, rng, contact, exc.iterations)
    episodes = []
    for e in range(exc.episodes if count is None else count):
        level, path = e % len(config.speed_levels), result.paths[e % len(result.paths)]
        rate = _optimal_rate(path.duration, config, level)
        episodes.append(Episode(e, "excitation-optimal", -1, level, path.centre.copy(), path=path, rate=rate))
    rates = [_optimal_rate(exc.duration, config, level) for level in range(len(config.speed_levels))]
    for path in result.paths:
        excitation.check_limits(path, rates, problem, limits, config.sample_period, config.joint_names)
    halved = f", room halved {result.shrinks} time(s) to clear contact" if result.shrinks else ""
    notes.append(f"excitation-optimal: {len(result.paths)} path(s) optimised in {result.seconds:.1f} s "
                 f"({excitation.CRITERION} {result.criterion:.2f} at the optimiser's instants{halved})")  # fmt: skip
    return episodes


def _pick_place(config: SweepConfig, limits: JointLimits) -> Iterator[Episode]:
    """Endless pick-place episodes (:mod:`racer5.acquisition.tasks`), each starting where the last
    ended (the first at the grid's centre), cycling through the speed levels."""
    pp = config.pick_place
    contact = excitation.ContactCheck(config.robot_xml())
    lo, hi = _grid_box(config)
    start = 0.5 * (lo + hi)
    if contact.contacts(start):
        raise tasks.TaskError(f"pick-place: the grid's centre pose touches ({contact.contacts(start)[0]}); move the "
                              "grid")  # fmt: skip
    rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(3,)))
    stream = tasks.targets(start, rng, tasks.sampling_box(limits, pp.margin), contact)
    for e in itertools.count():
        waypoints = [next(stream) for _ in range(pp.moves)]
        ep = Episode(e, "pick-place", -1, e % len(config.speed_levels), start.copy(), waypoints=waypoints,
                     task_dwell=pp.dwell)  # fmt: skip
        ep.n_samples = episode_length(ep, config, limits)
        yield ep
        start = waypoints[-1]


def _optimal_rate(duration: float, config: SweepConfig, level: int) -> float:
    """The rate of the optimised path's time at ``level``: level / top, rounded so that the episode
    is a whole number of samples (it ends at rest exactly)."""
    ratio = config.speed_levels[level] / max(config.speed_levels)
    k = max(1, round(duration / (ratio * config.sample_period)))
    return duration / (k * config.sample_period)


def plan_criterion(episodes: Sequence[Episode], config: SweepConfig, limits: JointLimits,
                   stride: int = 10) -> dict[str, Any]:  # fmt: skip
    """The excitation criterion (:func:`racer5.acquisition.excitation.criterion`) of episodes'
    references, every ``stride``-th sample, on the sweep's MJCF (any protocol: grid, random, optimal)."""
    rows: list[list[np.ndarray]] = [[], [], []]
    for ep in episodes:
        ref = episode_reference(ep, config, limits)[0]
        for out, a in zip(rows, (ref.q, ref.qd, ref.qdd), strict=True):
            out.append(a[::stride])
    model = RigidBodyModel.from_mujoco(load_model(xml=config.robot_xml()))
    return excitation.criterion(model, *(np.concatenate(r) for r in rows))


STREAMS = ("excitation", "excitation-optimal", "pick-place")  # planned episode by episode until a budget is spent


def _plan_within(plan: SweepPlan, limits: JointLimits) -> None:
    """The episodes of ``robot_time_s`` (each protocol of a mix its share), what was cut said in
    ``plan.notes`` and the ``robot_time`` attribute."""
    config = plan.config
    total = float(config.robot_time_s or 0.0)
    shares = dict(config.mix) if config.mix else {config.protocol: 1.0}
    report: dict[str, Any] = {"budget_s": total, "protocols": {}, "notes": []}
    for name, share in shares.items():
        where = f"mix.{name}" if config.mix else "robot_time_s"
        budget = share * total
        if name in STREAMS:
            episodes, note = _stream_within(name, config, limits, budget, where, plan)
        else:
            episodes, note = _grid_within(config, limits, budget, where)
        planned = sum(ep.n_samples for ep in episodes) * config.sample_period
        report["protocols"][name] = {"budget_s": budget, "planned_s": planned, "episodes": len(episodes)}
        report["notes"].append(note)
        plan.notes.append(note)
        plan.episodes += episodes
    report["planned_s"] = sum(p["planned_s"] for p in report["protocols"].values())
    plan.attributes["robot_time"] = json.dumps(report)


def _stream_length(name: str, config: SweepConfig, e: int) -> int:
    """Samples of a stream protocol's ``e``-th episode (known before it is planned)."""
    if name == "excitation":
        return round(config.excitation.duration / config.sample_period) + 1
    duration = config.excitation.duration  # the optimised path's, at the top level
    rate = _optimal_rate(duration, config, e % len(config.speed_levels))
    return round(duration / (rate * config.sample_period)) + 1


def _stream_within(name: str, config: SweepConfig, limits: JointLimits, budget: float, where: str,
                   plan: SweepPlan) -> tuple[list[Episode], str]:  # fmt: skip
    """Episodes of a stream protocol while the next one fits the budget."""
    room = math.floor(budget / config.sample_period + 1e-9)
    if name == "pick-place":  # its episodes' lengths are known once planned: plan them in turn
        episodes, used = [], 0
        for ep in _pick_place(config, limits):
            if used + ep.n_samples > room:
                break
            episodes.append(ep)
            used += ep.n_samples
        if not episodes:
            raise ConfigError(f"{where}: {budget:g} s is shorter than one pick-place episode "
                              f"({ep.n_samples * config.sample_period:g} s)")  # fmt: skip
        spent = used * config.sample_period
        return episodes, f"pick-place: {len(episodes)} episodes, {spent:.1f} s of its {budget:g} s"
    count = used = 0
    while used + _stream_length(name, config, count) <= room:
        used += _stream_length(name, config, count)
        count += 1
    if count == 0:
        one = _stream_length(name, config, 0) * config.sample_period
        raise ConfigError(f"{where}: {budget:g} s is shorter than one {name} episode ({one:g} s)")
    episodes = protocol_episodes(name, config, limits, plan, count)
    return episodes, f"{name}: {count} episodes, {used * config.sample_period:.1f} s of its {budget:g} s"


def _grid_within(config: SweepConfig, limits: JointLimits, budget: float, where: str) -> tuple[list[Episode], str]:
    """The grid, cut by configurations (the last speed levels' first, every group kept), then by
    speed levels (the last first), until it fits; a grid shorter than the budget is planned whole."""
    room = math.floor(budget / config.sample_period + 1e-9)
    dt = config.sample_period
    counts = [config.configurations] * len(config.speed_levels)

    def planned(counts: list[int]) -> tuple[list[Episode], int]:
        episodes = _plan_grid(config, counts)
        for ep in episodes:
            ep.n_samples = episode_length(ep, config, limits)
        return episodes, sum(ep.n_samples for ep in episodes)

    episodes, n = planned(counts)
    own = n
    if own <= room:
        return episodes, f"grid: its own {own * dt:.1f} s is within the {budget:g} s budget: planned whole, not padded"
    while n > room:
        if max(counts) > 1:
            counts[len(counts) - 1 - counts[::-1].index(max(counts))] -= 1
        elif len(counts) > 1:
            counts.pop()
        else:
            raise ConfigError(f"{where}: {budget:g} s is shorter than the grid's shortest plan that keeps every group "
                              f"(one speed level at one configuration: {n * dt:.1f} s)")  # fmt: skip
        episodes, n = planned(counts)
    levels = [f"{config.speed_levels[i]:g}" for i in range(len(counts))]
    dropped = f"; speed levels {', '.join(levels)} kept of {len(config.speed_levels)}" if len(counts) < len(
        config.speed_levels) else ""  # fmt: skip
    cut = f"configurations per speed level {counts} of {config.configurations}{dropped}"
    return episodes, f"grid: cut to fit {budget:g} s: {cut}; {n * dt:.1f} s planned of its own {own * dt:.1f} s"


def episode_length(ep: Episode, config: Motion | SweepConfig, limits: JointLimits) -> int:
    """Samples in the episode, without building its reference (equal to len(episode_reference))."""
    dt = config.sample_period
    if ep.fourier is not None:
        return round(config.excitation.duration / dt) + 1
    if ep.path is not None:
        return round(ep.path.duration / (ep.rate * dt)) + 1
    level = config.speed_levels[ep.speed_level]
    if ep.waypoints is not None:
        v, a = level * limits.speed, config.acceleration_fraction * limits.acceleration
        n, current = 1, ep.start
        for target in ep.waypoints:
            n += tasks.move_samples(current, target, v, a, config.profile, dt) + round(ep.task_dwell / dt)
            current = target
        return n + _final_hold(ep, config)
    v, a = level * limits.speed, config.acceleration_fraction * limits.acceleration
    n, current = 1, ep.start.copy()
    for move in ep.moves:
        t = move_duration(move.target - current[move.joint], v[move.joint], a[move.joint], config.profile)
        n += max(1, math.ceil(t / dt - 1e-9)) + round(config.dwell / dt)
        current[move.joint] = move.target
    return n + _final_hold(ep, config)


def _final_hold(ep: Episode, config: Motion | SweepConfig) -> int:
    """Samples added to the last dwell of an episode, so that it ends settled."""
    return round(config.final_dwell / config.sample_period) if ep.moves or ep.waypoints else 0


def episode_reference(
    ep: Episode, config: Motion | SweepConfig, limits: JointLimits
) -> tuple[Reference, np.ndarray, np.ndarray]:
    """The episode's reference trajectory and, per sample, its local segment and that segment's joint.

    A segment is one move and the dwell after it; its joint labels every sample of the segment
    (-1 for the episode's first sample). Which samples are *moving* follows from the motion
    (:func:`moving_labels`), not from the reference alone.
    """
    if ep.fourier is not None:
        return _excitation_reference(ep, config, limits)
    if ep.path is not None:
        n = round(ep.path.duration / (ep.rate * config.sample_period)) + 1
        q, qd, qdd = ep.path.sample(ep.rate * config.sample_period * np.arange(n))
        ref = Reference(q, ep.rate * qd, ep.rate**2 * qdd)
        return ref, np.zeros(n, np.int32), np.full(n, EXCITATION_ALL_JOINTS, np.int8)
    if ep.waypoints is not None:
        return _task_reference(ep, config, limits)
    dt = config.sample_period
    level = config.speed_levels[ep.speed_level]
    v = level * limits.speed
    a = config.acceleration_fraction * limits.acceleration
    dwell = round(config.dwell / dt)
    nj = len(ep.start)
    q_parts, qd_parts, qdd_parts = [ep.start[None]], [np.zeros((1, nj))], [np.zeros((1, nj))]
    seg_parts, joint_parts = [np.zeros(1, np.int32)], [np.full(1, -1, np.int8)]
    current = ep.start.copy()
    for s, move in enumerate(ep.moves):
        p, pd, pdd = sample_move(move.target - current[move.joint], v[move.joint], a[move.joint], config.profile, dt)
        n = len(p) + dwell + (_final_hold(ep, config) if s == len(ep.moves) - 1 else 0)
        q = np.tile(current, (n, 1))
        q[: len(p), move.joint] += p
        q[len(p) :, move.joint] = move.target
        qd, qdd = np.zeros((n, nj)), np.zeros((n, nj))
        qd[: len(p), move.joint], qdd[: len(p), move.joint] = pd, pdd
        current = q[-1].copy()
        q_parts.append(q)
        qd_parts.append(qd)
        qdd_parts.append(qdd)
        seg_parts.append(np.full(n, s, np.int32))
        joint_parts.append(np.full(n, move.joint, np.int8))
    ref = Reference(np.concatenate(q_parts), np.concatenate(qd_parts), np.concatenate(qdd_parts))
    return ref, np.concatenate(seg_parts), np.concatenate(joint_parts)


def _task_reference(
    ep: Episode, config: Motion | SweepConfig, limits: JointLimits
) -> tuple[Reference, np.ndarray, np.ndarray]:
    """A pick-place episode: synchronised moves to its waypoints, each followed by its dwell."""
    assert ep.waypoints is not None
    dt = config.sample_period
    v = config.speed_levels[ep.speed_level] * limits.speed
    a = config.acceleration_fraction * limits.acceleration
    nj = len(ep.start)
    parts: list[list[np.ndarray]] = [[ep.start[None]], [np.zeros((1, nj))], [np.zeros((1, nj))]]
    seg, joint = [np.zeros(1, np.int32)], [np.full(1, -1, np.int8)]
    current = ep.start
    for s, target in enumerate(ep.waypoints):
        q, qd, qdd = tasks.synchronised_move(current, target, v, a, config.profile, dt)
        hold = round(ep.task_dwell / dt) + (_final_hold(ep, config) if s == len(ep.waypoints) - 1 else 0)
        for out, x, rest in zip(parts, (q, qd, qdd), (target, np.zeros(nj), np.zeros(nj)), strict=True):
            out += [x, np.tile(rest, (hold, 1))]
        seg.append(np.full(len(q) + hold, s, np.int32))
        joint.append(np.full(len(q) + hold, TASK_ALL_JOINTS, np.int8))
        current = target
    ref = Reference(*(np.concatenate(p) for p in parts))
    return ref, np.concatenate(seg), np.concatenate(joint)


def moving_labels(segment_joint: np.ndarray, ref_qd: np.ndarray, true_qd: np.ndarray) -> np.ndarray:
    """``moving_joint`` per sample: the segment's joint while it moves, else -1 (at rest).

    A joint moves while its reference moves or its true speed is at least ``REST_SPEED``
    (0.01 rad/s): a closed-loop joint still settling after its reference stopped is moving,
    and the sample where a move has arrived at rest is not. Excitation samples (every joint
    moves, -2) keep their label.
    """
    rows = np.arange(len(segment_joint))
    j = np.clip(segment_joint, 0, None).astype(np.intp)
    moving = (ref_qd[rows, j] != 0) | (np.abs(true_qd[rows, j]) >= REST_SPEED)
    labels = np.where((segment_joint >= 0) & moving, segment_joint, np.minimum(segment_joint, -1)).astype(np.int8)
    task = segment_joint == TASK_ALL_JOINTS
    if task.any():  # a task move: every joint moves; -2 while any does, -1 at rest
        any_moving = (ref_qd != 0).any(axis=1) | (np.abs(true_qd) >= REST_SPEED).any(axis=1)
        labels[task] = np.where(any_moving[task], EXCITATION_ALL_JOINTS, -1)
    return labels


def _excitation_reference(
    ep: Episode, config: Motion | SweepConfig, limits: JointLimits
) -> tuple[Reference, np.ndarray, np.ndarray]:
    """q(t) = centre + w(t) f(t): a Fourier sum faded in and out, scaled into the limits."""
    exc, dt = config.excitation, config.sample_period
    assert ep.fourier is not None
    t = np.arange(round(exc.duration / dt) + 1) * dt
    w0 = 2 * np.pi / exc.duration
    k = np.arange(1, exc.harmonics + 1)
    s, c = np.sin(w0 * np.outer(t, k)), np.cos(w0 * np.outer(t, k))
    a, b = ep.fourier[:, 0], ep.fourier[:, 1]  # (joints, H)
    f = s @ (a / (w0 * k)).T - c @ (b / (w0 * k)).T
    f -= f[0]  # starts at the centre
    fd = c @ a.T + s @ b.T
    fdd = (-s * w0 * k) @ a.T + (c * w0 * k) @ b.T
    win, wind, windd = _window(t, exc.ramp, exc.duration)
    q = win[:, None] * f
    qd = wind[:, None] * f + win[:, None] * fd
    qdd = windd[:, None] * f + 2 * wind[:, None] * fd + win[:, None] * fdd
    half = 0.5 * (limits.position_upper - limits.position_lower)
    room = np.minimum(ep.start - limits.position_lower, limits.position_upper - ep.start)
    room = np.minimum(room, exc.amplitude * half)
    v = config.speed_levels[ep.speed_level] * limits.speed
    acc = config.acceleration_fraction * limits.acceleration
    with np.errstate(divide="ignore"):
        scale = np.min(
            [np.ones(len(ep.start)), room / np.abs(q).max(0), v / np.abs(qd).max(0), acc / np.abs(qdd).max(0)], axis=0
        )
    ref = Reference(ep.start + scale * q, scale * qd, scale * qdd)
    return ref, np.zeros(len(t), np.int32), np.full(len(t), EXCITATION_ALL_JOINTS, np.int8)


def batches(plan: SweepPlan) -> list[list[int]]:
    """Consecutive runs of episodes for lock-step simulation, at most ``batch_size`` per batch.

    ceil(E / batch_size) batches, each a run of consecutive episode indices, cut where the
    running sample count is nearest an equal share, so the batches carry about equal work
    (workers finish together) and each batch's rows are one contiguous block of the log (its
    workers compress the log's chunks themselves; the merge copies them). Depends only on the
    plan, never on the worker count: every episode is simulated in the same batch whatever the
    parallelism.
    """
    n = len(plan.episodes)
    size = max(1, plan.config.batch_size)
    k = max(1, math.ceil(n / size))
    done = np.cumsum([e.n_samples for e in plan.episodes])
    out, start = [], 0
    for j in range(1, k):
        # the cut leaves each later batch at least one episode and at most batch_size
        cuts = range(max(start + 1, n - (k - j) * size), min(start + size, n - (k - j)) + 1)
        cut = min(cuts, key=lambda c: (abs(float(done[c - 1]) - j * float(done[-1]) / k), c))
        out.append(list(range(start, cut)))
        start = cut
    out.append(list(range(start, n)))
    return out


def grid_points_visited(plan: SweepPlan) -> dict[int, set[tuple[float, ...]]]:
    """For tests and `info`: the configurations of each group's joints after every move."""
    out: dict[int, set[tuple[float, ...]]] = {}
    for ep in plan.episodes:
        q = ep.start.copy()
        for m in ep.moves:
            q[m.joint] = m.target
            if ep.group >= 0:
                joints = plan.config.groups[ep.group]
                out.setdefault(ep.group, set()).add(tuple(round(float(q[j]), 9) for j in joints))
    return out
