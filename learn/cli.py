"""Subcommands of ``racer5`` that train, predict and compare (registered by racer5.cli)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from learn.errors import LearnError


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train one architecture on logs and save a checkpoint")
    _train_options(p)
    p.add_argument("--arch", default="single", help="single, multiple or cascade (default single)")
    p.add_argument("--out", type=Path, help="checkpoint directory (default runs/ARCH)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the metrics")
    p.set_defaults(run=cmd_train)

    p = sub.add_parser("predict", help="torques for a log from a checkpoint, with metrics if it has targets")
    p.add_argument("--model", required=True, type=Path, help="checkpoint directory")
    p.add_argument("--data", required=True, nargs="+", help="log file(s) or shard directory")
    p.add_argument("--out", type=Path, help="write predictions (HDF5: tau_pred, time, episode)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(run=cmd_predict)

    p = sub.add_parser("compare", help="the paper's experiments: tables (Markdown, CSV) and figures")
    _train_options(p)
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.set_defaults(run=cmd_compare)

    p = sub.add_parser("demo", help="the main job: a demo sweep, compare, and report.md")
    p.add_argument("--out", type=Path, default=Path("racer5-demo"), help="output directory (default racer5-demo)")
    p.add_argument("--preset", default="demo", choices=["smoke", "demo", "paper"])
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--force", action="store_true", help="overwrite an earlier demo in --out")
    p.set_defaults(run=cmd_demo)


def _train_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, nargs="+", help="log file(s) or shard directory")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--no-scaling", action="store_true", help="train on unstandardised data")
    p.add_argument("--split", default="sample", help="sample (the paper's shuffled 70:30) or episode")
    p.add_argument("--test-fraction", type=float, default=0.3)
    p.add_argument("--val-fraction", type=float, default=0.1, help="of the training part, for early stopping")
    p.add_argument("--hidden", nargs="+", help="layer sizes per network, e.g. 30, or 5 15 30, or 64,64")
    p.add_argument("--activation", default="leaky_relu")
    p.add_argument("--dropout", type=float, default=0.0)
    p.add_argument("--optimizer", default="adam", help="adam, sgd or rmsprop")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--patience", type=int, default=0, help="early stopping on validation loss; 0 = off")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--drop-joint", type=int, action="append", default=[], help="remove a joint's inputs and torque")
    p.add_argument("--inputs", default="measured", help="measured (default) or truth")
    p.add_argument("--targets", default="measured", help="measured (default) or truth")


def train_config(args: argparse.Namespace, arch: str = "single") -> Any:
    from learn.data import FeatureSpec
    from learn.train import TrainConfig

    hidden = None
    if args.hidden:
        try:
            hidden = tuple(tuple(int(v) for v in h.split(",")) for h in args.hidden)
        except ValueError:
            raise LearnError(f"--hidden: {' '.join(args.hidden)!r} must be integers, e.g. 30 or 5 15 30") from None
    features = FeatureSpec(drop_joints=tuple(args.drop_joint), inputs=args.inputs, targets=args.targets)
    return TrainConfig(
        arch=arch,
        hidden=hidden,
        activation=args.activation,
        dropout=args.dropout,
        optimizer=args.optimizer,
        lr=args.lr,
        epochs=args.epochs,
        batch_size=args.batch_size,
        scaling=not args.no_scaling,
        split=args.split,
        test_fraction=args.test_fraction,
        val_fraction=args.val_fraction,
        patience=args.patience,
        seed=args.seed,
        features=features,
    )


def _quiet_torch() -> None:
    import torch

    torch.set_num_threads(1)  # tiny networks: threads cost more than they give


def cmd_train(args: argparse.Namespace) -> int:
    from learn.checkpoint import save_checkpoint
    from learn.data import load_dataset
    from learn.train import train

    _quiet_torch()
    config = train_config(args, args.arch)
    data = load_dataset(args.data, config.features)
    out = args.out or Path("runs") / config.arch

    def progress(epoch: int, h: dict[str, float]) -> None:
        if not args.json:
            print(f"epoch {epoch + 1:3d}/{config.epochs}: train {h['train_loss']:.4g}, "
                  f"val {h.get('val_loss', float('nan')):.4g}, test {h['test_loss']:.4g}", file=sys.stderr)  # fmt: skip

    result = train(data, config, on_epoch=progress)
    save_checkpoint(result, out)
    m = result.metrics
    if args.json:
        print(json.dumps({"arch": config.arch, "checkpoint": str(out), **m}))
    else:
        print(summary_lines(config.arch, m, out))
    return 0 if m["finite"] else 1


def summary_lines(arch: str, m: dict[str, Any], out: Path) -> str:
    lines = [
        f"{arch}: average test MSE {m['average_test_mse']:.4g}, final test MSE {m['test_mse']:.4g} "
        f"(standardised units), {m['epochs_run']} epochs in {m['train_seconds']:.1f} s; saved {out}",
        "  RMSE vs measured [N m]: " + ", ".join(f"{k} {v:.3g}" for k, v in m["rmse_nm"].items()),
    ]
    if "rmse_truth_nm" in m:
        lines.append("  RMSE vs truth    [N m]: " + ", ".join(f"{k} {v:.3g}" for k, v in m["rmse_truth_nm"].items()))
        lines.append("  nMSE vs truth         : " + ", ".join(f"{k} {v:.3g}" for k, v in m["nmse_truth"].items()))
    return "\n".join(lines)


def cmd_predict(args: argparse.Namespace) -> int:
    import h5py

    from acquisition.log import LogError, read_log
    from learn.checkpoint import TorquePredictor
    from learn.train import error_metrics

    _quiet_torch()
    predictor = TorquePredictor.load(args.model)
    logs = []
    for p in args.data:
        try:
            logs.append(read_log(p))
        except LogError as exc:
            raise LearnError(str(exc)) from None
    cat = lambda k: np.concatenate([log[k] for log in logs])  # noqa: E731
    pred = predictor.predict(cat("q"), cat("qd"), cat("qdd"))
    joints = [int(n[-1]) - 1 for n in predictor.target_names]
    has_truth = all("truth/tau" in log and "truth/qd" in log for log in logs)
    y = cat("tau")[:, joints]
    y_truth = cat("truth/tau")[:, joints] if has_truth else None
    speed = np.abs(cat("truth/qd" if has_truth else "qd")).max(axis=1)
    scale = np.array(predictor.payload["eval_scale"])
    metrics = error_metrics(pred, y, y_truth, scale, speed, predictor.target_names)
    if args.out:
        tmp = args.out.with_name(f"{args.out.name}.tmp-{os.getpid()}")
        try:
            with h5py.File(tmp, "w") as f:
                f["tau_pred"] = pred
                f["time"] = cat("time")
                f["episode"] = cat("episode")
                f.attrs["target_names"] = json.dumps(predictor.target_names)
                f.attrs["model"] = str(args.model)
                f.attrs["metrics"] = json.dumps(metrics)
            os.replace(tmp, args.out)
        finally:
            tmp.unlink(missing_ok=True)
    if args.json:
        print(json.dumps({"samples": len(pred), "out": str(args.out) if args.out else None, **metrics}))
    else:
        m = {**metrics, "average_test_mse": metrics["test_mse"], "epochs_run": 0, "train_seconds": 0.0}
        print(f"{len(pred)} samples" + (f", wrote {args.out}" if args.out else ""))
        print("\n".join(summary_lines(predictor.arch, m, args.model).splitlines()[1:]))
        truth = f", vs truth {metrics['test_mse_truth']:.4g}" if "test_mse_truth" in metrics else ""
        print(f"  MSE (standardised): {metrics['test_mse']:.4g}{truth}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from learn.compare import run_compare

    _quiet_torch()
    run_compare(args.data, args.out, train_config(args))
    print(f"wrote {args.out}/results.md, results.csv and figures")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from learn.report import run_demo

    _quiet_torch()
    report = run_demo(
        args.out,
        preset=args.preset,
        workers=args.workers,
        epochs=args.epochs,
        seed=args.seed,
        force=args.force,
    )
    print(f"wrote {report}")
    return 0
