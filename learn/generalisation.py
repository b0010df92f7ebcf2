"""Do the models generalise? Every method scored on data it has not seen.

Methods (the same rows and metrics for all):

* networks: the paper's three architectures, with scaling;
* hybrid: the cascade NN on the residual of the identified model (``prior = identified``);
* physics: ``oracle`` (the test log's exact model, on measured inputs: the floor that noise and
  filter lag leave), ``nominal`` (the CAD-like rigid body), ``identified`` (least squares on the
  training rows). See :mod:`racer5.learn.physics`.

Tests:

* on other logs (``compare --test-data``; the demo makes an offset-grid sweep, an excitation
  sweep and a sweep with a payload no method is told about): models trained on the training
  split of the training log, scored on every row of the other log;
* ``unseen speeds`` and ``unseen configurations``: the training log split by speed level (the
  highest held out) or by shoulder/elbow start configuration; every method retrained without
  the held-out part.

Each score is the nMSE per joint against the truth, the measured torque and the delivered torque
(MSE divided by the variance of the true torque over the *training* rows, one scale for every
test: a test set on which a joint barely moves would otherwise divide by almost nothing), and
the ratio to the oracle's nMSE against the truth.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from racer5.learn.data import Dataset, load_dataset, read_logs, split
from racer5.learn.errors import LearnError
from racer5.learn.physics import (
    IdentifiedModel,
    TorqueModel,
    identify_rows,
    nominal_from_log,
    oracle_from_log,
    torque_on,
)
from racer5.learn.train import TrainConfig, TrainResult, predict_array, prior_torque, train

NETWORKS = {"single": "single", "multiple": "multiple", "cascade": "cascade"}
HYBRID = "cascade+identified"
HELD_OUT = {"unseen speeds": "speed", "unseen configurations": "configuration"}


def network_configs(base: TrainConfig) -> dict[str, TrainConfig]:
    """The learned methods of the generalisation table (scaled, the paper's hidden sizes)."""
    configs = {m: replace(base, arch=a, scaling=True, hidden=None, prior="none") for m, a in NETWORKS.items()}
    configs[HYBRID] = replace(base, arch="cascade", scaling=True, hidden=None, prior="identified")
    return configs


@dataclass
class Scored:
    """One method on one test."""

    test: str
    method: str
    metrics: dict[str, Any]
    n: int
    components: dict[str, float] | None = None  # part -> nMSE against truth/tau_PART (physics models)


PARTS = ("inertial", "coriolis", "gravity", "friction")


def true_parts(data: Dataset, rows: np.ndarray) -> dict[str, np.ndarray] | None:
    """The logs' exact decomposition (truth/tau_PART) on ``rows``, target columns; None without truth."""
    try:
        logs = read_logs(data.sources, channels=[f"truth/tau_{p}" for p in PARTS])
    except LearnError:
        return None
    if not all(f"truth/tau_{p}" in log for log in logs for p in PARTS):
        return None
    return {p: np.concatenate([log[f"truth/tau_{p}"] for log in logs])[rows][:, data.target_joints] for p in PARTS}


def component_nmse(
    model: TorqueModel, data: Dataset, rows: np.ndarray, truth: dict[str, np.ndarray], variance: np.ndarray
) -> dict[str, float]:
    """Mean over joints of each recovered part's MSE against the true part, over the variance of
    the whole true torque (the tables' scale: the share of the torque a model puts in the wrong part)."""
    s = data.state[rows]
    parts = model.parts(s[:, 0], s[:, 1], s[:, 2])
    return {
        p: float(np.mean(((parts[p][:, data.target_joints] - truth[p]) ** 2).mean(axis=0) / variance)) for p in PARTS
    }


def predict_result(result: TrainResult, data: Dataset) -> np.ndarray:
    """A trained model's torques (prior included) on every row of another dataset."""
    pred = predict_array(result.model, result.scalers, data.x)
    offset = prior_torque(result.prior, data)
    return pred if offset is None else pred + offset


def nmse(pred: np.ndarray, data: Dataset, rows: np.ndarray, variance: np.ndarray) -> dict[str, Any]:
    """nMSE per target against each reference the data has, over a fixed ``variance``."""
    names = data.target_names
    refs = {"nmse": data.y, "nmse_truth": data.y_truth, "nmse_delivered": data.y_delivered}
    return {
        key: dict(zip(names, map(float, ((pred - ref[rows]) ** 2).mean(axis=0) / variance), strict=True))
        for key, ref in refs.items()
        if ref is not None
    }


def score_all(
    test: str,
    data: Dataset,
    rows: np.ndarray,
    learned: dict[str, TrainResult],
    physics: dict[str, TorqueModel],
    variance: np.ndarray,
    same_data: bool,
) -> list[Scored]:
    """Every method on ``rows`` of ``data`` (the oracle is the test log's own exact model)."""
    out = []
    for method, result in learned.items():
        pred = result.predict(rows) if same_data else predict_result(result, data)[rows]
        out.append(Scored(test, method, nmse(pred, data, rows, variance), len(rows)))
    models = {"oracle": oracle_from_log(data.attrs), **physics} if "mjcf" in data.attrs else dict(physics)
    truth = true_parts(data, rows)
    for method, model in models.items():
        parts = component_nmse(model, data, rows, truth, variance) if truth is not None else None
        out.append(Scored(test, method, nmse(torque_on(model, data, rows), data, rows, variance), len(rows), parts))
    return out


def training_variance(data: Dataset, rows: np.ndarray) -> np.ndarray:
    """The variance of the true (else measured) torque over the training rows: the nMSE's scale."""
    ref = data.y_truth if data.y_truth is not None else data.y
    var = ref[rows].var(axis=0)
    return np.where(var > 0, var, 1.0)


def run_generalisation(
    train_data: Dataset,
    base_results: dict[str, TrainResult],
    test_logs: Mapping[str, Sequence[str]],
    base: TrainConfig,
    log: Callable[[str], None] = print,
    held_out: Sequence[str] = tuple(HELD_OUT),
) -> tuple[list[Scored], IdentifiedModel]:
    """Score every method on every test. ``base_results`` are the learned methods trained on
    ``base``'s split of ``train_data`` (compare's own runs); returns the scores and the model
    identified on that split's training rows."""
    reference = next(iter(base_results.values()))
    rows_train = reference.split.train
    variance = training_variance(train_data, rows_train)
    identified = identify_rows(train_data, rows_train)
    physics: dict[str, TorqueModel] = {"nominal": nominal_from_log(train_data.attrs), "identified": identified}
    scores: list[Scored] = []
    for name, paths in test_logs.items():
        other = load_dataset(list(paths), base.features)
        if other.target_names != train_data.target_names or other.input_names != train_data.input_names:
            raise LearnError(f"test data {name}: its joints differ from the training data's")
        scores += score_all(name, other, np.arange(len(other)), base_results, physics, variance, False)
        log(_summary(name, scores))
    for name in held_out:
        try:
            parts = split(train_data, HELD_OUT[name], base.test_fraction, base.val_fraction, base.seed)
        except LearnError as exc:
            log(f"{name}: skipped ({exc})")
            continue
        learned = {
            m: train(train_data, replace(c, split=HELD_OUT[name]), parts) for m, c in network_configs(base).items()
        }
        split_physics = {"nominal": physics["nominal"], "identified": identify_rows(train_data, parts.train)}
        scores += score_all(name, train_data, parts.test, learned, split_physics, variance, True)
        log(_summary(name, scores))
    return scores, identified


def _summary(test: str, scores: list[Scored]) -> str:
    mine = [s for s in scores if s.test == test and "nmse_truth" in s.metrics]
    if not mine:
        return f"{test}: scored (no truth in the test data)"
    best = min(mine, key=lambda s: float(np.mean(list(s.metrics["nmse_truth"].values()))))
    mean = float(np.mean(list(best.metrics["nmse_truth"].values())))
    return f"{test:24s} best {best.method} (mean nMSE vs truth {mean:.4g} over joints, {best.n} samples)"


def rows_for_table(scores: list[Scored], targets: Sequence[str]) -> list[dict[str, Any]]:
    """Flat rows (CSV/JSON): nMSE per joint against truth, measured and delivered, and / oracle."""
    oracle = {s.test: s.metrics.get("nmse_truth") for s in scores if s.method == "oracle"}
    out = []
    for s in scores:
        row: dict[str, Any] = {"test": s.test, "method": s.method, "samples": s.n}
        for t in targets:
            truth = s.metrics.get("nmse_truth", {}).get(t, math.nan)
            row[f"nmse_truth_{t}"] = truth
            row[f"nmse_measured_{t}"] = s.metrics.get("nmse", {}).get(t, math.nan)
            row[f"nmse_delivered_{t}"] = s.metrics.get("nmse_delivered", {}).get(t, math.nan)
            ref = (oracle.get(s.test) or {}).get(t, math.nan)
            row[f"over_oracle_{t}"] = truth / ref if ref and ref > 0 else math.nan
        for p in PARTS:
            row[f"component_nmse_{p}"] = (s.components or {}).get(p, math.nan)
        out.append(row)
    return out


def markdown(rows: list[dict[str, Any]], targets: Sequence[str]) -> str:
    """One table per test: nMSE vs truth per joint, each method's ratio to the oracle in the last column."""
    lines = ["## Generalisation: every method on data it has not seen", ""]
    for test in dict.fromkeys(r["test"] for r in rows):
        mine = [r for r in rows if r["test"] == test]
        lines += [f"### {test} ({mine[0]['samples']} test samples)", "",
                  "| method | " + " | ".join(targets) + " | mean | mean / oracle |",
                  "|---|" + "---|" * (len(targets) + 2)]  # fmt: skip
        for r in mine:
            vals = [r[f"nmse_truth_{t}"] for t in targets]
            ratios = [r[f"over_oracle_{t}"] for t in targets]
            lines.append(
                f"| {r['method']} | " + " | ".join(_fmt(v) for v in vals) + f" | {_fmt(float(np.nanmean(vals)))} "
                f"| {_fmt(float(np.nanmean(ratios)))} |"
            )
        lines.append("")
    lines += ["### Which part of the physics each model recovers", "",
              "MSE of each recovered part against the truth's own (`truth/tau_PART`), over the variance of "
              "the whole true torque on the training rows, mean over joints: how much of the torque a model "
              "puts in the wrong part. Only the physics models split their torque (a hybrid's prior is the "
              "identified model; its network's residual is not attributed). A model can predict the total "
              "well and split it wrongly: least squares fits what the data excites, not the physics.", "",
              "| test | method | " + " | ".join(PARTS) + " |", "|---|---|" + "---|" * len(PARTS)]  # fmt: skip
    for r in rows:
        if all(math.isfinite(r[f"component_nmse_{p}"]) for p in PARTS):
            cells = " | ".join(_fmt(r[f"component_nmse_{p}"]) for p in PARTS)
            lines.append(f"| {r['test']} | {r['method']} | {cells} |")
    lines.append("")
    lines.append(
        "nMSE against the noise-free `truth/tau`: MSE over the variance of the true torque on the training rows "
        "(one scale for every test; predicting the training mean scores about 1 where the test resembles training). "
        "`results_generalisation.csv` also has it against the measured and the delivered torque. "
        "The oracle is the test log's exact model on measured inputs; a method below 1 in the last "
        "column beats it (it denoises what the exact model cannot). No method is told a payload."
    )
    return "\n".join(lines) + "\n"


def _fmt(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{v:.3g}"


def figure(rows: list[dict[str, Any]], targets: Sequence[str], path: Any) -> None:
    """nMSE vs truth per joint and method, one panel per test (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tests = list(dict.fromkeys(r["test"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, len(tests), figsize=(4.2 * len(tests), 3.6), squeeze=False, sharey=True)
    width = 0.8 / len(methods)
    for ax, test in zip(axes[0], tests, strict=True):
        for k, m in enumerate(methods):
            r = next((r for r in rows if r["test"] == test and r["method"] == m), None)
            if r is None:
                continue
            vals = [max(r[f"nmse_truth_{t}"], 1e-6) for t in targets]
            ax.bar(np.arange(len(targets)) + k * width, vals, width, label=m)
        ax.set_yscale("log")
        ax.set_xticks(np.arange(len(targets)) + 0.4 - width / 2, targets)
        ax.set_title(test, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("nMSE vs truth")
    axes[0][-1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def headline(rows: list[dict[str, Any]], targets: Sequence[str]) -> str:
    """One paragraph from measured numbers: per test, the best method, the best pure network, the oracle."""

    def mean(r: dict[str, Any]) -> float:
        return float(np.nanmean([r[f"nmse_truth_{t}"] for t in targets]))

    parts = []
    for test in dict.fromkeys(r["test"] for r in rows):
        mine = [r for r in rows if r["test"] == test and math.isfinite(mean(r))]
        if not mine:
            continue
        best = min(mine, key=mean)
        nets = [r for r in mine if r["method"] in NETWORKS]
        net = min(nets, key=mean) if nets else None
        oracle = next((r for r in mine if r["method"] == "oracle"), None)
        text = f"*{test}*: best {best['method']} ({mean(best):.3g})"
        if net is not None and net is not best:
            text += f", best pure network {net['method']} ({mean(net):.3g}, {mean(net) / mean(best):.1f}x)"
        if oracle is not None:
            text += f", oracle {mean(oracle):.3g}"
        parts.append(text)
    if not parts:
        return ""
    text = "On data the models never saw (mean nMSE vs truth over the joints): " + "; ".join(parts) + ". "
    lost: list[str] = []
    for test in dict.fromkeys(r["test"] for r in rows):
        means = {r["method"]: mean(r) for r in rows if r["test"] == test}
        scores = [v for m, v in means.items() if m in NETWORKS and math.isfinite(v)]
        if HYBRID in means and scores and means[HYBRID] > min(scores):
            lost.append(test)
    if any(r["method"] == HYBRID for r in rows):
        text += (
            f"The hybrid ({HYBRID}) is worse than the best pure network on: {', '.join(lost)}; there the "
            "identified model it rests on extrapolates worse than a network does (compare its own row). "
            if lost
            else f"The hybrid ({HYBRID}) is at least as good as every pure network on every test. "
        )
    return text + "Per joint, per method and against the measured and delivered torque: the tables below."
