"""``racer5 info``: what a log holds, in numbers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from racer5.acquisition.log import read_log

RANGES = ("q", "qd", "qdd", "tau")


def describe(path: str | Path) -> dict[str, Any]:
    log = read_log(path, channels=[*RANGES, "truth/tau"])
    names = json.loads(log.attrs["joint_names"])
    config = log.config
    t = log["time"]
    info: dict[str, Any] = {
        "path": str(path),
        "samples": len(log),
        "duration_s": float(len(log) * log.attrs["sample_period"]),
        "episodes": len(np.unique(log["episode"])),
        "segments": len(np.unique(log["segment"])),
        "time_span_s": [float(t.min()), float(t.max())] if len(t) else [0.0, 0.0],
        "protocol": log.attrs["protocol"],
        "mode": log.attrs["mode"],
        "seed": log.attrs["seed"],
        "joint_groups": json.loads(log.attrs["joint_groups"]),
        "speed_levels": config.get("speed_levels"),
        "payload_kg": config.get("payload_kg"),
        "moving_fraction": float(np.mean(log["moving_joint"] != -1)) if len(log) else 0.0,
        "ranges": {
            c: {n: [float(log[c][:, i].min()), float(log[c][:, i].max())] for i, n in enumerate(names)} for c in RANGES
        },
        "provenance": {
            k: log.attrs.get(k) for k in ("schema_version", "racer5_version", "mujoco_version", "created", "sweep_id")
        },
        "config": config,
    }
    return info


def format_description(info: dict[str, Any]) -> str:
    units = {"q": "rad", "qd": "rad/s", "qdd": "rad/s^2", "tau": "N m"}
    lines = [
        f"{info['path']}",
        f"  {info['samples']} samples, {info['duration_s']:.1f} s of robot time, "
        f"{info['episodes']} episodes, {info['segments']} segments",
        f"  protocol {info['protocol']}, mode {info['mode']}, seed {info['seed']}, "
        f"payload {info['payload_kg']} kg, speed levels {info['speed_levels']}",
        f"  joint groups {info['joint_groups']}; a joint moves in {100 * info['moving_fraction']:.0f}% of samples",
        "  measured ranges (min .. max):",
    ]
    names = list(info["ranges"]["q"])
    lines.append("    " + " " * 14 + "".join(f"{n:>22s}" for n in names))
    for c in RANGES:
        row = "".join(f"{lo:>10.3g} .. {hi:<8.3g}" for lo, hi in info["ranges"][c].values())
        lines.append(f"    {c:4s} {units[c]:9s}{row}")
    cfg = info["config"]
    if cfg.get("protocol") == "grid" and "grid" in cfg:
        grid = ", ".join(f"{n} {g['initial']:g}..{g['final']:g} step {g['step']:g}" for n, g in cfg["grid"].items())
        lines.append(f"  grid (deg): {grid}")
    ctrl = cfg["controller"]
    effects = ", ".join(k for k, v in cfg["effects"].items() if v.get("enabled")) or "none"
    lines.append(
        f"  controller: {ctrl['bandwidth_hz']:g} Hz PD, nominal masses x{ctrl['nominal_mass_scale']:g}; "
        f"effects on: {effects} (the whole configuration: --json)"
    )
    prov = info["provenance"]
    lines.append(
        "  provenance: schema {schema_version}, racer5 {racer5_version}, MuJoCo {mujoco_version}, "
        "created {created}, sweep {sweep_id}".format(**prov)
    )
    return "\n".join(lines)
