"""``racer5 detect``: contacts found in a log from a torque model's residual (docs/contacts.md)."""

from __future__ import annotations

import argparse
import math

from racer5.commands.common import command, emit, options, out_option, path


def register(sub: argparse._SubParsersAction) -> None:
    p = command(sub, "detect", run_detect,
                help="find contacts in a log: a torque model's external-torque estimate against per-joint "
                     "thresholds calibrated on a contact-free log")  # fmt: skip
    p.add_argument("--model", required=True, type=path,
                   help="a checkpoint directory (racer5 train, identify) or a built-in physics model: nominal, "
                        "oracle, rigid-body, identified (fitted on --calibrate), identified-ls")  # fmt: skip
    p.add_argument("--data", required=True, type=path, help="the log to watch (a sweep, or an imported robot log)")
    p.add_argument("--calibrate", required=True, type=path, metavar="CLEAN.h5",
                   help="a contact-free log of the same robot: the thresholds are set on it")  # fmt: skip
    out_option(p, "the detection file: alarm (N, J), tau_external_est (N, J), contacts/* with the truth")
    p.add_argument("--detector", choices=("auto", "residual", "momentum"), default="auto",
                   help="residual: predicted minus measured torque (any model); momentum: the generalised-"
                        "momentum observer (a model with a mass matrix); auto (the default): momentum where "
                        "the model has one")  # fmt: skip
    p.add_argument(
        "--false-alarms",
        type=float,
        default=1.0,
        metavar="PER_10MIN",
        help="the false-alarm rate the thresholds are set to on --calibrate, per 10 minutes (default 1)",
    )
    p.add_argument(
        "--observer-hz",
        type=float,
        default=30.0,
        metavar="HZ",
        help="the momentum observer's bandwidth (default 30 Hz)",
    )
    options(p, "force", "json", json="one JSON object: the thresholds, contacts detected, median delay, ...")


def run_detect(args: argparse.Namespace) -> int:
    from racer5 import api

    result = api.detect(args.model, args.data, args.calibrate, args.out, detector=args.detector,
                        false_alarms=args.false_alarms, observer_hz=args.observer_hz, force=args.force)  # fmt: skip
    s = result.summary()
    lines = [f"wrote {args.out}: {s['detector']} detector of {s['model']}, thresholds "
             + " ".join(f"{t:.2f}" for t in s["thresholds_nm"]) + f" N m (1 false alarm per "
             f"{10 / args.false_alarms:g} min, calibrated on {s['calibration_minutes']:.1f} min); "
             f"alarms on {s['alarm_samples']} samples"]  # fmt: skip
    if "contacts" in s:
        delay = "-" if s["median_delay_s"] is None else f"{1e3 * s['median_delay_s']:.0f} ms"
        if s.get("median_latency_s") is not None:
            delay += f" ({1e3 * s['median_latency_s']:.0f} ms after the truth crossed the threshold)"
        nmse = " ".join("-" if v is None or math.isnan(v) else f"{v:.3f}" for v in s["external_tau_nmse"])
        lines.append(f"truth: {s['detected']} of {s['contacts']} contacts detected, median delay {delay}, "
                     f"{s['false_alarms']} false alarms ({s['false_alarms_per_10min']:.2f} per 10 min); "
                     f"external torque nMSE on contact samples {nmse}")  # fmt: skip
    return emit(args, s, "\n".join(lines))
