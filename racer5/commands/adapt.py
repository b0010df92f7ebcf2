"""``racer5 adapt``: a payload the model was not told about, found from a short log and added to it."""

from __future__ import annotations

import argparse
from pathlib import Path

from racer5.commands.common import command, emit, options, out_option, path


def register(sub: argparse._SubParsersAction) -> None:
    p = command(sub, "adapt", run_adapt,
                help="fit an unknown payload's mass, centre of mass and inertia from a short excitation log "
                     "and write the model with it")  # fmt: skip
    p.add_argument("--model", required=True, type=Path,
                   help="a checkpoint directory with a rigid-body part: a physics model (racer5 identify), a hybrid "
                        "(--prior), a Lagrangian network")  # fmt: skip
    p.add_argument("--data", required=True, nargs="+", type=path,
                   help="the short log with the payload: an excitation (30 s is enough)")  # fmt: skip
    out_option(p, "the adapted model's directory (the checkpoint and payload.json)", marker="payload.json")
    options(p, "force", "json", force="replace an earlier adapted model in --out",
            json="one JSON object: payload_mass_kg, payload_com_m, payload_inertia (the estimates)")  # fmt: skip


def run_adapt(args: argparse.Namespace) -> int:
    from racer5 import api

    r = api.adapt(args.model, args.data, args.out, force=args.force)
    com = ", ".join(f"{1e3 * v:.1f}" for v in r["payload_com_m"])
    return emit(args, r, f"wrote {args.out}: payload {r['payload_mass_kg']:.3f} kg, centre of mass ({com}) mm in the "
                         f"flange frame; the model's residual nMSE {r['residual_nmse_before']:.3g} -> "
                         f"{r['residual_nmse_after']:.3g} on {r['rows']} rows")  # fmt: skip
