"""``racer5 predict`` as a function: a model's torques on logs, with metrics where they have targets.

The model is named the way every command names one: a checkpoint directory (a trained network's
``model.pt``, or a physics model's ``physics.json`` as ``racer5 identify`` writes it), or a built-in
physics model of :mod:`racer5.learn.registry` (``nominal``, ``oracle``, ``rigid-body``, ``identified``,
``identified-ls``), built from the logs themselves (``identified`` is then fitted on them: an in-sample
score, said so in the result). An existing path wins over a built-in name.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from racer5 import jsonio
from racer5.learn.config import FeatureSpec
from racer5.learn.data import Dataset, load_dataset
from racer5.learn.errors import LearnError
from racer5.learn.metrics import dataset_metrics
from racer5.learn.registry import BY_NAME, is_builtin, is_physics_checkpoint


@dataclass
class Prediction:
    torque: np.ndarray  # (N, targets) N m, one row per input row
    data: Dataset  # the logs, as read (measured state and torque)
    metrics: dict[str, Any]  # against the logs' torques (and truth, where they have it)
    model: str  # what predicted: the checkpoint's architecture or the physics model's name
    warnings: list[str]
    std: np.ndarray | None = None  # (N, targets) N m, an ensemble's total predictive std (else None)


def predict_log(
    model: str | Path,
    data: str | Path | Sequence[str | Path],
    out: str | Path | None = None,
    *,
    force: bool = False,
    payload: Any = None,
) -> Prediction:
    """The torques of ``model`` on every row of the logs ``data``; written to ``out`` (HDF5:
    ``tau_pred``, ``time``, ``episode``, the metrics as an attribute; an ensemble's ``tau_pred_std``,
    with the coverage of its ``±2 sigma`` band in the metrics) where given. ``payload`` (a
    :class:`racer5.sim.payload.Payload`) tells the model a payload it was trained without: its exact
    rigid-body torque is added (:mod:`racer5.learn.payloads`); a pure network cannot be told."""
    paths = [str(data)] if isinstance(data, str | Path) else [str(p) for p in data]
    if out is not None:
        from racer5.acquisition.files import check_output

        inputs = [*paths] if is_builtin(model) else [*paths, model]
        check_output(Path(out), inputs, force=force, kind="predictions")
    if str(model) == "oracle-hidden" and is_builtin(model):
        prediction = _hidden_oracle(paths, load_dataset(paths, FeatureSpec()), payload)
    elif is_builtin(model):
        prediction = _physics(str(model), load_dataset(paths, FeatureSpec()), payload)
    elif is_physics_checkpoint(model):
        prediction = _physics_checkpoint(Path(model), load_dataset(paths, FeatureSpec()), payload)
    else:
        prediction = _checkpoint(Path(model), paths, payload)
    if out is not None:
        _write(Path(out), prediction, str(model))
    return prediction


def _told(model: Any, payload: Any) -> Any:
    """A physics model with a told payload added (none: the model itself)."""
    if payload is None:
        return model
    from racer5.learn.payloads import WithPayload

    return WithPayload(model, payload, model.mjcf)


def _checkpoint(path: Path, paths: list[str], payload: Any = None) -> Prediction:
    from racer5.learn.checkpoint import TorquePredictor

    if not path.exists():
        raise LearnError(f"model: {path}: no checkpoint (model.pt) there (no such file or directory), nor a "
                         f"built-in physics model ({', '.join(BY_NAME)})")  # fmt: skip
    predictor = TorquePredictor.load(path)
    if payload is not None:
        predictor.tell_payload(payload)
    # the logs' measured state and torque, through the one reader the learner uses
    features = replace(predictor.config.features, inputs="measured", targets="measured")
    data = load_dataset(paths, features)
    if data.target_names != predictor.target_names or data.input_names != predictor.input_names:
        raise LearnError(f"--data: its joints ({', '.join(data.joint_names)}) are not those the model was trained on")
    warnings = []
    trained_on = predictor.payload.get("joint_names")
    if trained_on and list(trained_on) != data.joint_names:
        warnings.append(f"the model was trained on joints {', '.join(trained_on)}, --data names them "
                        f"{', '.join(data.joint_names)}")  # fmt: skip
    s = data.joint_state()
    torque = predictor.predict(s[:, 0], s[:, 1], s[:, 2], data.episode)
    rows = data.full_rows()  # a history model: the rows with a full window (the others' torque is NaN)
    metrics = dataset_metrics(torque[rows], data, rows, np.array(predictor.payload["eval_scale"]))
    if data.window_full is not None:
        metrics["rows_skipped"] = len(data) - len(rows)
    std = None
    if predictor.payload.get("ensemble"):  # --ensemble N: the +-2 sigma band's coverage of the measured torque
        from racer5.learn.ensemble import band_coverage

        std = predictor.predict_std(s[:, 0], s[:, 1], s[:, 2], data.episode)
        coverage = band_coverage((data.y - torque)[rows], std[rows])
        metrics["coverage_2sigma"] = dict(zip(data.target_names, map(float, coverage), strict=True))
        metrics["coverage_2sigma_mean"] = float(np.mean(coverage))
    return Prediction(torque, data, metrics, predictor.arch, warnings, std)


def _physics(name: str, data: Dataset, payload: Any = None) -> Prediction:
    from dataclasses import replace as with_fields

    from racer5.learn.physics import physics_model, torque_on
    from racer5.sim.payload import without_payload

    if payload is not None and BY_NAME[name].fitted:
        raise LearnError(f"--payload-kg: {name} would be fitted on --data, payload and all; identify it on another log "
                         "(racer5 identify LOG --out DIR) and tell DIR the payload")  # fmt: skip
    model = physics_model(name, data)
    if payload is not None:  # built from the log's MJCF: the told payload replaces the log's own
        model = with_fields(model, mjcf=without_payload(model.mjcf))  # type: ignore[type-var]
    model = _told(model, payload)
    torque = torque_on(model, data)
    scale = np.std(data.y, axis=0)  # the standardised metrics: by these logs' own torque spread
    metrics = dataset_metrics(torque, data, np.arange(len(data)), np.where(scale > 0, scale, 1.0))
    warnings = [f"{name} was fitted on --data itself: an in-sample score"] if BY_NAME[name].fitted else []
    return Prediction(torque, data, metrics, name, warnings)


def _hidden_oracle(paths: list[str], data: Dataset, payload: Any = None) -> Prediction:
    """``oracle-hidden``: the exact law of elastic-drive logs from their hidden states
    (:func:`racer5.learn.physics.hidden_state_oracle`), labelled as using what no learner has."""
    from racer5.acquisition.log import read_log
    from racer5.config import ConfigError
    from racer5.learn.physics import hidden_state_oracle

    if payload is not None:
        raise LearnError("--payload-kg: oracle-hidden is the log's own law, payload and all")
    pieces = []
    for p in paths:
        log = read_log(p)
        if "truth/q_motor" not in log:
            raise LearnError(f"oracle-hidden: {p} has no elastic drive's hidden states (a sweep with --effects "
                             "realistic writes them; docs/drive.md)")  # fmt: skip
        try:
            pieces.append(hidden_state_oracle(log))
        except ConfigError as exc:
            raise LearnError(f"oracle-hidden: {p}: {exc}") from None
    torque = np.concatenate(pieces)[:, data.target_joints]
    scale = np.std(data.y, axis=0)
    metrics = dataset_metrics(torque, data, np.arange(len(data)), np.where(scale > 0, scale, 1.0))
    return Prediction(torque, data, metrics, "oracle-hidden",
                      ["oracle-hidden uses the log's hidden states (motor side, temperature): information no learner "
                       "has, a reference only"])  # fmt: skip


def _physics_checkpoint(path: Path, data: Dataset, payload: Any = None) -> Prediction:
    """A saved physics model (``racer5 identify``'s): fitted once, used on any log of its robot."""
    from racer5.learn.payloads import WithPayload
    from racer5.learn.physics import load_physics, torque_on

    model, saved = load_physics(path)
    warnings = []
    if payload is not None and isinstance(model, WithPayload):  # racer5 adapt's payload.json beside it
        warnings.append(f"{path} was adapted to a payload of {model.payload.mass_kg:.4g} kg; the payload "
                        f"told ({payload.mass_kg:g} kg) replaces it")  # fmt: skip
    model = _told(model, payload)
    names = saved.get("joint_names")
    if names is not None and len(names) != data.n_joints:
        raise LearnError(f"--data: its {data.n_joints} joints are not the model's {len(names)} "
                         f"({', '.join(map(str, names))})")  # fmt: skip
    if names is not None and list(names) != data.joint_names:
        warnings.append(f"the model was identified on joints {', '.join(names)}, --data names them "
                        f"{', '.join(data.joint_names)}")  # fmt: skip
    torque = torque_on(model, data)
    scale = np.std(data.y, axis=0)
    metrics = dataset_metrics(torque, data, np.arange(len(data)), np.where(scale > 0, scale, 1.0))
    return Prediction(torque, data, metrics, model.name, warnings)


def _write(out: Path, p: Prediction, model: str) -> None:
    from racer5.acquisition.files import write_hdf5

    def build(f: Any) -> None:
        ds = f.create_dataset("tau_pred", data=p.torque)
        ds.attrs["units"], ds.attrs["joint_names"] = "N m", [p.data.joint_names[j] for j in p.data.target_joints]
        if p.std is not None:  # an ensemble's total predictive std, beside its mean
            sd = f.create_dataset("tau_pred_std", data=p.std)
            sd.attrs["units"], sd.attrs["joint_names"] = "N m", ds.attrs["joint_names"]
        f.create_dataset("time", data=p.data.time).attrs["units"] = "s"
        f["episode"] = p.data.episode
        f.attrs["target_names"] = json.dumps(p.data.target_names)
        f.attrs["joint_names"] = json.dumps(p.data.joint_names)
        f.attrs["model"] = model
        f.attrs["metrics"] = jsonio.dumps(p.metrics)

    write_hdf5(out, build, 2 * p.torque.nbytes + 16 * len(p.torque) + (1 << 20))
