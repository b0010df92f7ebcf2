"""The ``racer5`` command: one entry point wiring sim, acquisition, models and learn.

Errors a user can cause (bad config, bad file, existing output) print one line,
``racer5: error: ...``, and exit with status 2; nothing is left half-written.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

EXIT_USAGE = 2


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "run"):
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args.run(args) or 0)
    except KeyboardInterrupt:
        print("racer5: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # user-facing errors are one line; programming errors keep tracebacks
        if not _is_user_error(exc):
            raise
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"racer5: error: {message}", file=sys.stderr)
        return EXIT_USAGE


def _is_user_error(exc: Exception) -> bool:
    from acquisition.log import LogError
    from acquisition.runner import SweepError
    from sim.config import ConfigError
    from sim.robot import SimulationDiverged

    user: tuple[type[Exception], ...] = (
        ConfigError,
        LogError,
        SweepError,
        SimulationDiverged,
        FileExistsError,
    )
    try:
        from learn.errors import LearnError

        user = (*user, LearnError)
    except ImportError:
        pass
    return isinstance(exc, user)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="racer5",
        description="A simulated Comau Racer-5-0.80 as a laboratory for learning robot dynamics.",
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")

    p = sub.add_parser("sweep", help="run the grouped grid-sweep protocol and write an HDF5 log")
    p.add_argument("--out", required=True, type=Path, help="output log, e.g. sweep.h5")
    p.add_argument("--config", type=Path, help="sweep configuration (TOML)")
    p.add_argument("--preset", choices=["smoke", "demo", "paper"], help="built-in sweep (default: demo)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (the file is the same for any N)")
    p.add_argument("--seed", type=int, help="override the configuration's seed")
    p.add_argument("--mode", choices=["closed-loop", "ideal"], help="override the configuration's mode")
    p.add_argument("--protocol", choices=["grid", "excitation"], help="override the protocol")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--resume", action="store_true", help="continue an interrupted sweep from its finished batches")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_sweep)

    p = sub.add_parser("info", help="summarize a log: samples, episodes, ranges, configuration")
    p.add_argument("log", type=Path)
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(run=_cmd_info)

    p = sub.add_parser("export-mcap", help="export a log to MCAP for Foxglove")
    p.add_argument("log", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--stride", type=int, default=1, help="keep every N-th sample")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.set_defaults(run=_cmd_export_mcap)

    _add_learn_commands(sub)
    return parser


def _version() -> str:
    import racer5

    return f"racer5 {racer5.__version__}"


def _cmd_sweep(args: argparse.Namespace) -> int:
    from acquisition.config import load_config
    from acquisition.runner import run_sweep

    config = load_config(args.config, args.preset, seed=args.seed, mode=args.mode, protocol=args.protocol)
    progress = False if args.quiet else None
    result = run_sweep(config, args.out, workers=args.workers, force=args.force, resume=args.resume, progress=progress)
    reused = f", {result.batches_reused} batches reused" if result.batches_reused else ""
    print(
        f"wrote {result.path}: {result.n_samples} samples, {result.n_episodes} episodes, "
        f"{result.n_samples * config.sample_period:.1f} s of robot time{reused}"
    )
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from acquisition.info import describe, format_description

    info = describe(args.log)
    print(json.dumps(info, indent=None if args.json else 2) if args.json else format_description(info))
    return 0


def _cmd_export_mcap(args: argparse.Namespace) -> int:
    from acquisition.mcap_export import export_mcap

    if args.out.exists() and not args.force:
        raise FileExistsError(f"{args.out} exists; pass --force to overwrite it")
    if args.stride < 1:
        from sim.config import ConfigError

        raise ConfigError(f"--stride: {args.stride} must be >= 1")
    n = export_mcap(args.log, args.out, stride=args.stride)
    print(f"wrote {args.out}: {n} messages")
    return 0


def _add_learn_commands(sub: argparse._SubParsersAction) -> None:
    try:
        from learn.cli import add_commands
    except ImportError:
        return
    add_commands(sub)


if __name__ == "__main__":
    sys.exit(main())
