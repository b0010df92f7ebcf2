"""Cost as the work grows: sweep and train the smoke, demo and paper presets; time and peak memory.

Each step runs as its own process (the installed ``racer5`` command, as a user runs it), under a
small wrapper that reports the largest resident set of the process and its workers
(``RUSAGE_CHILDREN``). Per preset: ``racer5 sweep --workers 2`` and ``racer5 train --arch
cascade --epochs E`` (the cascade is the paper's best network). Writes a JSON line and
``docs/scaling.png`` (time and memory against samples, log-log).

Run: ``python benchmarks/scaling.py [--presets smoke demo paper] [--epochs 2] [--dir DIR]``.
The paper preset needs about 15 GB of disk while it runs, 3.3 GB of memory per sweep worker and
1.8 GB to train.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_WRAPPER = """
import resource, subprocess, sys, time
t = time.perf_counter()
rc = subprocess.call(sys.argv[1:], stdout=subprocess.DEVNULL)
wall = time.perf_counter() - t
print(rc, wall, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024)
"""


def measured(cmd: list[str]) -> tuple[float, int]:
    """Wall seconds and peak RSS (bytes, the largest of the process and its workers) of ``cmd``."""
    out = subprocess.run([sys.executable, "-c", _WRAPPER, *cmd], capture_output=True, text=True, check=True)
    rc, wall, peak = out.stdout.split()
    if int(rc) != 0:
        raise SystemExit(f"{' '.join(cmd)} failed (exit {rc})")
    return float(wall), int(peak)


def samples(log: Path) -> int:
    import h5py

    with h5py.File(log) as f:
        return int(f.attrs["n_samples"])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--presets", nargs="+", default=["smoke", "demo", "paper"])
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--dir", type=Path, help="where the logs go (default: a temporary directory, removed)")
    parser.add_argument("--plot", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "scaling.png")
    args = parser.parse_args()
    racer5 = shutil.which("racer5") or str(Path(sys.executable).with_name("racer5"))
    work = args.dir or Path(tempfile.mkdtemp(prefix="racer5-scaling-"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    try:
        for preset in args.presets:
            log = work / f"{preset}.h5"
            sweep_s, sweep_peak = measured([racer5, "sweep", "--preset", preset, "--workers", "2", "--out", str(log),
                                            "--force", "--quiet"])  # fmt: skip
            n = samples(log)
            size = log.stat().st_size
            train_s, train_peak = measured([racer5, "train", "--data", str(log), "--arch", "cascade", "--epochs",
                                            str(args.epochs), "--out", str(work / f"model-{preset}"), "--force",
                                            "--quiet"])  # fmt: skip
            row = {"preset": preset, "samples": n, "log_bytes": size, "sweep_s": sweep_s,
                   "sweep_peak_bytes": sweep_peak, "train_s": train_s, "train_peak_bytes": train_peak,
                   "epochs": args.epochs}  # fmt: skip
            rows.append(row)
            print(f"{preset:6s} {n:>10,d} samples  log {size / 1e9:6.2f} GB  sweep {sweep_s:7.1f} s "
                  f"{sweep_peak / 1e9:5.2f} GB peak  train({args.epochs} ep) {train_s:7.1f} s "
                  f"{train_peak / 1e9:5.2f} GB peak", flush=True)  # fmt: skip
            if preset != args.presets[-1] and args.dir is None:
                log.unlink()
    finally:
        if args.dir is None:
            shutil.rmtree(work, ignore_errors=True)
    _plot(rows, args.plot)
    print(json.dumps({"benchmark": "scaling", "rows": rows, "cpus": os.cpu_count(), "date": time.strftime("%F")}))


def _plot(rows: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["samples"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.loglog(n, [r["sweep_s"] for r in rows], "o-", label="sweep, 2 workers")
    a.loglog(n, [r["train_s"] for r in rows], "s-", label=f"train cascade, {rows[0]['epochs']} epochs")
    a.set_xlabel("samples")
    a.set_ylabel("wall time, s")
    a.legend()
    a.grid(True, which="both", alpha=0.3)
    b.loglog(n, [r["sweep_peak_bytes"] / 1e9 for r in rows], "o-", label="sweep (largest process)")
    b.loglog(n, [r["train_peak_bytes"] / 1e9 for r in rows], "s-", label="train")
    b.set_xlabel("samples")
    b.set_ylabel("peak resident memory, GB")
    b.legend()
    b.grid(True, which="both", alpha=0.3)
    fig.suptitle("Cost against samples (smoke, demo, paper presets; 2 cores)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main()
