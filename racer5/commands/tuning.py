"""``racer5 tune``: an Optuna search over an architecture's hyperparameters."""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import Any

from racer5.commands.common import command, emit, options, out_option, quiet_torch, say
from racer5.commands.learning import train_options, train_overrides
from racer5.learn.config import (
    ARCHITECTURES,
    OBJECTIVES,
    OPTIMIZER_NAMES,
    PRUNERS,
    SearchSpace,
    TuneConfig,
    load_tune_config,
)

_T, _S = TuneConfig(), SearchSpace()

# TuneConfig fields given as plain flags (the flag is the field's name with dashes)
TUNE_FLAGS: dict[str, dict[str, Any]] = {
    "arch": {"choices": ARCHITECTURES, "help": f"architecture (default {_T.arch})"},
    "trials": {"type": int, "help": f"finished trials wanted (default {_T.trials}, the paper's)"},
    "storage": {"help": "Optuna RDB URL (e.g. postgresql://...), or a journal file (PATH or journal:PATH); "
                        "default OUT/study.journal"},
    "study": {"help": "study name (default racer5-ARCH)"},
    "workers": {"type": int, "help": f"worker processes on this machine (default {_T.workers})"},
    "side_by_side": {"type": int, "metavar": "K",
                     "help": "train K trials at once in each process, as one batched computation (default 1: one at a "
                             "time; trials that differ in batch size, depth or dropout still train apart)"},
    "objective": {"choices": OBJECTIVES, "help": f"selected on (default {_T.objective}; test: the paper's)"},
    "pruner": {"choices": PRUNERS, "help": f"trial pruning (default {_T.pruner})"},
    "join": {"action": "store_true", "default": None, "help": "join a study other hosts are running"},
}  # fmt: skip
# SearchSpace fields given as plain flags
SPACE_FLAGS: dict[str, dict[str, Any]] = {
    "optimizers": {"nargs": "+", "choices": OPTIMIZER_NAMES,
                   "help": f"searched optimizers (default {' '.join(_S.optimizers)})"},
    "max_layers": {"type": int, "help": f"search 1..N hidden layers per network (default {_S.max_layers})"},
    "max_dropout": {"type": float, "help": f"search dropout in [0, X] (default {_S.max_dropout:g})"},
    "batch_sizes": {"type": int, "nargs": "*", "help": "search among these batch sizes (default: the base's)"},
}  # fmt: skip


def register(sub: argparse._SubParsersAction) -> None:
    p = command(sub, "tune", run_tune, help="Optuna search over hidden sizes, optimizer and learning rate")
    train_options(p, config_help="a TOML file of TuneConfig fields, [space] and [base] (flags override it)")
    for name, kwargs in TUNE_FLAGS.items():
        p.add_argument("--" + name.replace("_", "-"), **kwargs)
    p.add_argument("--hidden-range", type=int, nargs=2, metavar=("MIN", "MAX"),
                   help=f"hidden nodes per network (default {_S.hidden_min} {_S.hidden_max})")  # fmt: skip
    p.add_argument("--lr-range", type=float, nargs=2, metavar=("MIN", "MAX"),
                   help=f"learning rate, log-uniform (default {_S.lr_min:g} {_S.lr_max:g})")  # fmt: skip
    for name, kwargs in SPACE_FLAGS.items():
        p.add_argument("--" + name.replace("_", "-"), **kwargs)
    out_option(
        p,
        "output directory (default runs/tune-ARCH; an existing study there is resumed)",
        required=False,
        resumable=True,
    )
    options(p, "json", "quiet", quiet="no line per trial")


def tune_config(args: argparse.Namespace) -> TuneConfig:
    """Defaults < ``--config`` (TuneConfig fields, ``[space]``, ``[base]``) < flags; the base's
    architecture is the searched one."""
    given = (*TUNE_FLAGS, "seed")  # the train flag --seed seeds the sampler too
    out: dict[str, Any] = {k: getattr(args, k) for k in given if getattr(args, k) is not None}
    space: dict[str, Any] = {k: getattr(args, k) for k in SPACE_FLAGS if getattr(args, k) is not None}
    if args.hidden_range is not None:
        space["hidden_min"], space["hidden_max"] = args.hidden_range
    if args.lr_range is not None:
        space["lr_min"], space["lr_max"] = args.lr_range
    if space:
        out["space"] = space
    base = train_overrides(args, args.arch)
    if base:
        out["base"] = base
    config = load_tune_config(args.config, out)
    return config if config.base.arch == config.arch else replace(config, base=replace(config.base, arch=config.arch))


def run_tune(args: argparse.Namespace) -> int:
    from racer5 import api

    quiet_torch()
    config = tune_config(args)
    result, summary = api.tune_model(args.data, config, args.out, on_trial=say(args, prefix="  "))
    note = " (optimistic: the trials were selected on this test loss, as in the paper)" if result.optimistic else ""
    counts = result.counts
    text = "\n".join([
        f"{config.arch}: best {config.objective} loss {result.best_value:.4g} with {result.best_params}",
        f"  trials: {counts['complete']} complete, {counts['pruned']} pruned, {counts['fail']} failed "
        f"({result.search_seconds:.1f} s of search); checkpoint {result.checkpoint}",
        f"  test MSE of the winner {result.metrics['test_mse']:.4g}{note}",
    ])  # fmt: skip
    return emit(args, summary, text)
