"""``racer5 groups``: the joint groups a log's data support, with the evidence (racer5.learn.groups)."""

from __future__ import annotations

import argparse

from racer5.commands.common import command, emit, options, path, say


def register(sub: argparse._SubParsersAction) -> None:
    from racer5.learn.groups import MAX_ROWS, TOLERANCE

    p = command(sub, "groups", run_groups,
                help="joint groups for the multiple and cascade networks, found from a log")  # fmt: skip
    p.add_argument("data", nargs="+", type=path, help="log file(s) or shard directory")
    p.add_argument("--tolerance", type=float, default=TOLERANCE,
                   help="the held-out nMSE a joint may lose to its grouping, as a fraction of its torque's variance "
                        f"(default {TOLERANCE:g})")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="which block of every four is held out (default 0)")
    p.add_argument("--rows", type=int, default=MAX_ROWS,
                   help="rows fitted (and held out) per fit, evenly spaced: fewer is faster, noisier "
                        f"(default {MAX_ROWS})")  # fmt: skip
    options(p, "json", "quiet",
            json="one JSON object: groups, text, nmse_own, nmse_grouped, nmse_every, explained")  # fmt: skip


def run_groups(args: argparse.Namespace) -> int:
    from racer5.learn.config import FeatureSpec
    from racer5.learn.data import load_dataset
    from racer5.learn.groups import propose_groups
    from racer5.workers import one_blas_thread

    one_blas_thread()
    data = load_dataset(list(args.data), FeatureSpec(groups="auto"))  # logs of other groupings welcome
    proposal = propose_groups(data, args.tolerance, args.seed, say=say(args), max_rows=args.rows)
    return emit(args, proposal.to_dict(), proposal.report)
