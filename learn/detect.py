"""Contact detection from a torque model: ``racer5 detect`` (docs/contacts.md).

A torque model predicts what the motors need for the motion; a contact adds a torque the model
knows nothing of. Two detectors turn that into an estimate of the external joint torque, sign as
the log's ``truth/external_tau`` (the contact's ``J^T f``: motor torque = model torque - external):

* ``residual``, the direct residual, any model: ``tau_external_est = predicted - measured``
  torque, the prediction at the measured ``q``, ``qd``, ``qdd`` (the acceleration is the log's
  filtered estimate, with its noise and lag);
* ``momentum``, the generalised-momentum observer (De Luca and Mattone 2003), for a model with a
  mass matrix (physics models, hybrids through their physics part, Lagrangian networks): with
  ``p = M(q) qd`` and ``n(q, qd)`` the model's torque at zero acceleration (Coriolis, gravity,
  friction), ``r' = K (tau_ext - r)``. Discretely, with ``M_k (qd_k - qd_{k-1})`` for ``p``'s
  change less ``M``'s own (the ``C^T qd`` term: no acceleration is used),
  ``r_k = (1 - K dt) r_{k-1} + K [M_k (qd_k - qd_{k-1}) + dt (n_{k-1} - tau_{k-1})]``, ``K = 2 pi
  observer_hz``, started at zero in every episode. It is the residual low-passed at ``observer_hz``
  with the acceleration taken from the velocity's change. A hybrid's ``n`` is its torque at the
  measured state less its prior's ``M(q) qdd`` (``bias="measured"``): its network reads the
  acceleration and was trained on the measured one, so at zero acceleration it would be queried
  off its training inputs (the demo's hybrid: F95 10.8 N so, 8.8 N with the residual as trained).

Thresholds are per joint, calibrated on a contact-free log of the same robot (refused where it has
a contact) to ``false_alarms`` per 10 minutes: the log is cut into 1 s windows, each joint's
window maxima of ``|tau_external_est|`` sorted, and its threshold is the ``k+1``-th largest with
``k = floor(false_alarms x minutes / 10 / joints)``: with under 10 minutes of clean log ``k = 0``,
the largest excursion (an extrapolation: a longer log has larger ones). An alarm is a sample where
some joint's estimate crosses its threshold; a contact in the truth is detected when an alarm
comes before it ends (plus ``GRACE_S``), its delay the time from its first sample.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from racer5.learn.errors import LearnError

DETECTORS = ("auto", "residual", "momentum")
BIASES = ("auto", "rest", "measured")  # the momentum observer's n(q, qd): Detector.estimate
GRACE_S = 0.2  # s after a contact's end an alarm still counts as its detection
WINDOW_S = 1.0  # s: calibration windows; alarms closer than this are one false alarm
FORMAT = "racer5-detections"
CHANNELS = ("q", "qd", "qdd", "tau")
TRUTH = ("truth/contact", "truth/contact_force", "truth/external_tau")


@dataclass
class Detector:
    """A torque model as a contact detector: its prediction, and its mass matrix where it has one."""

    label: str
    predict: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
    mass: Callable[[np.ndarray], np.ndarray] | None
    kind: str = "residual"
    observer_hz: float = 30.0
    mjcf: str | None = None
    bias: str = "rest"  # the observer's n: "rest", the model at zero acceleration; "measured", see estimate

    def estimate(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, tau: np.ndarray,
                 episode: np.ndarray, dt: float) -> np.ndarray:  # fmt: skip
        """``tau_external_est`` (N, J) of every sample (model torque minus measured, filtered). The
        observer's ``n``: with ``bias="rest"`` the model at zero acceleration, with ``"measured"``
        the model at the measured state less ``M(q) qdd`` (the same for a rigid-body model)."""
        if self.kind == "residual":
            return self.predict(q, qd, qdd) - tau
        assert self.mass is not None
        mass = self.mass(q)
        if self.bias == "measured":  # a hybrid's residual where it was trained: at the measured acceleration
            n = self.predict(q, qd, qdd) - np.einsum("nij,nj->ni", mass, qdd)
        else:  # Coriolis, gravity, friction (and the drive's lift)
            n = self.predict(q, qd, np.zeros_like(qdd))
        dv = np.diff(qd, axis=0, prepend=qd[:1])
        drive = np.einsum("nij,nj->ni", mass, dv)
        drive[1:] += dt * (n[:-1] - tau[:-1])
        gain = 2 * math.pi * self.observer_hz
        decay = 1.0 - gain * dt
        if not 0.0 < decay < 1.0:
            raise LearnError(f"--observer-hz: {self.observer_hz:g} Hz is too fast for a {dt * 1e3:g} ms sample "
                             f"period (at most {0.99 / (2 * math.pi * dt):.0f} Hz)")  # fmt: skip
        from scipy.signal import lfilter

        out = np.zeros_like(tau)
        for a, b in _episode_runs(episode):
            piece = gain * drive[a:b]
            piece[0] = 0.0  # the observer starts at zero with each episode
            out[a:b] = lfilter([1.0], [1.0, -decay], piece, axis=0)
        return out


def _episode_runs(episode: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(episode) != 0) + 1
    bounds = np.concatenate([[0], edges, [len(episode)]])
    return [(int(a), int(b)) for a, b in itertools.pairwise(bounds)]


def _rigid_of(model: Any) -> Any:
    """The rigid-body part of a physics model (a hybrid's prior's), None where it has none."""
    from racer5.learn import physics as ph

    if isinstance(model, ph.NominalModel):
        return ph._rigid(model.mjcf).scaled(model.mass_scale, model.armature_scale)
    if isinstance(model, ph.OracleModel):
        return ph._rigid(model.mjcf)
    if isinstance(model, ph.IdentifiedModel):
        return model._rigid_model()
    if isinstance(model, ph.LeastSquaresModel):
        return ph.with_parameters(ph._rigid(model.mjcf).scaled(*model.start), np.asarray(model.theta))
    prior = getattr(model, "prior", None)
    return _rigid_of(prior) if prior is not None else None


def _mass_from_parts(model: Any, joints: int) -> Callable[[np.ndarray], np.ndarray] | None:
    """M(q) from a model that splits its torque (a Lagrangian network): its network's own mass
    matrix where it has one (:func:`_network_mass`), else the inertial part of unit accelerations,
    one column a joint."""
    fast = _network_mass(model, joints)
    if fast is not None:
        return fast
    try:
        model.parts(np.zeros((1, joints)), np.zeros((1, joints)), np.zeros((1, joints)))
    except (LearnError, AttributeError):
        return None

    def mass(q: np.ndarray) -> np.ndarray:
        zero = np.zeros_like(q)
        columns = []
        for j in range(joints):
            unit = zero.copy()
            unit[:, j] = 1.0
            columns.append(model.parts(q, zero, unit)["inertial"])
        return np.stack(columns, axis=2)

    return mass


def _network_mass(model: Any, joints: int) -> Callable[[np.ndarray], np.ndarray] | None:
    """M(q) of a Lagrangian network (a checkpoint's, or a hybrid's Lagrangian prior), without a
    prior of its own, from one evaluation of its ``mass_matrix``: the same matrix as the inertial
    part of unit accelerations (to float32 rounding), about six times cheaper. None: not such a model."""
    from racer5.learn.train import NetworkParts

    if not isinstance(model, NetworkParts):
        net: Any = getattr(model, "model", None)
        if not hasattr(net, "mass_matrix") or getattr(model, "prior", None) is not None:
            return None
        model = NetworkParts(net, model.scalers(), model.input_names, model._targets, model.n_joints)
    if not hasattr(model.model, "mass_matrix") or model.prior is not None:
        return None
    parts, targets = model, np.asarray(model.targets)

    def mass(q: np.ndarray) -> np.ndarray:
        import torch

        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        state, out = (q, np.zeros_like(q), np.zeros_like(q)), np.zeros((len(q), joints, joints))
        parts.model.eval()
        for i in range(0, len(q), 4096):
            x = np.stack([state[c][i : i + 4096, j] for c, j in parts.columns], axis=1)
            z = torch.from_numpy(np.asarray(parts.scalers.x.transform(x), dtype=np.float32))
            with torch.no_grad():
                h = parts.model.mass_matrix(z).double().numpy()
            out[i : i + len(x), targets[:, None], targets[None, :]] = h
        return out

    return mass


def load_detector(model: str | Path, calibration: str | Path, kind: str = "auto",
                  observer_hz: float = 30.0, bias: str = "auto") -> Detector:  # fmt: skip
    """The detector of ``model``: a checkpoint directory (a network's ``model.pt``, a physics
    model's ``physics.json``) or a built-in physics model's name, built from (``identified``:
    fitted on) the calibration log, as ``predict --model`` takes them. ``bias``: the observer's
    ``n`` (:data:`BIASES`; auto: ``measured`` for a hybrid, whose network reads the acceleration,
    ``rest`` for every other model)."""
    from racer5.learn.config import FeatureSpec
    from racer5.learn.data import load_dataset
    from racer5.learn.registry import is_builtin, is_physics_checkpoint

    if kind not in DETECTORS:
        raise LearnError(f"--detector: {kind!r} is not one of {', '.join(DETECTORS)}")
    if bias not in BIASES:
        raise LearnError(f"bias: {bias!r} is not one of {', '.join(BIASES)}")
    if is_builtin(model):
        from racer5.learn.physics import physics_model
        from racer5.learn.registry import BY_NAME

        if BY_NAME[str(model)].fitted:  # fitted on the calibration log's rows
            source: Any = load_dataset([str(calibration)], FeatureSpec())
        else:  # read from its attributes: no dataset built
            from racer5.acquisition.log import read_log

            attrs = read_log(calibration, channels=[], lazy=True).attrs
            source = SimpleNamespace(attrs=attrs, imported=attrs.get("protocol") == "imported")
        torque_model: Any = physics_model(str(model), source)
        label, mjcf = str(model), getattr(torque_model, "mjcf", None)
    elif is_physics_checkpoint(model):
        from racer5.learn.physics import load_physics

        torque_model, _ = load_physics(model)
        label, mjcf = f"{torque_model.name} ({model})", getattr(torque_model, "mjcf", None)
    else:
        from racer5.learn.checkpoint import TorquePredictor, refuse_offline

        if not Path(model).exists():
            raise LearnError(f"--model: {model}: no checkpoint there, nor a built-in physics model")
        torque_model = TorquePredictor.load(model)
        refuse_offline(torque_model, model, "a detector")
        if torque_model.window > 1:  # its windows would reach across the log's episodes
            raise LearnError(f"--model: {model} reads a history of {torque_model.window} samples; detect takes "
                             "models of the row's state only (train one without --history)")  # fmt: skip
        if list(torque_model._targets) != list(range(torque_model.n_joints)):
            raise LearnError(f"--model: {model} predicts joints {torque_model.target_names}; detect needs every "
                             "joint's torque")  # fmt: skip
        label, mjcf = f"{torque_model.arch} ({model})", torque_model.mjcf
    rigid = _rigid_of(torque_model)
    mass = rigid.mass_matrix if rigid is not None else None
    if mass is None and kind != "residual":  # a Lagrangian network's inertial part, or a hybrid's Lagrangian prior's
        n = getattr(torque_model, "n_joints", None) or _joints_of(mjcf)
        prior = getattr(torque_model, "prior", None)
        mass = _mass_from_parts(prior if prior is not None else torque_model, n) if n else None
    if kind == "auto":
        kind = "momentum" if mass is not None else "residual"
    if kind == "momentum" and mass is None:
        raise LearnError(f"--detector momentum: {label} has no mass matrix (a pure network); use --detector "
                         "residual, a hybrid, a Lagrangian network or a physics model")  # fmt: skip
    return Detector(label, torque_model.predict, mass, kind, observer_hz, mjcf, _bias_of(torque_model, bias))


def _bias_of(model: Any, bias: str) -> str:
    """``auto``'s observer bias: ``measured`` for a network over a prior (a hybrid: its residual as
    trained, at the measured acceleration), ``rest`` for every other model."""
    if bias != "auto":
        return bias
    return "measured" if getattr(model, "prior", None) is not None and hasattr(model, "model") else "rest"


def _joints_of(mjcf: str | None) -> int | None:
    if mjcf is None:
        return None
    from racer5.sim.robot import load_model

    return int(load_model(xml=mjcf).nv)


@dataclass
class LogSignals:
    """What a detector reads of a log: measured state and torque, labels, the truth where there."""

    path: str
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    episode: np.ndarray
    dt: float
    joint_names: list[str]
    robot: str  # the arm's identity: its MJCF's model name and joints
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    mjcf: str | None = None
    revision: int | None = None  # a sweep's simulator revision (absent: 1); None: an imported log

    @property
    def minutes(self) -> float:
        return len(self.tau) * self.dt / 60.0


def read_signals(path: str | Path) -> LogSignals:
    """A log's measured channels (and contact truth where it has it), one :class:`LogError` line else."""
    from racer5.acquisition.log import read_log

    log = read_log(path, channels=[*CHANNELS, *TRUTH], missing_ok=True)
    mjcf = str(log.attrs["mjcf"]) if "mjcf" in log.attrs else None
    robot = f"{_model_name(mjcf)} ({', '.join(log.joint_names)})"
    truth = {c: np.asarray(log[c]) for c in TRUTH if c in log}
    q, qd, qdd, tau = (np.asarray(log[c], dtype=np.float64) for c in CHANNELS)
    revision = None if log.attrs.get("protocol") == "imported" else int(log.attrs.get("simulator_revision", 1))
    return LogSignals(str(path), q, qd, qdd, tau, np.asarray(log["episode"]), float(log.attrs["sample_period"]),
                      log.joint_names, robot, truth, mjcf, revision)  # fmt: skip


def _model_name(mjcf: str | None) -> str:
    if mjcf is None:
        return "an arm without an MJCF"
    from racer5.sim.description import describe_robot

    return describe_robot(text=mjcf).name


def calibrate(estimate: np.ndarray, dt: float, false_alarms: float,
              keep: np.ndarray | None = None) -> tuple[np.ndarray, int]:  # fmt: skip
    """Per-joint thresholds for ``false_alarms`` per 10 minutes on a clean log's estimate (the
    module docstring's rule); returns them and the false alarms allowed per joint on that log.
    ``keep`` (N,) bool: only those samples count (a pushed log's samples away from its contacts,
    :func:`away_from_contacts`), and only their time."""
    if keep is not None:
        estimate = np.where(keep[:, None], estimate, 0.0)
    n, joints = estimate.shape
    kept = n if keep is None else int(keep.sum())
    window = max(1, round(WINDOW_S / dt))
    whole = n // window
    peaks = np.abs(estimate[: whole * window]).reshape(whole, window, joints).max(axis=1) if whole else None
    if peaks is None or whole < 2:
        raise LearnError(f"--calibrate: {n * dt:.1f} s of log; calibration needs at least {2 * WINDOW_S:g} s")
    allowed = math.floor(false_alarms * kept * dt / 600.0 / joints)
    allowed = min(allowed, whole - 1)
    return np.sort(peaks, axis=0)[::-1][allowed] * (1 + 1e-9), allowed


def away_from_contacts(contact: np.ndarray, episode: np.ndarray, dt: float) -> np.ndarray:
    """(N,) True on the samples a pushed log calibrates on: outside every contact and the
    :data:`GRACE_S` after its end (the servo's recovery after it stays in)."""
    from racer5.sim.contacts import contact_events

    keep = np.ones(len(contact), dtype=bool)
    for a, b in contact_events(contact, episode):
        keep[a : b + round(GRACE_S / dt)] = False
    return keep


def alarm_onsets(alarm_any: np.ndarray, dt: float) -> np.ndarray:
    """The samples where an alarm starts; an alarm within :data:`WINDOW_S` of the one before is
    the same alarm."""
    edge = np.diff(np.concatenate([[0], alarm_any.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edge == 1), np.flatnonzero(edge == -1)
    gap = round(WINDOW_S / dt)
    keep = np.ones(len(starts), dtype=bool)
    keep[1:] = starts[1:] - ends[:-1] > gap
    return starts[keep]


@dataclass
class Detection:
    """``racer5 detect``'s result: per sample alarms and estimates, per contact delays (truth)."""

    detector: str
    model: str
    thresholds: np.ndarray  # (J,) N m
    alarm: np.ndarray  # (N, J) bool
    estimate: np.ndarray  # (N, J) N m
    dt: float
    allowed: int  # false alarms per joint the calibration allowed on its log
    calibration_minutes: float
    contacts: dict[str, np.ndarray] | None = None  # start, stop, peak_force_n, detected, delay_s
    false_alarms: int | None = None  # alarms away from every contact (a log with truth: all alarms are
    nmse: np.ndarray | None = None  # (J,) estimate against truth/external_tau over contact samples

    @property
    def minutes(self) -> float:
        return len(self.alarm) * self.dt / 60.0

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "detector": self.detector, "model": self.model, "thresholds_nm": self.thresholds.tolist(),
            "alarm_samples": int(self.alarm.any(axis=1).sum()), "robot_time_s": len(self.alarm) * self.dt,
            "calibration_minutes": self.calibration_minutes, "false_alarms_allowed_per_joint": self.allowed,
        }  # fmt: skip
        if self.contacts is not None:
            c, false_alarms = self.contacts, self.false_alarms or 0
            delays = c["delay_s"][c["detected"]]
            lags = c["latency_s"][np.isfinite(c["latency_s"])] if "latency_s" in c else np.zeros(0)
            out |= {"contacts": len(c["start"]), "detected": int(c["detected"].sum()),
                    "median_delay_s": float(np.median(delays)) if len(delays) else None,
                    "median_latency_s": float(np.median(lags)) if len(lags) else None,
                    "false_alarms": self.false_alarms,
                    "false_alarms_per_10min": false_alarms / max(self.minutes, 1e-9) * 10,
                    "external_tau_nmse": None if self.nmse is None else
                    [None if math.isnan(v) else float(v) for v in self.nmse]}  # fmt: skip
        return out


def score(alarm_any: np.ndarray, contact: np.ndarray, force: np.ndarray, episode: np.ndarray,
          dt: float) -> tuple[dict[str, np.ndarray], int]:  # fmt: skip
    """Per contact of the truth: its peak force, whether an alarm came before its end (plus
    :data:`GRACE_S`), the delay from its first sample, the force it had reached at the alarm (what
    ISO/TS 15066's limits bound; 0 where the alarm came after its end); and the alarms away from
    every contact."""
    from racer5.sim.contacts import contact_events

    events = contact_events(contact, episode)
    grace = round(GRACE_S / dt)
    first_alarm = np.flatnonzero(alarm_any)
    detected, delay, peaks, at_alarm = [], [], [], []
    near = np.zeros(len(alarm_any), dtype=bool)
    magnitude = np.linalg.norm(force, axis=1)
    for a, b in events:
        i = np.searchsorted(first_alarm, a)
        hit = i < len(first_alarm) and first_alarm[i] < b + grace
        detected.append(hit)
        delay.append((first_alarm[i] - a) * dt if hit else np.nan)
        peaks.append(float(magnitude[a:b].max()))
        at_alarm.append(float(magnitude[first_alarm[i]]) if hit else np.nan)  # 0 after the contact's end
        near[a : b + grace] = True
    onsets = alarm_onsets(alarm_any & ~near, dt)
    contacts = {"start": events[:, 0].astype(np.int64), "stop": events[:, 1].astype(np.int64),
                "peak_force_n": np.asarray(peaks), "detected": np.asarray(detected, dtype=bool),
                "delay_s": np.asarray(delay), "force_at_alarm_n": np.asarray(at_alarm)}  # fmt: skip
    return contacts, len(onsets)


def external_nmse(estimate: np.ndarray, truth: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """Per joint: mean squared error over contact samples / the truth's variance there (NaN where
    a joint's external torque does not vary)."""
    c = contact.astype(bool)
    if not c.any():
        return np.full(estimate.shape[1], np.nan)
    var = truth[c].var(axis=0)
    mse = ((estimate[c] - truth[c]) ** 2).mean(axis=0)
    return np.where(var > 1e-12, mse / np.where(var > 1e-12, var, 1.0), np.nan)


MIN_OBSERVER_HZ = 0.1  # the slowest momentum observer detect takes: a 1.6 s time constant, 20x a contact pulse's


def check_calibration(data: LogSignals, clean: LogSignals) -> None:
    """Refuse a calibration log of another robot than the log's, another sample rate or simulator
    revision (a sweep's: its servo moved otherwise), or one with contacts (one line)."""
    if clean.robot != data.robot:
        raise LearnError(f"--calibrate: {clean.path} is a log of {clean.robot}, {data.path} one of {data.robot}")
    if None not in (clean.mjcf, data.mjcf) and clean.mjcf != data.mjcf:  # a payload's body is in the MJCF
        raise LearnError(f"--calibrate: {clean.path} is a log of another arm or payload than {data.path} (their MJCFs "
                         "differ); calibrate on a contact-free log of the same arm and payload")  # fmt: skip
    if abs(clean.dt - data.dt) > 1e-12:
        raise LearnError(f"--calibrate: {clean.path} is sampled every {clean.dt * 1e3:g} ms, {data.path} every "
                         f"{data.dt * 1e3:g} ms")  # fmt: skip
    if None not in (clean.revision, data.revision) and clean.revision != data.revision:  # another servo's motion
        raise LearnError(f"--calibrate: {clean.path} is a sweep of simulator revision {clean.revision}, {data.path} "
                         f"one of revision {data.revision}; calibrate on a sweep of the same racer5")  # fmt: skip
    contact = clean.truth.get("truth/contact")
    if contact is not None and contact.any():
        from racer5.sim.contacts import contact_events

        raise LearnError(f"--calibrate: {clean.path} holds {len(contact_events(contact, clean.episode))} contacts; "
                         "calibrate on a contact-free log (a sweep without --contacts)")  # fmt: skip


def check_model(data: LogSignals, detector: Detector) -> None:
    """Refuse a model of another robot than the log's (one line)."""
    if detector.mjcf is not None and data.mjcf is not None and _model_name(detector.mjcf) != _model_name(data.mjcf):
        raise LearnError(f"--model: {detector.label} is a model of {_model_name(detector.mjcf)}, {data.path} a log "
                         f"of {_model_name(data.mjcf)}")  # fmt: skip
    nj = _joints_of(detector.mjcf)
    if nj is not None and nj != len(data.joint_names):
        raise LearnError(f"--model: {detector.label} has {nj} joints, {data.path} {len(data.joint_names)}")


def run_detector(detector: Detector, data: LogSignals, clean: LogSignals, false_alarms: float = 1.0,
                 pushed: bool = False) -> Detection:  # fmt: skip
    """Calibrate ``detector`` on ``clean`` and run it over ``data`` (both read by :func:`read_signals`).
    ``pushed``: ``clean`` is a pushed log with the truth, calibrated on away from its contacts
    (:func:`away_from_contacts`: the recovery after each push counts), not a contact-free one."""
    if not (false_alarms > 0 and math.isfinite(false_alarms)):
        raise LearnError(f"--false-alarms: {false_alarms:g} must be a positive rate per 10 minutes")
    keep = None
    if pushed:
        if "truth/contact" not in clean.truth:
            raise LearnError(f"--calibrate: {clean.path} has no contact truth to calibrate away from")
        keep = away_from_contacts(clean.truth["truth/contact"], clean.episode, clean.dt)
        check_calibration(data, replace(clean, truth={}))
    else:
        check_calibration(data, clean)
    check_model(data, detector)
    calibration = detector.estimate(clean.q, clean.qd, clean.qdd, clean.tau, clean.episode, clean.dt)
    thresholds, allowed = calibrate(calibration, clean.dt, false_alarms, keep)
    estimate = detector.estimate(data.q, data.qd, data.qdd, data.tau, data.episode, data.dt)
    alarm = np.abs(estimate) > thresholds
    minutes = clean.minutes if keep is None else float(keep.sum()) * clean.dt / 60.0
    result = Detection(detector.kind, detector.label, thresholds, alarm, estimate, data.dt, allowed, minutes)
    if "truth/contact" in data.truth:
        t = data.truth
        result.contacts, result.false_alarms = score(alarm.any(axis=1), t["truth/contact"], t["truth/contact_force"],
                                                     data.episode, data.dt)  # fmt: skip
        result.nmse = external_nmse(estimate, t["truth/external_tau"], t["truth/contact"])
        result.contacts["latency_s"] = latency(result.contacts, alarm.any(axis=1), t["truth/external_tau"],
                                               thresholds, data.dt)  # fmt: skip
    return result


def latency(contacts: dict[str, np.ndarray], alarm_any: np.ndarray, truth: np.ndarray, thresholds: np.ndarray,
            dt: float) -> np.ndarray:  # fmt: skip
    """Per detected contact, the detector's own lag: from the first sample where the true external
    torque crosses a joint's threshold to the alarm (NaN where missed or the truth never crosses;
    negative where noise raised the alarm first). The delay from the contact's start adds the
    pulse's own rise to it."""
    out = np.full(len(contacts["start"]), np.nan)
    for k, (a, b, hit) in enumerate(zip(contacts["start"], contacts["stop"], contacts["detected"], strict=True)):
        over = np.flatnonzero((np.abs(truth[a:b]) > thresholds).any(axis=1))
        if hit and len(over):
            out[k] = contacts["delay_s"][k] - over[0] * dt
    return out


def write_detection(out: Path, result: Detection, data: LogSignals, calibration: str) -> None:
    """The output file (atomic): ``alarm`` (N, J) bool, ``tau_external_est`` (N, J) N m, ``time``,
    ``episode``, per contact ``contacts/*`` (with the truth: ``delay_s`` NaN where missed, ``latency_s``), the
    summary as the ``summary`` attribute (JSON)."""
    from racer5.acquisition.files import write_hdf5

    def build(f: Any) -> None:
        f.attrs.update(format=FORMAT, log=data.path, calibration=calibration, detector=result.detector,
                       model=result.model, joint_names=json.dumps(data.joint_names), sample_period=data.dt,
                       summary=json.dumps(result.summary()))  # fmt: skip
        f.create_dataset("alarm", data=result.alarm, compression="lzf")
        f.create_dataset("tau_external_est", data=result.estimate).attrs["units"] = "N m"
        f.create_dataset("thresholds", data=result.thresholds).attrs["units"] = "N m"
        f.create_dataset("time", data=np.arange(len(result.alarm)) * data.dt).attrs["units"] = "s"
        f.create_dataset("episode", data=data.episode, compression="lzf")
        for name, values in (result.contacts or {}).items():
            f.create_dataset(f"contacts/{name}", data=values)
        if result.contacts is not None:
            f["contacts/delay_s"].attrs["units"] = "s"
            f["contacts/peak_force_n"].attrs["units"] = "N"
            f["contacts/force_at_alarm_n"].attrs["units"] = "N"

    write_hdf5(out, build, result.estimate.nbytes * 2 + result.alarm.nbytes + (1 << 20))


def detect(model: str | Path, data: str | Path, calibration: str | Path, out: str | Path | None = None, *,
           detector: str = "auto", false_alarms: float = 1.0, observer_hz: float = 30.0,
           force: bool = False) -> Detection:  # fmt: skip
    """``racer5 detect``: ``model``'s detector calibrated on the clean log ``calibration`` to
    ``false_alarms`` per 10 minutes, run over ``data``, written to ``out`` where given."""
    if out is not None:
        from racer5.acquisition.files import check_output
        from racer5.learn.registry import is_builtin

        inputs = [data, calibration] + ([] if is_builtin(model) else [model])
        check_output(Path(out), inputs, force=force, kind="detections")
    if not (observer_hz > 0 and math.isfinite(observer_hz)):
        raise LearnError(f"--observer-hz: {observer_hz:g} must be a positive frequency")
    if observer_hz < MIN_OBSERVER_HZ:
        raise LearnError(f"--observer-hz: {observer_hz:g} Hz is below {MIN_OBSERVER_HZ:g} Hz (a time constant of "
                         f"{1 / (2 * math.pi * observer_hz):.3g} s): the observer would follow no contact")  # fmt: skip
    signals, clean = read_signals(data), read_signals(calibration)
    check_calibration(signals, clean)  # before a model is fitted on it
    result = run_detector(load_detector(model, calibration, detector, observer_hz), signals, clean, false_alarms)
    if out is not None:
        write_detection(Path(out), result, signals, str(calibration))
    return result
