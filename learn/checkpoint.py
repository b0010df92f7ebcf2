"""Checkpoints: one directory, everything needed to predict, and a small prediction API.

``DIR/model.pt`` holds the weights, the architecture and its arguments, the input and target
names, the scaler statistics, the training configuration, the metrics and the per-epoch
history; ``DIR/metrics.json`` repeats the metrics for people and scripts.

>>> predictor = TorquePredictor.load("runs/single")          # doctest: +SKIP
>>> tau = predictor.predict(q, qd, qdd)                       # doctest: +SKIP
"""

from __future__ import annotations

import io
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from racer5 import __version__, jsonio
from racer5.acquisition.files import HDF5_SIGNATURE, atomic_output, output_directory, recognise
from racer5.acquisition.log import MAGNITUDE_LIMIT
from racer5.errors import UserError
from racer5.learn.config import TrainConfig, parse_input, train_config_from_mapping
from racer5.learn.data import CHANNELS, Scalers, joints_of
from racer5.learn.ensemble import ensemble_model, ensemble_record, predictive_std
from racer5.learn.errors import LearnError
from racer5.learn.features import input_matrix, state_columns
from racer5.learn.guard import ResidualGuard
from racer5.learn.physics import TorqueModel, prior_from_dict
from racer5.learn.registry import PHYSICS_FILE, is_physics_checkpoint
from racer5.learn.scaling import Standardiser
from racer5.learn.train import LAGRANGIAN_PRIOR, NetworkParts, TrainResult, config_dict
from racer5.models.registry import BY_NAME as ARCHITECTURE_BY_NAME

FORMAT = "racer5-checkpoint"
_PREDICT_ROWS = 1 << 16  # rows a prediction runs the network on at a time
VERSION = 1


def resolved_config(result: TrainResult) -> dict[str, Any]:
    """The training config as it ran: hidden sizes and activation resolved from the architecture's defaults."""
    hidden = result.arch_kwargs["hidden"]
    entry = ARCHITECTURE_BY_NAME[result.config.arch]
    one = not entry.grouped and entry.networks == 1  # one list of sizes (the single network, the GRU)
    sizes = [list(hidden)] if one else [list(h) for h in hidden]
    activation = result.config.resolved_activation()
    resolved = config_dict(replace(result.config, hidden=tuple(tuple(h) for h in sizes), activation=activation))
    if resolved["ensemble"] == 1:  # one network: as before ensembles were (older checkpoints' own config)
        del resolved["ensemble"]
    return resolved


def save_checkpoint(result: TrainResult, out: str | Path) -> Path:
    """The trained model as a checkpoint directory (``model.pt``, ``metrics.json``); a failed
    write leaves no half of it (and no empty directory it made)."""
    out = Path(out)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "racer5_version": __version__,
        "arch": result.config.arch,
        "arch_kwargs": result.arch_kwargs,
        "state_dict": result.model.state_dict(),
        "input_names": result.data.input_names,
        "target_names": result.data.target_names,
        "joint_groups": result.data.joint_groups,
        "joint_names": result.data.joint_names,  # the robot it was trained on (predict warns on others)
        "sweep_id": result.data.attrs.get("sweep_id"),
        "scalers": result.scalers.state(),
        "scaling": result.config.scaling,
        "eval_scale": [float(v) for v in result.eval_scale],
        "train_config": resolved_config(result),
        "metrics": result.metrics,
        "history": result.history,
        "data": result.data.sources,
        # the arm's kinematic model (a payload told or adapted later is added on it); None: an imported log's
        "mjcf": result.data.attrs.get("mjcf"),
        # a hybrid's physics prior as plain data (no code): predict adds it to the network's residual
        "prior": None if result.prior is None else result.prior.to_dict(),
        # a hybrid's residual guard (racer5.learn.guard): its reference rows and thresholds, plain data
        "residual_guard": None if result.guard is None else result.guard.to_dict(),
        **ensemble_record(result.model),  # an ensemble's members (--ensemble N); nothing for one network
    }
    buffer = io.BytesIO()  # serialised in memory, written by Python: a full disk is an OutputError, not
    torch.save(payload, buffer)  # torch's RuntimeError from inside its zip writer
    summary = {"arch": result.config.arch, "metrics": result.metrics, "history": result.history,
               "train_config": resolved_config(result)}  # fmt: skip
    existed = (out / "model.pt").exists()
    with output_directory(out):
        with atomic_output(out / "model.pt") as tmp:
            tmp.write_bytes(buffer.getvalue())
        try:
            with atomic_output(out / "metrics.json") as tmp:
                tmp.write_text(jsonio.dumps(summary, indent=2))
        except BaseException:
            if not existed:  # a model without its metrics is half a checkpoint
                (out / "model.pt").unlink(missing_ok=True)
            raise
    return out


class TorquePredictor:
    """A trained model that maps joint states to torques in N m."""

    def __init__(self, payload: dict[str, Any]) -> None:
        self.payload = payload
        self.arch: str = payload["arch"]
        self.input_names: list[str] = payload["input_names"]
        self.target_names: list[str] = payload["target_names"]
        self.metrics: dict[str, Any] = payload["metrics"]
        self.model = ensemble_model(self.arch, payload["arch_kwargs"], payload.get("ensemble"))
        self.model.load_state_dict(payload["state_dict"])
        self.model.eval()
        s = payload["scalers"]
        self.x_mean, self.x_scale = np.array(s["x_mean"]), np.array(s["x_scale"])
        self.y_mean, self.y_scale = np.array(s["y_mean"]), np.array(s["y_scale"])
        self._inputs = [parse_input(n) for n in self.input_names]  # (channel, joint, function, lag)
        self._lags = sorted({lag for *_, lag in self._inputs})
        self.window = 1 + max(self._lags[-1], 0) - min(self._lags[0], 0)  # samples a row's inputs span
        self._ring: np.ndarray | None = None  # step's last samples (window, 3, J), and how many it was given
        self._filled = 0
        self.prior = saved_prior(payload["prior"]) if payload.get("prior") else None
        guard = payload.get("residual_guard")
        self.guard = ResidualGuard.from_dict(guard) if guard is not None else None
        self._targets = joints_of(self.target_names)
        if self.guard is not None and (
            self.prior is None
            or self.guard.reference.shape[1] != len(self.input_names)
            or len(self.guard.sensitivity) != len(self.target_names)
        ):
            raise LearnError("'residual_guard' must be a hybrid's, one reference column per input, one row per torque")
        self.n_joints: int = trained_joints(payload)
        # for the one-sample path: folded scaling, float32 weights, no autograd
        self._x_mean32 = torch.tensor(self.x_mean, dtype=torch.float32)
        self._x_scale32 = torch.tensor(self.x_scale, dtype=torch.float32)

    @property
    def config(self) -> TrainConfig:
        """The training configuration it was made with, typed (hidden sizes resolved)."""
        return train_config_from_mapping(self.payload["train_config"])

    @classmethod
    def load(cls, path: str | Path) -> TorquePredictor:
        p = Path(path)
        file = p / "model.pt" if p.is_dir() else p
        if not file.exists():
            gone = "" if p.exists() else " (no such file or directory)"
            raise LearnError(f"{path}: no checkpoint (model.pt) there{gone}")
        if _starts_hdf5(file):  # a log (or another HDF5 file) given where a checkpoint belongs
            raise LearnError(f"{file} is {recognise(file)}, not a checkpoint: give the directory that train, tune, "
                             "compare, identify or adapt wrote")  # fmt: skip
        try:
            payload = torch.load(file, map_location="cpu", weights_only=True)  # never unpickle code
        except Exception as exc:
            raise LearnError(f"{file}: not a readable racer5 checkpoint ({type(exc).__name__})") from None
        if not isinstance(payload, dict) or payload.get("format") != FORMAT:
            raise LearnError(f"{file}: not a racer5 checkpoint")
        if payload.get("version") != VERSION:
            raise LearnError(f"{file}: checkpoint version {payload.get('version')}, this racer5 reads {VERSION}")
        try:
            _check_manifest(payload)
            predictor = cls(payload)
            _ = predictor.config  # its saved training configuration reads back (a tampered one: one line here)
        except UserError as exc:  # LearnError, and a saved config's ConfigError
            raise LearnError(f"{file}: not a valid racer5 checkpoint ({exc})") from None
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError, OverflowError) as exc:
            reason = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())[:160]
            raise LearnError(f"{file}: not a valid racer5 checkpoint ({type(exc).__name__}: {reason})") from None
        from racer5.learn.payloads import read_payload_file

        adapted = read_payload_file(p) if p.is_dir() else None  # racer5 adapt's payload.json beside it
        if adapted is not None:
            predictor.tell_payload(*adapted)
        return predictor

    @property
    def mjcf(self) -> str | None:
        """The arm's MJCF: the prior's, else the training log's (None: an older checkpoint, an import)."""
        return getattr(self.prior, "mjcf", None) or self.payload.get("mjcf")

    def tell_payload(self, payload: Any, mjcf: str | None = None) -> None:
        """Add a payload (:class:`racer5.sim.payload.Payload`) the model was not trained with: its exact
        rigid-body torque on the arm's kinematics, added to every prediction. A pure network cannot be
        told (it has no rigid-body part that a payload changes): refused in one line."""
        from racer5.learn.payloads import WithPayload

        if self.prior is None and not ARCHITECTURE_BY_NAME[self.arch].physical:
            raise LearnError(f"payload: a pure network ({self.arch}) cannot be told a payload: it has no rigid-body "
                             "part; use a hybrid (--prior), a Lagrangian network or a physics model")  # fmt: skip
        mjcf = mjcf or self.mjcf
        if mjcf is None:
            raise LearnError("payload: the checkpoint has no kinematic model to add a payload on (an older one)")
        self._payload = WithPayload(None, payload, mjcf)  # every joint's torque: a prior's drive takes them all

    def _added(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray | float:
        """A told payload's torque where no prior carries it (a Lagrangian network)."""
        told = getattr(self, "_payload", None)
        return 0.0 if told is None or self.prior is not None else told.added(q, qd, qdd)[:, self._targets]

    def scalers(self) -> Scalers:
        return Scalers(Standardiser.of(self.x_mean, self.x_scale), Standardiser.of(self.y_mean, self.y_scale))

    @property
    def offline_only(self) -> bool:
        """Whether its inputs read samples after the row (``--history-window centred``): no use on a running robot."""
        return any(lag > 0 for lag in self._lags)

    def features(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, episode: np.ndarray | None = None) -> np.ndarray:
        """The model's input matrix from (N, J) joint arrays (J: the joints it was trained on), rows
        in time order; ``episode`` (N,) marks the trajectories a history stays inside (None: one).
        A row without a full history window has NaN inputs (:mod:`racer5.learn.features`)."""
        state = [np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (q, qd, qdd)]
        if any(a.shape[1] != self.n_joints for a in state) or len({len(a) for a in state}) != 1:
            shapes = [a.shape for a in state]
            raise LearnError(f"q, qd, qdd must be (N, {self.n_joints}) arrays of one length, got {shapes}")
        if episode is not None and np.shape(episode) != (len(state[0]),):
            raise LearnError(f"episode must be ({len(state[0])},), one id per row, got {np.shape(episode)}")
        x, _ = input_matrix(self.input_names, state_columns(*state), len(state[0]), episode, np.float64)
        return x

    def predict(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, episode: np.ndarray | None = None) -> np.ndarray:
        """Torques (N, len(target_names)) in N m for arrays of joint states, rad-based units; a history
        model's rows are in time order, ``episode`` marking its trajectories (None: one), and a row
        without a full window is NaN."""
        x = self.features(q, qd, qdd, episode)
        with torch.no_grad():  # a block of rows at a time, as predict_array: a Lagrangian network's tangents
            z = torch.from_numpy(((x - self.x_mean) / self.x_scale).astype(np.float32))  # are 320 floats a row
            y = torch.cat([self.model(b) for b in z.split(_PREDICT_ROWS)]).numpy().astype(np.float64)
        y[np.isnan(x).any(axis=1)] = np.nan  # no full window: no prediction (a group network may not see it)
        residual = y * self.y_scale + self.y_mean
        if self.guard is not None:  # a hybrid's residual faded out off the training data
            residual *= self.guard.weight(z.numpy())
        return residual + self._prior(q, qd, qdd) + self._added(q, qd, qdd)

    def predict_std(
        self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, episode: np.ndarray | None = None
    ) -> np.ndarray:
        """An ensemble's (``--ensemble N``) total predictive std (N, T) in N m beside :meth:`predict`'s
        mean: its members' spread and its calibrated noise combined (racer5.learn.ensemble)."""
        z = (self.features(q, qd, qdd, episode) - self.x_mean) / self.x_scale
        return predictive_std(self.model, z, self.y_scale)

    def _prior(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray | float:
        """The hybrid's prior (0 without one), a told payload inside it (through its drive)."""
        if self.prior is None:
            return 0.0
        q, qd, qdd = np.atleast_2d(q), np.atleast_2d(qd), np.atleast_2d(qdd)
        told = getattr(self, "_payload", None)
        if told is None:
            return self.prior.predict(q, qd, qdd)[:, self._targets]
        from racer5.learn.payloads import told_torque

        return told_torque(self.prior, told.added, q, qd, qdd)[:, self._targets]

    def parts(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> dict[str, np.ndarray]:
        """The torque's inertial, Coriolis, gravity and friction parts, (N, J) each in N m, of a
        model that reports them (``--arch lagrangian``; a hybrid's prior parts added)."""
        return NetworkParts(self.model, self.scalers(), self.input_names, self._targets, self.n_joints,
                            self.prior, guard=self.guard).parts(q, qd, qdd)  # fmt: skip

    def predict_one(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """One sample, (J,) each -> (T,): the controller-rate path, no batching overhead. A history
        model needs the samples before it: :meth:`step` keeps them."""
        if self.window > 1:
            raise LearnError(f"predict_one: the model reads a history of {self.window} samples; call step(q, qd, qdd) "
                             "once per sample (it keeps the past ones), or predict on arrays")  # fmt: skip
        state = (q, qd, qdd)
        x = torch.tensor([_value(state[CHANNELS.index(c)][j], fn) for c, j, fn, _ in self._inputs], dtype=torch.float32)
        return self._one((x - self._x_mean32) / self._x_scale32, q, qd, qdd)

    def step(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """The next sample of a running robot, (J,) each -> (T,) N m: a causal history model's
        prediction from this sample and the ones before it, kept in a ring buffer (NaN until the
        buffer holds a full window; :meth:`reset` starts a new trajectory). It agrees with
        :meth:`predict` on the same samples as one trajectory. A centred window (it reads samples
        after the row) is refused: it is offline only."""
        if self.offline_only:
            raise LearnError("step: the model's history window is centred (it reads samples after the row): offline "
                             "only; predict on whole trajectories instead")  # fmt: skip
        if self._ring is None:
            self._ring, self._filled = np.zeros((self.window, 3, self.n_joints)), 0
        buffer = self._ring
        buffer[self._filled % self.window] = np.asarray([q, qd, qdd], dtype=np.float64)
        self._filled += 1
        if self._filled < self.window:
            return np.full(len(self.target_names), np.nan)
        now = (self._filled - 1) % self.window
        x = np.array([_value(buffer[(now + lag) % self.window, CHANNELS.index(c), j], fn)
                      for c, j, fn, lag in self._inputs])  # fmt: skip
        return self._one(torch.from_numpy(((x - self.x_mean) / self.x_scale).astype(np.float32)), q, qd, qdd)

    def reset(self) -> None:
        """Forget :meth:`step`'s past samples (a new trajectory begins)."""
        self._ring = None

    def _one(self, z: torch.Tensor, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """One row's torque from its standardised inputs ``z`` (F,): the network, then its prior."""
        with torch.inference_mode():
            y = self.model(z.unsqueeze(0))[0].numpy()
        residual = y * self.y_scale + self.y_mean
        if self.guard is not None:
            residual = residual * self.guard.weight(z.numpy()[None])[0]
        prior = 0.0 if self.prior is None else np.asarray(self._prior(q, qd, qdd))[0]
        added = np.asarray(self._added(q, qd, qdd))
        return residual + prior + (added[0] if added.ndim else added)


def _value(v: float, fn: str) -> float:
    """An input's value: the sample itself, or its sine or cosine (``--angle-encoding sincos``)."""
    return float(np.sin(v)) if fn == "sin" else float(np.cos(v)) if fn == "cos" else float(v)


def saved_prior(d: dict[str, Any]) -> TorqueModel | NetworkParts:
    """A hybrid's prior from its plain data: a physics model, or a Lagrangian network (``--prior lagrangian``)."""
    if isinstance(d, dict) and d.get("kind") == LAGRANGIAN_PRIOR:
        return NetworkParts.from_dict(d)
    return prior_from_dict(d)


def trained_joints(payload: dict[str, Any]) -> int:
    """The joint count the checkpoint was trained on (0.2 checkpoints, which lack it, are all Racer-5s)."""
    return int(((payload.get("train_config") or {}).get("features") or {}).get("n_joints") or 6)


def _check_manifest(payload: dict[str, Any]) -> None:
    """The checkpoint agrees with itself: names, scalers and the network's sizes (before building it)."""
    for key in ("arch", "arch_kwargs", "state_dict", "input_names", "target_names", "scalers", "eval_scale"):
        if key not in payload:
            raise LearnError(f"no {key!r}")
    inputs, targets, kwargs = payload["input_names"], payload["target_names"], payload["arch_kwargs"]
    for key in ("input_names", "target_names"):
        names = payload[key]
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            raise LearnError(f"{key!r} must be a non-empty list of names")
    if not isinstance(payload.get("prior"), dict | None):
        raise LearnError(f"'prior' must be a physics model's data or none, not a {type(payload['prior']).__name__}")
    if not isinstance(payload["scalers"], dict) or not isinstance(payload["eval_scale"], list | tuple):
        raise LearnError("'scalers' must be a table and 'eval_scale' a list")
    scale = np.asarray(payload["eval_scale"], dtype=np.float64)
    if not (np.isfinite(scale).all() and (scale > 0).all()):
        raise LearnError("'eval_scale' must be finite positive numbers")
    if not isinstance(kwargs, dict) or kwargs.get("n_inputs") != len(inputs) or kwargs.get("n_outputs") != len(targets):
        raise LearnError(f"arch_kwargs do not match its {len(inputs)} inputs and {len(targets)} targets")
    scalers = payload["scalers"]
    for key, n in (
        ("x_mean", len(inputs)),
        ("x_scale", len(inputs)),
        ("y_mean", len(targets)),
        ("y_scale", len(targets)),
    ):
        values = np.asarray(scalers.get(key, []), dtype=np.float64)
        if values.shape != (n,) or not np.all(np.isfinite(values)):
            raise LearnError(f"scaler {key} has {values.size} values for {n} (or a NaN)")
        if key.endswith("scale") and np.any(values <= 0):
            raise LearnError(f"scaler {key} is not positive")
        if np.any(np.abs(values) > MAGNITUDE_LIMIT) or (key.endswith("scale") and np.any(values < 1e-12)):
            raise LearnError(f"scaler {key} is out of range (within +-{MAGNITUDE_LIMIT:g}, a scale at least 1e-12)")
    if len(payload["eval_scale"]) != len(targets):
        raise LearnError(f"eval_scale has {len(payload['eval_scale'])} values for {len(targets)} targets")
    names = payload.get("joint_names")
    if names is not None and (not isinstance(names, list) or not all(isinstance(n, str) for n in names)):
        raise LearnError("'joint_names' must be a list of names")
    weights = payload["state_dict"]
    if not isinstance(weights, dict) or not all(isinstance(w, torch.Tensor) for w in weights.values()):
        raise LearnError("'state_dict' must be a table of tensors")
    for key, w in weights.items():
        if w.is_floating_point() and not bool((w.abs() <= MAGNITUDE_LIMIT).all()):
            raise LearnError(f"weight {key!r} holds NaN, inf or values beyond +-{MAGNITUDE_LIMIT:g}")
    joints = trained_joints(payload)
    for name in (*inputs, *targets):
        if joints_of([name])[0] >= joints:
            raise LearnError(f"{name!r} is beyond its {joints} joints")


def _sha256(path: Path) -> str:
    """The model file's digest, with an adapted checkpoint's ``payload.json`` beside it in it (a payload
    adapted again is another model)."""
    import hashlib

    from racer5.learn.payloads import PAYLOAD_FILE

    h = hashlib.sha256(path.read_bytes())
    if (path.parent / PAYLOAD_FILE).is_file():
        h.update((path.parent / PAYLOAD_FILE).read_bytes())
    return h.hexdigest()[:16]


def feedforward_model(path: str | Path, n_joints: int = 6) -> tuple[str, Any]:
    """A checkpoint (a trained network's, or a physics model's from ``racer5 identify``) as the servo's
    feedforward: its label for the sweep config and the function.

    The label, ``checkpoint:PATH#sha256:HASH``, goes into ``controller.feedforward``: the log
    records which model drove the servo, and a resumed or repeated sweep checks the same file.
    """
    p = Path(path).resolve()
    if is_physics_checkpoint(p):  # racer5 identify's physics.json: a physics model, every joint's torque
        from racer5.learn.physics import load_physics

        model, payload = load_physics(p)
        if len(payload.get("joint_names") or []) != n_joints:
            raise LearnError(f"{path}: a physics model of another robot; a feedforward needs this {n_joints}-joint one")
        return f"checkpoint:{p}#sha256:{_sha256(p / PHYSICS_FILE if p.is_dir() else p)}", model.predict
    predictor = TorquePredictor.load(p)
    refuse_offline(predictor, path, "a feedforward")
    if predictor.n_joints != n_joints or predictor.target_names != [f"tau{j}" for j in range(1, n_joints + 1)]:
        raise LearnError(f"{path}: predicts {predictor.target_names} of a {predictor.n_joints}-joint robot; a "
                         f"feedforward needs every torque of this {n_joints}-joint one")  # fmt: skip
    file = p / "model.pt" if p.is_dir() else p
    function = predictor.predict if predictor.window == 1 else HeldStart(predictor)
    return f"checkpoint:{p}#sha256:{_sha256(file)}", function


class HeldStart:
    """A causal history model as a servo's feedforward: called on one reference at a time
    (``per_reference``), its window before the first sample filled with the start pose held at
    rest, as the servo holds it before every episode (racer5.sim.simulate.closed_loop)."""

    per_reference = True

    def __init__(self, predictor: TorquePredictor) -> None:
        self.predictor = predictor

    def __call__(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        pad = self.predictor.window - 1
        held = [np.repeat(q[:1], pad, axis=0), np.zeros((pad, q.shape[1])), np.zeros((pad, q.shape[1]))]
        state = [np.concatenate([h, a]) for h, a in zip(held, (q, qd, qdd), strict=True)]
        return self.predictor.predict(*state)[pad:]


def _starts_hdf5(file: Path) -> bool:
    """Whether ``file`` starts with HDF5's signature."""
    try:
        with open(file, "rb") as f:
            return f.read(len(HDF5_SIGNATURE)) == HDF5_SIGNATURE
    except OSError:
        return False


def refuse_offline(predictor: TorquePredictor, path: str | Path, use: str) -> None:
    """Refuse a model of a centred history window (``--history-window centred``) for a use on a
    running robot (``use``: a feedforward, a detector): it reads samples after the row."""
    if predictor.offline_only:
        raise LearnError(f"{path}: its history window is centred (it reads samples after the row): offline only, "
                         f"not {use}; train it with --history-window causal")  # fmt: skip


def feedforward_from_label(label: str, n_joints: int = 6) -> Any:
    """The torque function a config's ``controller.feedforward`` label names (hash checked)."""
    path, _, digest = label.removeprefix("checkpoint:").partition("#sha256:")
    again, function = feedforward_model(path, n_joints)
    if not again.endswith(f"#sha256:{digest}"):
        raise LearnError(f"controller.feedforward: {path} has changed since the sweep was configured (sha256)")
    return function
