"""``racer5 sweep`` and ``racer5 merge``: the acquisition protocol into HDF5 logs."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from racer5.acquisition.presets import MODES, PRESETS, PROTOCOLS
from racer5.commands.common import command, emit, options, out_option, path, say

EXIT_FIDELITY = 3  # the log is written, its fidelity check failed (racer5.acquisition.fidelity; docs/protocol.md)


def register(sub: argparse._SubParsersAction) -> None:
    _register_sweep(sub)
    _register_merge(sub)


def _register_sweep(sub: argparse._SubParsersAction) -> None:
    """``racer5 sweep`` and its options."""
    p = command(sub, "sweep", run_sweep, help="run the grouped grid-sweep protocol and write an HDF5 log")
    out_option(p, "output log, e.g. sweep.h5")
    options(p, "config", config="sweep configuration (TOML)")
    p.add_argument("--preset", choices=list(PRESETS), help="built-in sweep (default: demo)")
    p.add_argument(
        "--robot", metavar="ARM.xml", type=path,
        help="sweep another MJCF serial arm instead of the Racer-5 (hinge joints; grid, groups, effects and limits "
             "from the config, else derived from the arm: docs/bring-your-own-robot.md)",
    )  # fmt: skip
    p.add_argument("--workers", type=int, default=1, help="worker processes (the file is the same for any N)")
    p.add_argument(
        "--shard", metavar="I/N",
        help="run only the I-th of N shares of the sweep (0-based) into --out, for N hosts (SLURM array jobs ...); "
             "racer5 merge assembles the N files into the one-host log",
    )  # fmt: skip
    p.add_argument("--seed", type=int, help="override the configuration's seed")
    p.add_argument("--mode", choices=MODES, help="override the configuration's mode")
    p.add_argument("--protocol", choices=PROTOCOLS, help="override the protocol (docs/protocol.md)")
    p.add_argument(
        "--robot-time-s", type=float, metavar="S",
        help="cap the sweep at S seconds of robot time: episodes planned until it is spent (a grid cut by "
             "configurations, every group kept; a [mix] table in the config shares it between protocols)",
    )  # fmt: skip
    p.add_argument(
        "--feedforward", type=Path, metavar="MODEL",
        help="the servo's feedforward: a torque model's checkpoint directory (every joint's torque), or nominal "
             "(the controller's CAD-like model, the default) or oracle (the simulated arm's exact law)",
    )  # fmt: skip
    p.add_argument(
        "--contacts", action="store_true",
        help="push the arm with random force pulses while it moves (the config's [contacts] table, else its "
             "defaults: 10-100 N at the flange, 6 a minute); the truth logs each contact (docs/contacts.md)",
    )  # fmt: skip
    p.add_argument(
        "--effects", choices=("today", "realistic"),
        help="the drive's effects: today (the config's, default) or realistic (elastic gears, friction rising "
             "with load and falling as the joints warm, torque ripple; 4 physics substeps: docs/drive.md)",
    )  # fmt: skip
    p.add_argument(
        "--offset-grid", action="store_true",
        help="shift every joint's grid by half a step and the seed by one: a test sweep of unseen configurations",
    )  # fmt: skip
    options(p, "force")
    p.add_argument(
        "--accept-warnings", action="store_true",
        help="exit 0 although the log fails its fidelity check (without it: the log is written, the warnings "
             "printed, exit status 3)",
    )  # fmt: skip
    p.add_argument("--resume", action="store_true", help="continue an interrupted sweep from its finished batches")
    options(p, "quiet", "json", quiet="no size estimate, no progress bar",
            json="one JSON object on stdout (implies --quiet)")  # fmt: skip
    p.add_argument("--max-gb", type=float, metavar="GB",
                   help="refuse a sweep whose estimated disk use exceeds this (it is always refused beyond the free "
                        "disk and the memory its merge needs)")  # fmt: skip


def _register_merge(sub: argparse._SubParsersAction) -> None:
    """``racer5 merge`` and its options."""
    p = command(sub, "merge", run_merge, help="assemble the N shard logs of racer5 sweep --shard I/N into one log")
    p.add_argument("shards", nargs="+", type=Path, help="the shard logs, any order")
    out_option(p, "the merged log")
    options(p, "force", "json")
    p.add_argument("--accept-warnings", action="store_true",
                   help="exit 0 although the merged log fails its fidelity check (else: exit status 3)")  # fmt: skip


def parse_shard(text: str | None) -> tuple[int, int] | None:
    """``"I/N"`` -> ``(I, N)`` (its range is the sweep's to check)."""
    from racer5.acquisition.runner import SweepError

    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if m is None:
        raise SweepError(f"--shard: {text!r} is not I/N, e.g. 0/4 (0-based I)")
    return int(m.group(1)), int(m.group(2))


def run_sweep(args: argparse.Namespace) -> int:
    from racer5 import api
    from racer5.acquisition import feasibility

    shard = parse_shard(args.shard)
    config = api.sweep_config(args.config, args.preset, robot=args.robot, offset_grid=args.offset_grid,
                              contacts=args.contacts, effects=args.effects,
                              seed=args.seed, mode=args.mode, protocol=args.protocol,
                              robot_time_s=args.robot_time_s)  # fmt: skip
    progress = say(args)
    if config.robot != "racer5" and progress is not None:
        progress(f"robot: {config.robot}: {config.n_joints} joints ({', '.join(config.joint_names)}); "
                 + "; ".join(config.robot_notes()))  # fmt: skip
    resolved = feasibility.resolved(config)
    if config.robot != "racer5":
        for line in feasibility.resolved_lines(resolved):
            if line.startswith("warning: "):  # said whatever --quiet or --json, in the form scripts grep for
                print(f"racer5: {line}", file=sys.stderr, flush=True)
            elif progress is not None:
                progress(line)
    result = api.sweep(args.out, config, feedforward_model=args.feedforward, workers=args.workers, force=args.force,
                       resume=args.resume, max_gb=args.max_gb, shard=shard, say=progress)  # fmt: skip
    seconds = result.n_samples * config.sample_period
    reused = f", {result.batches_reused} batches reused" if result.batches_reused else ""
    summary = {"out": str(result.path), "samples": result.n_samples, "episodes": result.n_episodes,
               "robot_seconds": seconds, "batches_run": result.batches_run,
               "batches_reused": result.batches_reused}  # fmt: skip
    text = (f"wrote {result.path}: {result.n_samples} samples, {result.n_episodes} episodes, "
            f"{seconds:.1f} s of robot time{reused}")  # fmt: skip
    summary["resolved"] = resolved
    if shard is not None:  # a share of the sweep: its merged log is judged (racer5 merge)
        return emit(args, summary, text)
    return judged(args, result.path, summary, text)


def judged(args: argparse.Namespace, path: Path, summary: dict, text: str, report: bool = True) -> int:
    """Print the result with the log's own fidelity check: a warning line per joint outside its
    tolerances, then exit status 3 unless ``--accept-warnings`` (the log stays written);
    ``report``: the verdict in the JSON summary too (``fidelity``)."""
    from racer5.acquisition import fidelity
    from racer5.acquisition.log import read_log

    channels = [*fidelity.CHECK_CHANNELS, "truth/contact", "truth/q_motor", "truth/qd_motor"]
    problems = fidelity.log_check(read_log(path, channels=channels, missing_ok=True, lazy=True))
    if report:
        summary["fidelity"] = fidelity.verdict(problems)
    for line in fidelity.warning_lines(problems):
        print(f"racer5: warning: {line}", file=sys.stderr)
    code = emit(args, summary, text)
    if problems and not args.accept_warnings:
        print(f"racer5: log written, fidelity failed on {len({p.joint for p in problems})} joint(s) (exit status 3; "
              "--accept-warnings to accept it; docs/protocol.md)", file=sys.stderr)  # fmt: skip
        return EXIT_FIDELITY
    return code


def run_merge(args: argparse.Namespace) -> int:
    from racer5.acquisition.runner import merge_sweep

    result = merge_sweep(args.shards, args.out, force=args.force)
    summary = {"out": str(result.path), "samples": result.n_samples, "episodes": result.n_episodes,
               "shards": result.batches_reused}  # fmt: skip
    text = (f"wrote {result.path}: {result.n_samples} samples, {result.n_episodes} episodes from "
            f"{result.batches_reused} shards")  # fmt: skip
    return judged(args, result.path, summary, text, report=False)  # its JSON keeps its keys; info has the verdict
