"""``racer5 compare``: the paper's experiments in one go, as tables and figures.

Runs, on one log and one split:

* the three architectures with and without standardisation (the paper's Table 2);
* the single NN without joint 6 (its inputs and its torque; the paper's extra experiment).

Writes ``results.csv``, ``results.md`` and PNG figures: actual versus predicted torque per
joint (the paper's figure), train/test MSE per epoch, and error versus speed.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from racer5.learn.baselines import physics_baselines
from racer5.learn.checkpoint import save_checkpoint
from racer5.learn.data import FeatureSpec, load_dataset, read_logs
from racer5.learn.generalisation import HELD_OUT, HYBRID, NETWORKS, figure, rows_for_table, run_generalisation
from racer5.learn.generalisation import markdown as gen_markdown
from racer5.learn.physics import friction_report
from racer5.learn.train import SPEED_BINS, TrainConfig, TrainResult, predict_array, train


@dataclass(frozen=True)
class Experiment:
    name: str
    config: TrainConfig


def experiments(base: TrainConfig) -> list[Experiment]:
    out = []
    for arch in ("single", "multiple", "cascade"):
        for scaling in (False, True):
            label = f"{arch}-{'scaled' if scaling else 'raw'}"
            out.append(Experiment(label, replace(base, arch=arch, scaling=scaling, hidden=None)))
    no6 = replace(base.features, drop_joints=(*base.features.drop_joints, 6))
    out.append(
        Experiment("single-scaled-no-joint6", replace(base, arch="single", scaling=True, hidden=None, features=no6))
    )
    # Not in the paper: a hybrid, the cascade on the residual of the identified physics model.
    out.append(
        Experiment(
            "cascade-scaled-identified", replace(base, arch="cascade", scaling=True, hidden=None, prior="identified")
        )
    )
    # Not in the paper: whole episodes held out, so no test sample has a neighbour in training.
    other = "episode" if base.split == "sample" else "sample"
    out.append(
        Experiment(
            f"cascade-scaled-{other}-split", replace(base, arch="cascade", scaling=True, hidden=None, split=other)
        )
    )
    return out


def run_compare(
    data_paths: list[str],
    out: str | Path,
    base: TrainConfig | None = None,
    log: Callable[[str], None] = print,
    tuning: dict[str, Any] | None = None,
    test_data: Mapping[str, Sequence[str]] | None = None,
    held_out: Sequence[str] = tuple(HELD_OUT),
) -> list[dict[str, Any]]:
    """Train every experiment, save checkpoints under ``out/models``, write tables and figures.

    With ``tuning`` (architecture -> TuneConfig), also run Optuna per architecture and add the
    paper's Tables 3 (best hyperparameters) and 4 (test loss with them, beside the defaults).
    ``test_data`` (name -> logs) and ``held_out`` (names of :data:`HELD_OUT` splits) are the
    generalisation tests (:mod:`racer5.learn.generalisation`), written to
    ``results_generalisation.{csv,json}``, a section of ``results.md`` and ``generalisation.png``.
    """
    base = base or TrainConfig()
    out = Path(out)
    for paths in (test_data or {}).values():  # refuse a bad test log before minutes of training
        read_logs(list(paths), channels=["q"])
    (out / "models").mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    results: dict[str, TrainResult] = {}
    datasets: dict[FeatureSpec, Any] = {}
    for exp in experiments(base):
        if exp.config.features not in datasets:
            datasets[exp.config.features] = load_dataset(data_paths, exp.config.features)
        data = datasets[exp.config.features]
        res = train(data, exp.config)
        save_checkpoint(res, out / "models" / exp.name)
        results[exp.name] = res
        rows.append(_row(exp, res))
        m = res.metrics
        log(
            f"{exp.name:30s} average test MSE {m['average_test_mse']:.4g}, final {m['test_mse']:.4g}"
            + (f", vs truth {m['test_mse_truth']:.4g}" if "test_mse_truth" in m else "")
            + f" ({m['train_seconds']:.1f} s)"
        )
    reference = results.get("single-scaled") or next(iter(results.values()))
    baselines = physics_baselines(reference.data, reference.split.train, reference.split.test, reference.eval_scale)
    for name, m in baselines.items():
        rows.append(_baseline_row(name, m, reference))
        log(
            f"{name:30s} final {m['test_mse']:.4g}"
            + (f", vs truth {m['test_mse_truth']:.4g}" if "test_mse_truth" in m else "")
        )
    _write_csv(rows, out / "results.csv")
    markdown = results_markdown(rows, base)
    if test_data or held_out:
        markdown += _generalisation(results, base, out, test_data or {}, held_out, log)
    if tuning:
        markdown += tuning_markdown(data_paths, out, tuning, rows, log)
    (out / "results.md").write_text(markdown)
    (out / "results.json").write_text(json.dumps(rows, indent=2))
    figures(results, out)
    return rows


def _generalisation(
    results: dict[str, TrainResult],
    base: TrainConfig,
    out: Path,
    test_data: Mapping[str, Sequence[str]],
    held_out: Sequence[str],
    log: Callable[[str], None],
) -> str:
    """The generalisation tests on compare's own models; returns the Markdown section."""
    learned = {m: results[f"{m}-scaled"] for m in NETWORKS if f"{m}-scaled" in results}
    if "cascade-scaled-identified" in results:
        learned[HYBRID] = results["cascade-scaled-identified"]
    if not learned:
        return ""
    data = next(iter(learned.values())).data
    scores, identified = run_generalisation(data, learned, test_data, base, log, held_out)
    targets = data.target_names
    table = rows_for_table(scores, targets)
    _write_csv(table, out / "results_generalisation.csv")
    (out / "results_generalisation.json").write_text(json.dumps(table, indent=2))
    figure(table, targets, out / "generalisation.png")
    text = "\n" + gen_markdown(table, targets) + "\n![Generalisation](generalisation.png)\n"
    if "config" in data.attrs:
        report = friction_report(identified, json.loads(data.attrs["config"]).get("effects", {}))
        (out / "identified_friction.json").write_text(json.dumps(report, indent=2))
        text += "\n" + friction_markdown(report)
    return text


def friction_markdown(report: dict[str, Any]) -> str:
    """The identified friction beside the true parameters of the log."""
    ident, true = report["identified"], report["true"]
    joints = range(len(ident["viscous"]))
    lines = ["### Identified friction against the truth", "",
             "| joint | viscous: identified / true (N m s/rad) | Coulomb +: identified / true / true + deadzone (N m) "
             "| Coulomb -: identified / true / true + deadzone |", "|---|---|---|---|"]  # fmt: skip
    for j in joints:
        lines.append(
            f"| {j + 1} | {ident['viscous'][j]:.3g} / {true['viscous'][j]:.3g} "
            f"| {ident['coulomb_positive'][j]:.3g} / {true['coulomb_positive'][j]:.3g} / "
            f"{true['coulomb_plus_deadzone_positive'][j]:.3g} "
            f"| {ident['coulomb_negative'][j]:.3g} / {true['coulomb_negative'][j]:.3g} / "
            f"{true['coulomb_plus_deadzone_negative'][j]:.3g} |"
        )
    lines += ["", "Least squares on the training rows (`racer5.learn.physics`). While a joint moves one way a "
              "sign(qd) term also describes the deadzone's lift, so the identified Coulomb level lies between "
              "the true Coulomb level and that plus the deadzone threshold; the Stribeck rise at low speed "
              "is not in the regressor.", ""]  # fmt: skip
    return "\n".join(lines)


def _row(exp: Experiment, res: TrainResult) -> dict[str, Any]:
    m = res.metrics
    row = _metrics_row(exp.name, exp.config.arch, exp.config.scaling, exp.config.split, res, m)
    row["inputs"], row["parameters"] = len(res.data.input_names), m["n_parameters"]
    row["average_test_mse"], row["train_seconds"] = m["average_test_mse"], m["train_seconds"]
    return row


def _baseline_row(name: str, m: dict[str, Any], like: TrainResult) -> dict[str, Any]:
    """A physics baseline, in the row format of the experiments it is compared with."""
    return _metrics_row(name, "physics", False, like.config.split, like, m)


def _metrics_row(
    name: str, arch: str, scaling: bool, split: str, like: TrainResult, m: dict[str, Any]
) -> dict[str, Any]:
    row: dict[str, Any] = {
        "experiment": name,
        "arch": arch,
        "scaling": scaling,
        "split": split,
        "inputs": 18,
        "outputs": len(like.data.target_names),
        "parameters": 0,
        "average_test_mse": math.nan,
        "final_test_mse": m["test_mse"],
        "final_test_mse_truth": m.get("test_mse_truth", math.nan),
        "train_seconds": 0.0,
    }
    for t in like.data.target_names:
        row[f"rmse_nm_{t}"] = m["rmse_nm"][t]
        if "rmse_truth_nm" in m:
            row[f"rmse_truth_nm_{t}"] = m["rmse_truth_nm"][t]
            row[f"nmse_truth_{t}"] = m["nmse_truth"][t]
    return row


def _write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def results_markdown(rows: list[dict[str, Any]], base: TrainConfig) -> str:
    lines = [
        f"| experiment | scaling | inputs | split | average test MSE ({base.epochs} epochs) "
        "| final test MSE | final MSE vs truth |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["arch"] == "physics":
            continue
        lines.append(
            f"| {r['experiment']} | {'with' if r['scaling'] else 'without'} | {r['inputs']} | {r['split']} | "
            f"{r['average_test_mse']:.4g} | {r['final_test_mse']:.4g} | {r['final_test_mse_truth']:.4g} |"
        )
    physics = [r for r in rows if r["arch"] == "physics"]
    if physics:
        lines += ["", "Physics baselines on the same test rows (no learning; `learn/baselines.py`):", "",
                  "| model | final test MSE | final MSE vs truth |", "|---|---|---|"]  # fmt: skip
        lines += [
            f"| {r['experiment']} | {r['final_test_mse']:.4g} | {r['final_test_mse_truth']:.4g} |" for r in physics
        ]
    joints = [f"tau{j}" for j in range(1, 7)]
    lines += ["", "RMSE against the noise-free truth, N m:", "", "| experiment | " + " | ".join(joints) + " |",
              "|---|" + "---|" * len(joints)]  # fmt: skip
    for r in rows:
        cells = [f"{r[f'rmse_truth_nm_{j}']:.3g}" if f"rmse_truth_nm_{j}" in r else "-" for j in joints]
        lines.append(f"| {r['experiment']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"MSE in standardised torque units (each joint divided by its training std), as the paper; the "
        "episode split holds out whole episodes (a generalisation test the paper's shuffled split is not); "
        f"split {base.split} {1 - base.test_fraction:.0%}:{base.test_fraction:.0%}, {base.epochs} epochs, "
        f"{base.optimizer}, lr {base.lr:g}, batch {base.batch_size}, seed {base.seed}.",
    ]
    return "\n".join(lines) + "\n"


def tuning_markdown(
    data_paths: list[str], out: Path, tuning: dict[str, Any], rows: list[dict[str, Any]], log: Callable[[str], None]
) -> str:
    from racer5.learn.tune import plots, run_tune

    lines = ["", "### Optimised hyperparameters (the paper's Table 3)", "",
             "| architecture | hidden nodes | optimizer | learning rate | trials (complete/pruned/failed) |",
             "|---|---|---|---|---|"]  # fmt: skip
    table4 = ["", "### Test loss with optimised hyperparameters (the paper's Table 4)", "",
              "| architecture | final test MSE, defaults | final test MSE, tuned | vs truth, tuned |",
              "|---|---|---|---|"]  # fmt: skip
    defaults = {r["arch"]: r["final_test_mse"] for r in rows if r["experiment"].endswith("-scaled")}
    for arch, config in tuning.items():
        result = run_tune(data_paths, out / "tuning" / arch, config)
        plots(result.study, out / "tuning" / arch)
        p = result.best_params
        hidden = ", ".join(str(p[k]) for k in sorted(p) if k.startswith("hidden_"))
        c = result.counts
        lines.append(
            f"| {arch} | {hidden} | {p['optimizer']} | {p['lr']:.6g} | {c['complete']}/{c['pruned']}/{c['fail']} |"
        )
        truth = result.metrics.get("test_mse_truth", math.nan)
        table4.append(
            f"| {arch} | {defaults.get(arch, math.nan):.4g} | {result.metrics['test_mse']:.4g} | {truth:.4g} |"
        )
        log(f"{arch + ' tuned':24s} best validation {result.best_value:.4g}, test {result.metrics['test_mse']:.4g}")
    note = ["", "Selected on the validation loss; the test loss is scored once, on the winner. Optuna's plots: "
            "`tuning/ARCH/optimization_history.png`, `tuning/ARCH/param_importances.png`.", ""]  # fmt: skip
    return "\n".join(lines + table4 + note)


def figures(results: dict[str, TrainResult], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    # 1. actual versus predicted torque per joint, single NN with scaling (the paper's figure)
    res = results.get("single-scaled") or next(iter(results.values()))
    data = res.data
    test = np.sort(res.split.test)
    window = test[: min(len(test), 4000)]
    pred = predict_array(res.model, res.scalers, data.x[window])
    fig, axes = plt.subplots(len(data.target_names), 1, figsize=(11, 2.0 * len(data.target_names)), sharex=True)
    for i, (ax, name) in enumerate(zip(np.atleast_1d(axes), data.target_names, strict=True)):
        ax.plot(data.y[window, i], lw=0.8, label="measured", color="0.6")
        if data.y_truth is not None:
            ax.plot(data.y_truth[window, i], lw=0.8, label="truth", color="k")
        ax.plot(pred[:, i], lw=0.8, label="predicted", color="C3")
        ax.set_ylabel(f"{name} [N m]")
    np.atleast_1d(axes)[0].legend(loc="upper right", ncol=3, fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("test sample (in time order)")
    fig.suptitle("Actual and predicted torques, single NN with scaling")
    fig.tight_layout()
    paths.append(_save(fig, out / "actual_vs_predicted.png"))

    # 2. train and test MSE per epoch
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, (name, r) in enumerate(results.items()):
        ep = np.arange(1, len(r.history["train_loss"]) + 1)
        ax.plot(ep, r.history["train_loss"], "--", color=f"C{i}", lw=1)
        ax.plot(ep, r.history["test_loss"], "-", color=f"C{i}", lw=1.5, label=name)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (standardised)")
    ax.set_title("Train (dashed) and test (solid) MSE per epoch")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(_save(fig, out / "mse_per_epoch.png"))

    # 3. error versus speed, against the truth
    if all("by_speed" in r.metrics for r in results.values()):
        fig, ax = plt.subplots(figsize=(7, 4))
        labels = [b[0] for b in SPEED_BINS]
        width = 0.8 / len(results)
        for i, (name, r) in enumerate(results.items()):
            vals = [np.nanmean(list(r.metrics["by_speed"][b]["rmse_truth_nm"].values())) for b in labels]
            ax.bar(np.arange(len(labels)) + i * width, vals, width, label=name, color=f"C{i}")
        ax.set_xticks(
            np.arange(len(labels)) + 0.4 - width / 2, [f"{b[0]}\n{b[1]:g}-{b[2]:g} rad/s" for b in SPEED_BINS]
        )
        ax.set_ylabel("RMSE vs truth, mean over joints [N m]")
        ax.set_title("Where the error lives: by speed (max |qd| over joints)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(_save(fig, out / "error_vs_speed.png"))
    return paths


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
