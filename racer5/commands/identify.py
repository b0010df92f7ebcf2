"""``racer5 identify``: a physics model fitted on a log, saved as a checkpoint, its parameters beside the truth."""

from __future__ import annotations

import argparse
from typing import Any

from racer5.commands.common import command, emit, options, out_option, path


def register(sub: argparse._SubParsersAction) -> None:
    what = "fit the physically consistent model (or least squares) on a log, save it, print its parameters"
    p = command(sub, "identify", run_identify, help=what)
    p.add_argument("log", nargs="+", type=path, metavar="LOG", help="log file(s) or shard directory to fit on")
    out_option(p, "checkpoint directory (physics.json), for predict --model, sweep --feedforward",
               marker="physics.json")  # fmt: skip
    p.add_argument("--model", default="identified", choices=("identified", "identified-ls"),
                   help="identified: physically consistent (default); identified-ls: least squares")  # fmt: skip
    options(p, "json", "force", json="one JSON object on stdout: the parameters and the truth",
            force="overwrite a checkpoint already in --out")  # fmt: skip


def _f(v: Any, spec: str = ".3g") -> str:
    return "-" if v is None else format(v, spec)


def _links(r: dict[str, Any]) -> list[str]:
    truth = r["truth"]
    head = "link   mass kg (true)       error %   CoM mm (true)                         error mm  physical"
    lines = [
        "links (each with the bodies welded to it):",
        "  " + (head if truth else "link   mass kg   CoM mm   physical"),
    ]
    for link in r["links"]:
        com = link["com_m"]
        com_mm = "-" if com is None else " ".join(f"{1e3 * c:7.1f}" for c in com)
        if truth:
            true_mm = " ".join(f"{1e3 * c:6.1f}" for c in link["true_com_m"])
            lines.append(f"  {link['link']:6} {link['mass_kg']:6.3f} ({link['true_mass_kg']:6.3f})  "
                         f"{link['mass_error_pct']:+7.1f}   {com_mm} ({true_mm})  {_f(link['com_error_mm'], '8.1f')}  "
                         f"{'yes' if link['physical'] else 'NO'}")  # fmt: skip
        else:
            lines.append(f"  {link['link']:6} {link['mass_kg']:6.3f}  {com_mm}  {'yes' if link['physical'] else 'NO'}")
    return lines


def _friction(r: dict[str, Any]) -> list[str]:
    ident, true = r["friction"]["identified"], r["friction"].get("true")
    keys = [k for k in ("coulomb_positive", "coulomb_negative", "viscous", "deadzone_threshold", "stribeck_positive",
                        "stribeck_negative", "offset") if k in ident]  # fmt: skip
    lines = ["friction per joint (identified" + (" / true)" if true else ")") + ":"]
    for j in range(len(ident["viscous"])):
        cells = []
        for k in keys:
            t = None if true is None else true.get(k)
            cells.append(f"{k} {ident[k][j]:.3g}" + (f" / {t[j]:.3g}" if t is not None else ""))
        if "coulomb_plus_deadzone_positive" in ident or true is not None:
            both = ident.get("coulomb_plus_deadzone_positive", ident["coulomb_positive"])[j]
            cells.append(f"Coulomb+deadzone {both:.3g}"
                         + (f" / {true['coulomb_plus_deadzone_positive'][j]:.3g}" if true else ""))  # fmt: skip
        lines.append(f"  joint {j + 1}: " + ", ".join(cells))
    return lines


def report_text(r: dict[str, Any]) -> str:
    lines = [f"{r['model']} on {r['samples']} samples" + (f", saved {r['out']}" if r.get("out") else "")]
    fit = r.get("fit")
    if fit:
        lines[0] += f" ({fit['rows']} rows fitted in {fit['seconds']:.1f} s, {fit['iterations']} iterations"
        if fit.get("prior_weight_per_residual") is not None:  # the prior falls with the data's robot time
            robot = fit.get("robot_seconds")
            lines[0] += f"; prior weight {fit['prior_weight_per_residual']:.3g}" + (
                f" for {robot:.3g} s of data" if robot else ""
            )
        lines[0] += ")"
    lines += _links(r)
    rotors = "rotor inertia kg m^2: " + ", ".join(_f(v) for v in r["rotor_inertia"])
    if r["truth"]:
        rotors += " (true " + ", ".join(_f(v) for v in r["true_rotor_inertia"]) + ")"
    lines.append(rotors)
    bases = r["base_parameters"]
    error = f", median error {r['base_error_median_pct']:.1f}%" if r["truth"] else ""
    lines.append(f"base parameters: {len(bases)}{error} (--json lists each)")
    lines += _friction(r)
    missing = r.get("unidentified")
    if missing is not None:
        tail = "; not by this log (kept at the prior, the CAD-like start model):" if missing else ""
        lines.append(f"identified {r['rank']} of {len(bases)} base combinations{tail}")
        lines += [f"  {m}" for m in missing]
    if not r["truth"]:
        lines.append("(the log has no truth: an imported log)")
    return "\n".join(lines)


def run_identify(args: argparse.Namespace) -> int:
    from racer5 import api

    report = api.identify(args.log, args.out, model=args.model, force=args.force)
    return emit(args, report, lambda: report_text(report))
