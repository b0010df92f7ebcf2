"""The ``racer5`` command: one entry point wiring sim, acquisition, models and learn.

Errors a user can cause (bad config, bad file, existing output) print one line,
``racer5: error: ...``, and exit with status 2; nothing is left half-written.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from racer5 import jsonio
from racer5.errors import UserError
from racer5.learn.config import (
    ACTIVATIONS,
    ARCHITECTURES,
    OBJECTIVES,
    OPTIMIZER_NAMES,
    PRIORS,
    PRUNERS,
    SOURCES,
    SPLITS,
    SearchSpace,
    TrainConfig,
    TuneConfig,
    load_train_config,
    load_tune_config,
)
from racer5.learn.errors import LearnError

EXIT_USAGE = 2


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, a bad argument (already printed in one line)
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_USAGE
    if not hasattr(args, "run"):
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args.run(args) or 0)
    except KeyboardInterrupt:
        print("racer5: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (racer5 ... --json | head): no traceback
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except (UserError, FileExistsError) as exc:  # programming errors keep their tracebacks
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"racer5: error: {flag_message(message, argv)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # the machine's, not the code's: a full disk, a read-only or missing directory
        from racer5.acquisition.files import environment_error

        line = environment_error(exc)
        if line is None:
            raise
        print(f"racer5: error: {line}", file=sys.stderr)
        return EXIT_USAGE


# Config fields whose flag is not the field's name with dashes.
_FIELD_FLAGS = {"drop_joints": "--drop-joint", "scaling": "--no-scaling"}


def flag_message(message: str, argv: Sequence[str]) -> str:
    """Name the flag instead of the config field where the bad value came from a flag.

    Libraries say ``epochs: 0, must be >= 1``; when ``--epochs`` is on the command line the user
    reads ``--epochs: 0, must be >= 1``. A value from a config file keeps its field name.
    """
    field, sep, rest = message.partition(":")
    if not sep or not field.isidentifier():
        return message
    flag = _FIELD_FLAGS.get(field, "--" + field.replace("_", "-"))
    given = any(a == flag or a.startswith(flag + "=") for a in argv)
    return f"{flag}:{rest}" if given else message


class _Parser(argparse.ArgumentParser):
    """Argument errors in the house form: one line, ``racer5: error: ...``, exit 2 (no usage dump)."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(EXIT_USAGE, f"racer5: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="racer5",
        description="A simulated Comau Racer-5-0.80 as a laboratory for learning robot dynamics.",
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")

    p = sub.add_parser("sweep", help="run the grouped grid-sweep protocol and write an HDF5 log")
    p.add_argument("--out", required=True, type=Path, help="output log, e.g. sweep.h5")
    p.add_argument("--config", type=Path, help="sweep configuration (TOML)")
    p.add_argument("--preset", choices=["smoke", "demo", "paper"], help="built-in sweep (default: demo)")
    p.add_argument(
        "--robot", metavar="ARM.xml",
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
    p.add_argument("--mode", choices=["closed-loop", "ideal"], help="override the configuration's mode")
    p.add_argument("--protocol", choices=["grid", "excitation"], help="override the protocol")
    p.add_argument(
        "--feedforward", type=Path, metavar="MODEL_DIR",
        help="a trained torque model as the servo's feedforward instead of the nominal model (every joint's torque)",
    )  # fmt: skip
    p.add_argument(
        "--offset-grid", action="store_true",
        help="shift every joint's grid by half a step and the seed by one: a test sweep of unseen configurations",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--resume", action="store_true", help="continue an interrupted sweep from its finished batches")
    p.add_argument("--quiet", action="store_true", help="no size estimate, no progress bar")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout (implies --quiet)")
    p.add_argument("--max-gb", type=float, metavar="GB",
                   help="refuse a sweep whose estimated disk use exceeds this (it is always refused beyond the free "
                        "disk and the memory its merge needs)")  # fmt: skip
    p.set_defaults(run=_cmd_sweep)

    p = sub.add_parser("merge", help="assemble the N shard logs of racer5 sweep --shard I/N into one log")
    p.add_argument("shards", nargs="+", type=Path, help="the shard logs, any order")
    p.add_argument("--out", required=True, type=Path, help="the merged log")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(run=_cmd_merge)

    p = sub.add_parser("info", help="summarize a log: samples, episodes, ranges, configuration")
    p.add_argument("log", type=Path)
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(run=_cmd_info)

    p = sub.add_parser("export", help="a log as a table, one row per sample: Parquet or CSV (pandas reads both)")
    p.add_argument("log", type=Path)
    p.add_argument("--out", type=Path, required=True, help="output file, e.g. sweep.parquet")
    p.add_argument("--format", choices=["parquet", "csv"], help="default: from --out's extension (else parquet)")
    p.add_argument("--channels", nargs="+", help="only these channels (default all), e.g. q qd qdd tau truth/tau")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(run=_cmd_export)

    p = sub.add_parser(
        "import", help="a real robot's log (CSV/TSV, NPZ, MAT, HDF5, MCAP/rosbag2 JointState) as a racer5 log",
        description="Import measured joint states and torques into a racer5 log (no truth): train, compare, "
                    "predict, info and export then work on it. docs/bring-your-own-robot.md walks through it.",
    )  # fmt: skip
    p.add_argument("sources", nargs="+", type=Path, metavar="SRC", help="files (one trajectory each unless mapped)")
    p.add_argument("--out", required=True, type=Path, help="output log, e.g. arm.h5")
    p.add_argument("--format", choices=["csv", "tsv", "npz", "mat", "hdf5", "mcap"],
                   help="when the extension does not say (a rosbag2 folder reads as mcap)")  # fmt: skip
    p.add_argument("--map", action="append", metavar="CH=PATTERN",
                   help="columns of each channel (time, q, qd, qdd, tau, current, episode, split): a glob "
                        "(q=pos_*), names (q=a|b|c) or a 0-based range (q=1:7); default: common names")  # fmt: skip
    p.add_argument("--no-header", action="store_true", help="CSV/TSV without a header line (else detected)")
    p.add_argument("--topic", help="MCAP: the sensor_msgs/JointState topic, where there are several")
    p.add_argument("--angles", choices=["rad", "deg"], help="units of q, qd, qdd in the files (default rad)")
    p.add_argument("--time-units", choices=["s", "ms", "us", "ns"], help="units of time (default s)")
    p.add_argument("--torque-constant", type=float, nargs="+", metavar="KT",
                   help="N m/A per joint (or one for all): tau = current x KT x gear ratio")  # fmt: skip
    p.add_argument("--gear-ratio", type=float, nargs="+", metavar="N", help="per joint (or one for all)")
    p.add_argument("--signs", type=float, nargs="+", help="+1/-1 per joint, to match the model's directions")
    p.add_argument("--offsets", type=float, nargs="+", help="rad per joint added to q: the model's zero")
    p.add_argument("--cutoff", type=float, metavar="HZ",
                   help="cutoff of the zero-phase low-pass that derives missing qd, qdd (default 10)")  # fmt: skip
    p.add_argument("--resample", action="store_true",
                   help="irregular time: interpolate onto a uniform period instead of refusing")  # fmt: skip
    p.add_argument("--period", type=float, metavar="S", help="the log's sample period (default: the median step)")
    p.add_argument("--drop-nan", action="store_true", help="drop rows with NaN or inf (counted) instead of refusing")
    p.add_argument("--joint-names", help="comma-separated (default: the file's, the MJCF's, else joint_1..)")
    p.add_argument("--groups", help='joint groups, 1-based, e.g. "1;2,3;4,5,6" (default: one per joint)')
    p.add_argument("--mjcf", type=Path,
                   help="the arm's MJCF (hinge joints in log order; racer5: the packaged Racer-5): physics "
                        "baselines run")  # fmt: skip
    p.add_argument("--test-files", nargs="+", type=Path, default=[], metavar="SRC",
                   help="files imported as the test part (train/compare --split given)")  # fmt: skip
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no warnings on stderr")
    p.set_defaults(run=_cmd_import)

    p = sub.add_parser("export-mcap", help="export a log to MCAP for Foxglove and ROS 2 (JointState)")
    p.add_argument("log", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--stride", type=int, default=1, help="keep every N-th sample")
    p.add_argument("--schema", choices=["ros2", "json"], default="ros2",
                   help="ros2: sensor_msgs/msg/JointState (CDR) per state and torque part (default); json: racer5 "
                        "0.2's JSON topics, with accelerations and labels")  # fmt: skip
    p.add_argument("--pose-rate", type=float, default=50.0, metavar="HZ",
                   help="foxglove.FrameTransforms of every body on /tf at this rate, for the 3D panel (ros2 schema, "
                        "logs with an MJCF; 0: none; default 50)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.set_defaults(run=_cmd_export_mcap)

    p = sub.add_parser("replay", help="render one episode's motion to a clip (.mp4, .gif) or a frame (.png)")
    p.add_argument("log", type=Path)
    p.add_argument("--episode", type=int, default=0, help="episode index (default 0)")
    p.add_argument("--out", type=Path, required=True, help="clip.mp4, clip.gif or frame.png")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second of episode time (default 30)")
    p.add_argument("--size", default="640x480", metavar="WxH", help="frame size in pixels (default 640x480)")
    p.add_argument("--start", type=float, default=0.0, help="seconds into the episode (a .png's moment; default 0)")
    p.add_argument("--duration", type=float, help="seconds to render (default: to the episode's end)")
    p.add_argument("--ghost", action="store_true", help="the reference pose as a translucent second arm")
    p.add_argument("--torque", action="store_true", help="a side plot of the joint torques with a time cursor")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.epilog = ("Renders offscreen with MUJOCO_GL=egl (set by default where it is unset) or MUJOCO_GL=osmesa; "
                "no display needed.")  # fmt: skip
    p.set_defaults(run=_cmd_replay)

    p = sub.add_parser("view", help="play one episode in MuJoCo's interactive viewer (needs a display)")
    p.add_argument("log", type=Path)
    p.add_argument("--episode", type=int, default=0, help="episode index (default 0)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed, x real time (default 1)")
    p.set_defaults(run=_cmd_view)

    _add_learn_commands(sub)
    return parser


def _version() -> str:
    import racer5

    return f"racer5 {racer5.__version__}"


def check_output(
    out: Path, inputs: Sequence[str | Path] = (), *, force: bool = False, marker: str | None = None
) -> None:
    """An output that exists needs --force; one that is an input is refused even with it."""
    from racer5.acquisition.files import check_output as check

    check(out, inputs, force=force, marker=marker)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from racer5.acquisition.config import load_config
    from racer5.acquisition.runner import SweepError, run_sweep

    shard = None
    if args.shard is not None:
        m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", args.shard)
        if m is None:
            raise SweepError(f"--shard: {args.shard!r} is not I/N, e.g. 0/4 (0-based I)")
        shard = (int(m.group(1)), int(m.group(2)))  # its range is run_sweep's to check

    config = load_config(
        args.config, args.preset, robot=args.robot, seed=args.seed, mode=args.mode, protocol=args.protocol
    )
    if config.robot != "racer5" and not (args.quiet or args.json):
        from racer5.sim.arm import prepare_arm

        arm = prepare_arm(config.robot, config.limits.speed, config.limits.acceleration, config.limits.torque)
        print(f"robot: {config.robot}: {config.n_joints} joints ({', '.join(config.joint_names)}); "
              + "; ".join(arm.notes), file=sys.stderr)  # fmt: skip
    if args.offset_grid:
        from racer5.acquisition.config import offset_grid

        config = offset_grid(config)
        config.validate_against_robot()
    torque_model = None
    if args.feedforward is not None or config.controller.feedforward != "nominal":
        from dataclasses import replace

        from racer5.learn.checkpoint import feedforward_from_label, feedforward_model

        if args.feedforward is not None:
            label, torque_model = feedforward_model(args.feedforward, config.n_joints)
            config = replace(config, controller=replace(config.controller, feedforward=label))
        else:
            torque_model = feedforward_from_label(config.controller.feedforward, config.n_joints)
    quiet = args.quiet or args.json
    result = run_sweep(
        config, args.out, workers=args.workers, force=args.force, resume=args.resume,
        progress=False if quiet else None, torque_model=torque_model, max_gb=args.max_gb,
        say=None if quiet else (lambda line: print(line, file=sys.stderr)), shard=shard,
    )  # fmt: skip
    if args.json:
        print(jsonio.dumps({"out": str(result.path), "samples": result.n_samples, "episodes": result.n_episodes,
                            "robot_seconds": result.n_samples * config.sample_period,
                            "batches_run": result.batches_run, "batches_reused": result.batches_reused}))  # fmt: skip
        return 0
    reused = f", {result.batches_reused} batches reused" if result.batches_reused else ""
    print(
        f"wrote {result.path}: {result.n_samples} samples, {result.n_episodes} episodes, "
        f"{result.n_samples * config.sample_period:.1f} s of robot time{reused}"
    )
    return 0


def _cmd_merge(args: argparse.Namespace) -> int:
    from racer5.acquisition.runner import merge_sweep

    check_output(args.out, args.shards, force=args.force)
    result = merge_sweep(args.shards, args.out, force=args.force)
    if args.json:
        print(jsonio.dumps({"out": str(result.path), "samples": result.n_samples, "episodes": result.n_episodes,
                            "shards": result.batches_reused}))  # fmt: skip
    else:
        print(f"wrote {result.path}: {result.n_samples} samples, {result.n_episodes} episodes from "
              f"{result.batches_reused} shards")  # fmt: skip
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from racer5.acquisition.info import describe, format_description

    info = describe(args.log)
    print(jsonio.dumps(info, indent=None if args.json else 2) if args.json else format_description(info))
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from racer5.acquisition.export import export_table

    check_output(args.out, [args.log], force=args.force)
    fmt = args.format or ("csv" if args.out.suffix.lower() in (".csv", ".tsv") else "parquet")
    n = export_table(args.log, args.out, fmt, args.channels)
    print(
        jsonio.dumps({"out": str(args.out), "rows": n, "format": fmt})
        if args.json
        else f"wrote {args.out}: {n} rows ({fmt})"
    )
    return 0


def _cmd_import(args: argparse.Namespace) -> int:
    from racer5.acquisition.importer import ImportConfig, import_logs, parse_groups, parse_mapping

    check_output(args.out, [*args.sources, *args.test_files, *([args.mjcf] if args.mjcf else [])], force=args.force)
    given = {
        "format": args.format, "angles": args.angles, "time_units": args.time_units, "topic": args.topic,
        "cutoff_hz": args.cutoff, "period": args.period, "mjcf": str(args.mjcf) if args.mjcf else None,
        "torque_constant": tuple(args.torque_constant) if args.torque_constant else None,
        "gear_ratio": tuple(args.gear_ratio) if args.gear_ratio else None,
        "signs": tuple(args.signs) if args.signs else None, "offsets": tuple(args.offsets) if args.offsets else None,
        "joint_names": tuple(n.strip() for n in args.joint_names.split(",")) if args.joint_names else None,
        "groups": parse_groups(args.groups),
    }  # fmt: skip
    config = ImportConfig(
        mapping=parse_mapping(args.map), header=False if args.no_header else None, resample=args.resample,
        drop_nan=args.drop_nan, test_files=tuple(str(f) for f in args.test_files),
        **{k: v for k, v in given.items() if v is not None},
    )  # fmt: skip
    warn = (lambda line: None) if args.quiet else (lambda line: print(line, file=sys.stderr))
    result = import_logs([str(s) for s in args.sources], args.out, config, log=warn)
    summary = {"out": str(result.out), "samples": result.samples, "episodes": result.episodes,
               "joints": result.joints, "derived": result.derived, "warnings": result.notes}  # fmt: skip
    if args.json:
        print(jsonio.dumps(summary))
    else:
        derived = "; ".join(f"{k} {v}" for k, v in result.derived.items()) or "none"
        print(f"wrote {result.out}: {result.samples} samples, {result.episodes} trajectories, "
              f"{len(result.joints)} joints ({', '.join(result.joints)}); derived: {derived}")  # fmt: skip
    return 0


def _cmd_export_mcap(args: argparse.Namespace) -> int:
    from racer5.acquisition.mcap_export import export_mcap

    check_output(args.out, [args.log], force=args.force)
    if args.stride < 1:
        from racer5.config import ConfigError

        raise ConfigError(f"--stride: {args.stride} must be >= 1")
    n = export_mcap(args.log, args.out, stride=args.stride, schema=args.schema, pose_rate=args.pose_rate)
    print(jsonio.dumps({"out": str(args.out), "messages": n, "schema": args.schema}) if args.json
          else f"wrote {args.out}: {n} messages")  # fmt: skip
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco: headless rendering
    from racer5.acquisition.replay import ReplayError

    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", args.size)
    if m is None:
        raise ReplayError(f"--size: {args.size!r} is not WxH, e.g. 640x480")
    check_output(args.out, [args.log], force=args.force)
    from racer5.acquisition.replay import View, replay

    view = View(fps=args.fps, width=int(m.group(1)), height=int(m.group(2)), start=args.start,
                duration=args.duration, ghost=args.ghost, torque=args.torque)  # fmt: skip
    n = replay(args.log, args.out, args.episode, view, progress=not (args.quiet or args.json) and sys.stderr.isatty())
    print(jsonio.dumps({"out": str(args.out), "frames": n, "episode": args.episode}) if args.json
          else f"wrote {args.out}: {n} frame(s) of episode {args.episode}")  # fmt: skip
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from racer5.acquisition.replay import ReplayError, view

    if not args.speed > 0:
        raise ReplayError(f"--speed: {args.speed:g} must be > 0")
    view(args.log, args.episode, speed=args.speed)
    return 0


def _add_learn_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train one architecture on logs and save a checkpoint")
    _train_options(p)
    p.add_argument("--arch", choices=ARCHITECTURES, help=f"architecture (default {TrainConfig().arch})")
    p.add_argument("--out", type=Path, help="checkpoint directory (default runs/ARCH)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the metrics")
    p.add_argument("--quiet", action="store_true", help="no line per epoch")
    p.add_argument("--force", action="store_true", help="overwrite a checkpoint already in --out")
    p.set_defaults(run=cmd_train)

    p = sub.add_parser(
        "export-model", help="a checkpoint as TorchScript and torch.export files, for use outside Python"
    )
    p.add_argument("model", type=Path, help="checkpoint directory (or its model.pt)")
    p.add_argument("--out", type=Path, help="output directory (default MODEL/exported)")
    p.add_argument("--force", action="store_true", help="overwrite exported files already there")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(run=cmd_export_model)

    p = sub.add_parser("predict", help="torques for a log from a checkpoint, with metrics if it has targets")
    p.add_argument("--model", required=True, type=Path, help="checkpoint directory")
    p.add_argument("--data", required=True, nargs="+", help="log file(s) or shard directory")
    p.add_argument("--out", type=Path, help="write predictions (HDF5: tau_pred, time, episode)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.set_defaults(run=cmd_predict)

    p = sub.add_parser("compare", help="the paper's experiments: tables (Markdown, CSV) and figures")
    _train_options(p)
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--tune", action="store_true", help="add the paper's Tables 3 and 4 (Optuna per architecture)")
    p.add_argument("--tune-trials", type=int, default=10)
    p.add_argument("--side-by-side", type=int, default=1, metavar="K",
                   help="with --tune: train K trials of each search at once, as one batched computation "
                        "(racer5 tune --side-by-side; default 1)")  # fmt: skip
    p.add_argument(
        "--test-data", nargs="+", action="append", default=[], metavar="LOG",
        help="score every method on other logs too (another sweep, protocol or payload); repeat for several tests",
    )  # fmt: skip
    p.add_argument(
        "--held-out", nargs="*", default=["speed", "configuration"], choices=["speed", "configuration"],
        help="generalisation tests held out of --data, each retraining every method (none: --held-out)",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="overwrite an earlier comparison in --out")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout: every result row")
    p.add_argument("--quiet", action="store_true", help="no line per experiment")
    p.set_defaults(run=cmd_compare)

    p = sub.add_parser("tune", help="Optuna search over hidden sizes, optimizer and learning rate")
    _train_options(p, config_help="a TOML file of TuneConfig fields, [space] and [base] (flags override it)")
    t, space = TuneConfig(), SearchSpace()
    p.add_argument("--arch", choices=ARCHITECTURES, help=f"architecture (default {t.arch})")
    p.add_argument("--trials", type=int, help=f"finished trials wanted (default {t.trials}, the paper's)")
    p.add_argument(
        "--storage",
        help="Optuna RDB URL (e.g. postgresql://...), or a journal file (PATH or journal:PATH); "
        "default OUT/study.journal",
    )
    p.add_argument("--study", help="study name (default racer5-ARCH)")
    p.add_argument("--workers", type=int, help=f"worker processes on this machine (default {t.workers})")
    p.add_argument("--side-by-side", type=int, metavar="K",
                   help="train K trials at once in each process, as one batched computation (default 1: one at a "
                        "time; trials that differ in batch size, depth or dropout still train apart)")  # fmt: skip
    p.add_argument("--objective", choices=OBJECTIVES, help=f"selected on (default {t.objective}; test: the paper's)")
    p.add_argument("--pruner", choices=PRUNERS, help=f"trial pruning (default {t.pruner})")
    p.add_argument("--join", action="store_true", default=None, help="join a study other hosts are running")
    p.add_argument("--hidden-range", type=int, nargs=2, metavar=("MIN", "MAX"),
                   help=f"hidden nodes per network (default {space.hidden_min} {space.hidden_max})")  # fmt: skip
    p.add_argument("--lr-range", type=float, nargs=2, metavar=("MIN", "MAX"),
                   help=f"learning rate, log-uniform (default {space.lr_min:g} {space.lr_max:g})")  # fmt: skip
    p.add_argument("--optimizers", nargs="+", choices=OPTIMIZER_NAMES,
                   help=f"searched optimizers (default {' '.join(space.optimizers)})")  # fmt: skip
    p.add_argument("--max-layers", type=int, help=f"search 1..N hidden layers per network (default {space.max_layers})")
    p.add_argument("--max-dropout", type=float, help=f"search dropout in [0, X] (default {space.max_dropout:g})")
    p.add_argument("--batch-sizes", type=int, nargs="*", help="search among these batch sizes (default: the base's)")
    p.add_argument("--out", type=Path, help="output directory (default runs/tune-ARCH)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no line per trial")
    p.set_defaults(run=cmd_tune)

    p = sub.add_parser("demo", help="the main job: a demo sweep, compare, and report.md")
    p.add_argument("--out", type=Path, default=Path("racer5-demo"), help="output directory (default racer5-demo)")
    p.add_argument("--preset", default="demo", choices=["smoke", "demo", "paper"])
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--force", action="store_true", help="overwrite an earlier demo in --out")
    p.set_defaults(run=cmd_demo)


def _train_options(p: argparse.ArgumentParser, config_help: str | None = None) -> None:
    """The training flags. Every default is ``None`` ("not given"): the dataclass holds the real
    default (shown in the help), a ``--config`` file overrides it, a given flag overrides both."""
    d = TrainConfig()
    p.add_argument("--data", required=True, nargs="+", help="log file(s) or shard directory")
    p.add_argument("--config", type=Path, help=config_help or "a TOML file of TrainConfig fields (flags override it)")
    p.add_argument("--epochs", type=int, help=f"training epochs (default {d.epochs})")
    p.add_argument("--no-scaling", action="store_true", default=None, help="train on unstandardised data")
    p.add_argument("--split", choices=SPLITS,
                   help=f"sample (the paper's shuffled split), episode, speed (highest level held out) or "
                        f"configuration (default {d.split})")  # fmt: skip
    p.add_argument("--test-fraction", type=float, help=f"(default {d.test_fraction:g})")
    p.add_argument("--val-fraction", type=float,
                   help=f"of the training part, for early stopping, tuning (default {d.val_fraction:g})")  # fmt: skip
    p.add_argument("--hidden", nargs="+",
                   help="layer sizes per network, e.g. 30, or 5 15 30, or 64,64 (default: the paper's)")  # fmt: skip
    p.add_argument("--activation", choices=ACTIVATIONS, help=f"(default {d.activation})")
    p.add_argument("--dropout", type=float, help=f"(default {d.dropout:g})")
    p.add_argument("--optimizer", choices=OPTIMIZER_NAMES, help=f"(default {d.optimizer})")
    p.add_argument("--lr", type=float, help=f"learning rate (default {d.lr:g})")
    p.add_argument("--batch-size", type=int, help=f"(default {d.batch_size})")
    p.add_argument("--patience", type=int, help=f"early stopping on validation loss; 0 = off (default {d.patience})")
    p.add_argument("--seed", type=int, help=f"(default {d.seed})")
    p.add_argument("--drop-joint", type=int, action="append", help="remove a joint's inputs and torque (repeatable)")
    p.add_argument("--drop-inputs", nargs="*", metavar="NAME",
                   help="inputs left out, e.g. q1 (none given: keep every input; default: the log's own, q1 on a "
                        "Racer-5 sweep, none on an imported arm)")  # fmt: skip
    p.add_argument("--inputs", choices=SOURCES, help=f"measured or truth state (default {d.features.inputs})")
    p.add_argument("--targets", choices=SOURCES, help=f"measured or truth torque (default {d.features.targets})")
    p.add_argument("--prior", choices=PRIORS,
                   help=f"a physics model the network learns the residual of (a hybrid); identified is fitted "
                        f"on the training rows (default {d.prior})")  # fmt: skip


def train_overrides(args: argparse.Namespace, arch: str | None = None) -> dict[str, Any]:
    """The TrainConfig fields the user gave as flags (nothing for what was not given)."""
    flags = {name: getattr(args, name, None) for name in
             ("epochs", "split", "test_fraction", "val_fraction", "activation", "dropout", "optimizer", "lr",
              "batch_size", "patience", "seed", "prior")}  # fmt: skip
    out: dict[str, Any] = {k: v for k, v in flags.items() if v is not None}
    if arch is not None:
        out["arch"] = arch
    if args.no_scaling:
        out["scaling"] = False
    if args.hidden:
        try:
            out["hidden"] = [[int(v) for v in h.split(",")] for h in args.hidden]
        except ValueError:
            raise LearnError(f"--hidden: {' '.join(args.hidden)!r} must be integers, e.g. 30 or 5 15 30") from None
    features = {"drop_joints": args.drop_joint, "inputs": args.inputs, "targets": args.targets,
                "drop_inputs": args.drop_inputs}  # fmt: skip
    if any(v is not None for v in features.values()):
        out["features"] = {k: v for k, v in features.items() if v is not None}
    return out


def train_config(args: argparse.Namespace, arch: str | None = None) -> Any:
    """Defaults < ``--config`` < flags, one validated TrainConfig."""
    return load_train_config(args.config, train_overrides(args, arch))


def _quiet_torch() -> None:
    import torch

    torch.set_num_threads(1)  # tiny networks: threads cost more than they give


def cmd_train(args: argparse.Namespace) -> int:
    from racer5.learn.checkpoint import save_checkpoint
    from racer5.learn.data import load_dataset
    from racer5.learn.train import train

    _quiet_torch()
    config = train_config(args, args.arch)
    data = load_dataset(args.data, config.features)
    out = args.out or Path("runs") / config.arch
    check_output(out, args.data, force=args.force, marker="model.pt")

    def progress(epoch: int, h: dict[str, float]) -> None:
        if not (args.json or args.quiet):
            print(f"epoch {epoch + 1:3d}/{config.epochs}: train {h['train_loss']:.4g}, "
                  f"val {h.get('val_loss', float('nan')):.4g}, test {h.get('test_loss', float('nan')):.4g}",
                  file=sys.stderr)  # fmt: skip

    result = train(data, config, on_epoch=progress)
    save_checkpoint(result, out)
    m = result.metrics
    if args.json:
        print(jsonio.dumps({"arch": config.arch, "checkpoint": str(out), **m}))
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


def cmd_export_model(args: argparse.Namespace) -> int:
    from racer5.learn.export import export_model

    manifest = export_model(args.model, args.out, force=args.force)
    if args.json:
        print(jsonio.dumps(manifest))
    else:
        out = manifest["out"]
        print(f"wrote {out}/torchscript.pt (TorchScript), {out}/model.pt2 (torch.export) and {out}/model.json: "
              f"forward(q, qd, qdd) -> {', '.join(manifest['targets'])} in N m")  # fmt: skip
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from racer5.acquisition.files import write_hdf5
    from racer5.learn.checkpoint import TorquePredictor
    from racer5.learn.data import load_dataset
    from racer5.learn.metrics import dataset_metrics

    _quiet_torch()
    if args.out:
        check_output(args.out, [*args.data, args.model], force=args.force)
    predictor = TorquePredictor.load(args.model)
    # the logs' measured state and torque, through the one reader the learner uses
    features = replace(predictor.config.features, inputs="measured", targets="measured")
    data = load_dataset(args.data, features)
    if data.target_names != predictor.target_names or data.input_names != predictor.input_names:
        raise LearnError(f"--data: its joints ({', '.join(data.joint_names)}) are not those the model was trained on")
    trained_on = predictor.payload.get("joint_names")
    if trained_on and list(trained_on) != data.joint_names:
        print(f"racer5: warning: the model was trained on joints {', '.join(trained_on)}, --data names them "
              f"{', '.join(data.joint_names)}", file=sys.stderr)  # fmt: skip
    s = data.joint_state()
    pred = predictor.predict(s[:, 0], s[:, 1], s[:, 2])
    metrics = dataset_metrics(pred, data, np.arange(len(data)), np.array(predictor.payload["eval_scale"]))
    if args.out:

        def build(f: Any) -> None:
            ds = f.create_dataset("tau_pred", data=pred)
            ds.attrs["units"], ds.attrs["joint_names"] = "N m", [data.joint_names[j] for j in data.target_joints]
            f.create_dataset("time", data=data.time).attrs["units"] = "s"
            f["episode"] = data.episode
            f.attrs["target_names"] = json.dumps(predictor.target_names)
            f.attrs["joint_names"] = json.dumps(data.joint_names)
            f.attrs["model"] = str(args.model)
            f.attrs["metrics"] = jsonio.dumps(metrics)

        write_hdf5(args.out, build, pred.nbytes + 16 * len(pred) + (1 << 20))
    if args.json:
        print(jsonio.dumps({"samples": len(pred), "out": str(args.out) if args.out else None, **metrics}))
    else:
        m = {**metrics, "average_test_mse": metrics["test_mse"], "epochs_run": 0, "train_seconds": 0.0}
        print(f"{len(pred)} samples" + (f", wrote {args.out}" if args.out else ""))
        print("\n".join(summary_lines(predictor.arch, m, args.model).splitlines()[1:]))
        truth = f", vs truth {metrics['test_mse_truth']:.4g}" if "test_mse_truth" in metrics else ""
        print(f"  MSE (standardised): {metrics['test_mse']:.4g}{truth}")
    return 0


def tune_config(args: argparse.Namespace) -> Any:
    """Defaults < ``--config`` (TuneConfig fields, ``[space]``, ``[base]``) < flags."""
    given = {name: getattr(args, name) for name in ("arch", "trials", "objective", "pruner", "seed", "workers",
                                                    "storage", "study", "join", "side_by_side")}  # fmt: skip
    out: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
    space: dict[str, Any] = {}
    if args.hidden_range is not None:
        space["hidden_min"], space["hidden_max"] = args.hidden_range
    if args.lr_range is not None:
        space["lr_min"], space["lr_max"] = args.lr_range
    for name in ("optimizers", "max_layers", "max_dropout", "batch_sizes"):
        if getattr(args, name) is not None:
            space[name] = getattr(args, name)
    if space:
        out["space"] = space
    base = train_overrides(args, args.arch)
    if base:
        out["base"] = base
    config = load_tune_config(args.config, out)
    if config.base.arch != config.arch:  # the search's architecture is the trained one
        from dataclasses import replace

        config = replace(config, base=replace(config.base, arch=config.arch))
    return config


def cmd_tune(args: argparse.Namespace) -> int:
    from racer5.learn.tune import plots, run_tune

    _quiet_torch()
    config = tune_config(args)
    out = args.out or Path("runs") / f"tune-{config.arch}"
    say = None if (args.json or args.quiet) else (lambda line: print("  " + line, file=sys.stderr, flush=True))
    result = run_tune(args.data, out, config, on_trial=say)
    figures = plots(result.study, out)
    summary = {
        "arch": config.arch,
        "study": config.study_name,
        "objective": config.objective,
        "best_params": result.best_params,
        "best_value": result.best_value,
        "test_mse": result.metrics["test_mse"],
        "test_mse_truth": result.metrics.get("test_mse_truth"),
        "trials": result.counts,
        "stale_trials_failed": result.failed_stale,
        "checkpoint": str(result.checkpoint),
        "figures": [str(f) for f in figures],
        "test_score_optimistic": result.optimistic,
        "search_seconds": round(result.search_seconds, 2),  # this run's trials (workers included), not the retrain
    }
    (out / "tune.json").write_text(jsonio.dumps(summary, indent=2))
    if args.json:
        print(jsonio.dumps(summary))
        return 0
    print(f"{config.arch}: best {config.objective} loss {result.best_value:.4g} with {result.best_params}")
    print(f"  trials: {result.counts['complete']} complete, {result.counts['pruned']} pruned, "
          f"{result.counts['fail']} failed ({result.search_seconds:.1f} s of search); "
          f"checkpoint {result.checkpoint}")  # fmt: skip
    note = " (optimistic: the trials were selected on this test loss, as in the paper)" if result.optimistic else ""
    print(f"  test MSE of the winner {result.metrics['test_mse']:.4g}{note}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from racer5.learn.experiments import run_compare

    check_output(args.out, [*args.data, *(p for g in args.test_data for p in g)], force=args.force, marker="results.md")
    _quiet_torch()
    tuning = None
    if args.tune:
        from racer5.learn.tune import TuneConfig

        # the paper's search (TuneConfig's defaults: its space, validation objective, median pruning)
        seed = train_config(args).seed
        tuning = {
            arch: TuneConfig(
                arch=arch,
                trials=args.tune_trials,
                seed=seed,
                base=train_config(args, arch),
                side_by_side=args.side_by_side,
            )
            for arch in ("single", "multiple", "cascade")
        }
    quiet = args.quiet or args.json
    rows = run_compare(
        args.data, args.out, train_config(args), tuning=tuning, log=(lambda line: None) if quiet else print,
        test_data=test_data_names(args.test_data), held_out=[HELD_OUT_NAMES[h] for h in args.held_out],
    )  # fmt: skip
    if args.json:
        print(jsonio.dumps({"out": str(args.out), "results": rows}))
    elif not args.quiet:
        print(f"wrote {args.out}/results.md, results.csv and figures")
    return 0


HELD_OUT_NAMES = {"speed": "unseen speeds", "configuration": "unseen configurations"}


def test_data_names(groups: list[list[str]]) -> dict[str, list[str]]:
    """One test per ``--test-data``, named after its first log's file name."""
    out: dict[str, list[str]] = {}
    for paths in groups:
        name = Path(paths[0]).name.removesuffix(".h5") or paths[0]
        while name in out:
            name += "'"
        out[name] = list(paths)
    return out


def cmd_demo(args: argparse.Namespace) -> int:
    from racer5.demo import run_demo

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


if __name__ == "__main__":
    sys.exit(main())
