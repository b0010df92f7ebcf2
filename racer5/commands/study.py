"""``racer5 study``: which protocol, at which robot time, teaches a model that holds (the protocol study)."""

from __future__ import annotations

import argparse
import os

from racer5.acquisition.presets import PRESETS, PROTOCOLS
from racer5.commands.common import command, emit, options, out_option, quiet, quiet_torch
from racer5.commands.learning import train_config, train_options


def register(sub: argparse._SubParsersAction) -> None:
    from racer5.learn.study import StudyConfig

    d = StudyConfig()
    p = command(sub, "study", run_study, help="the protocol study: protocols x robot time, every method on the battery")
    train_options(p, data=False)
    out_option(p, "output directory (study.md, study.csv, figures, the battery's logs, the study's journal)",
               marker="study.md")  # fmt: skip
    p.add_argument("--preset", default=d.preset, choices=list(PRESETS), help=f"the sweeps' preset (default {d.preset})")
    p.add_argument("--protocols", nargs="+", default=list(d.protocols), metavar="PROTOCOL",
                   help=f"protocols to compare ({', '.join(PROTOCOLS)}; a mix in equal shares: A+B); "
                        f"default {' '.join(d.protocols)}")  # fmt: skip
    p.add_argument("--robot-time-s", nargs="+", type=float, default=list(d.robot_time_s), metavar="SECONDS",
                   help=f"robot-time budgets (default {' '.join(f'{t:g}' for t in d.robot_time_s)})")  # fmt: skip
    p.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="processes claiming cells on this machine (default: 2 or the cores)",
    )
    p.add_argument("--storage", help="Optuna RDB URL (postgresql://...) or a journal file; default OUT/study.journal")
    p.add_argument("--join", action="store_true", help="claim cells of a study another machine is running")
    p.add_argument(
        "--no-lagrangian",
        action="store_true",
        help="leave out the Lagrangian network and the cascade on it (each trains as long as several MLPs)",
    )
    options(p, "force", "json", "quiet", force="overwrite an earlier study's tables in --out (finished cells kept)",
            json="one JSON object on stdout: every cell's summary", quiet="no line per cell")  # fmt: skip


def run_study(args: argparse.Namespace) -> int:
    from racer5 import api

    quiet_torch()
    result = api.study(args.out, preset=args.preset, protocols=args.protocols, robot_time_s=args.robot_time_s,
                       train=train_config(args), workers=args.workers, storage=args.storage,
                       join=args.join, lagrangian=not args.no_lagrangian, force=args.force,
                       log=None if quiet(args) else print)  # fmt: skip
    best = min(result.cells, key=lambda c: c["best_ratio"])
    emit(args, {"out": str(args.out), "cells": result.cells, "smallest_passing_s": result.smallest},
         f"wrote {args.out}/study.md: best {best['protocol']} at {best['robot_time_s']:g} s ({best['best']}, "
         f"{best['best_ratio']:.3g}x the oracle over the battery)")  # fmt: skip
    return 0
