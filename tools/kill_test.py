"""kill -9 at random moments, then the same command again: is the result identical, is nothing left?

For each command (sweep with 2 workers, train, tune with 2 workers, export-mcap), run it once
cleanly for the reference, then N times: start it, SIGKILL its whole process group at a random
moment of its run, run it again the way a user would (sweep ``--resume``, the others as they
were, with ``--force`` where the output exists), and compare with the reference:

* sweep: every dataset and attribute of the log equal (``created`` aside);
* train: the checkpoint's weights and metrics equal (same seed, same split);
* tune: the study holds exactly the trials asked for, none left RUNNING, each number once;
* export-mcap: the MCAP file byte for byte.

Also: no ``.tmp-PID`` file or ``.parts`` directory left behind. ``--parent`` kills only the
command's own process, as the out-of-memory killer or a user's ``kill -9 PID`` does: its worker
processes must die with it, or the rerun finds the output locked. On demand, never in CI (CI runs
one kill per command in the tests).
Run: ``python tools/kill_test.py [--parent] [KILLS_PER_COMMAND [COMMAND...]]``.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np

RACER5 = str(Path(sys.executable).with_name("racer5"))


def run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([RACER5, *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def killed(args: list[str], cwd: Path, after: float, group: bool = True) -> bool:
    """Start the command, SIGKILL its process group (``group``) or its own process ``after`` s later;
    True if it was still running."""
    proc = subprocess.Popen([RACER5, *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # fmt: skip
    try:
        proc.wait(timeout=after)
        return False
    except subprocess.TimeoutExpired:
        if group:
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        return True


def same_log(a: Path, b: Path) -> bool:
    with h5py.File(a) as fa, h5py.File(b) as fb:
        names: list[str] = []
        fa.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        other: list[str] = []
        fb.visititems(lambda n, o: other.append(n) if isinstance(o, h5py.Dataset) else None)
        if sorted(names) != sorted(other):
            return False
        attrs = {k: v for k, v in fa.attrs.items() if k != "created"}
        attrs_b = {k: v for k, v in fb.attrs.items() if k != "created"}
        return (
            all(np.array_equal(fa[n][()], fb[n][()]) for n in names)
            and attrs.keys() == attrs_b.keys()
            and all(np.array_equal(attrs[k], attrs_b[k]) for k in attrs)
        )


def same_checkpoint(a: Path, b: Path) -> bool:
    import torch

    pa = torch.load(a / "model.pt", weights_only=True)
    pb = torch.load(b / "model.pt", weights_only=True)
    weights = all(torch.equal(pa["state_dict"][k], pb["state_dict"][k]) for k in pa["state_dict"])
    drop = ("train_seconds", "epoch_seconds")
    ma = {k: v for k, v in pa["metrics"].items() if k not in drop}
    mb = {k: v for k, v in pb["metrics"].items() if k not in drop}
    return weights and json.dumps(ma, sort_keys=True) == json.dumps(mb, sort_keys=True)


def study_whole(out: Path, wanted: int) -> bool:
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    from optuna.trial import TrialState

    storage = JournalStorage(JournalFileBackend(str(out / "study.journal")))
    study = optuna.load_study(study_name="racer5-single", storage=storage)
    trials = study.get_trials(deepcopy=False)
    finished = [t for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    running = [t for t in trials if t.state == TrialState.RUNNING]
    return len(finished) == wanted and not running and sorted(t.number for t in trials) == list(range(len(trials)))


def leftovers(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if ".tmp-" in p.name or p.name.endswith(".parts"))


def main() -> None:
    argv = [a for a in sys.argv[1:] if a != "--parent"]
    group = "--parent" not in sys.argv[1:]
    kills = int(argv[0]) if argv else 20
    only = set(argv[1:])  # command names, default all
    rng = random.Random(0)
    root = Path(tempfile.mkdtemp(prefix="racer5-kill-"))
    data = root / "data.h5"
    assert run(["sweep", "--preset", "smoke", "--out", str(data), "--quiet"], root).returncode == 0
    Check = Callable[[Path, Path], bool]
    commands: dict[str, tuple[list[str], str, list[str], Check]] = {
        "sweep": (["sweep", "--preset", "demo", "--workers", "2", "--quiet", "--out", "{out}"], "s.h5", ["--resume"],
                  same_log),
        "train": (["train", "--data", str(data), "--arch", "cascade", "--epochs", "6", "--out", "{out}"], "m",
                  ["--force"], same_checkpoint),
        "tune": (["tune", "--data", str(data), "--trials", "4", "--epochs", "2", "--workers", "2", "--out", "{out}"],
                 "t", [], lambda out, ref: study_whole(out, 4)),
        "export-mcap": (["export-mcap", str(data), "{out}"], "x.mcap", ["--force"],
                        lambda out, ref: out.read_bytes() == ref.read_bytes()),
    }  # fmt: skip
    summary = {}
    for name, (template, target, again, check) in commands.items():
        if only and name not in only:
            continue
        ref_dir = root / f"{name}-ref"
        ref_dir.mkdir()
        ref = ref_dir / target
        t0 = time.perf_counter()
        assert run([a.format(out=ref) for a in template], ref_dir).returncode == 0, name
        duration = time.perf_counter() - t0
        ok = landed = 0
        failures = []
        for k in range(kills):
            work = root / f"{name}-{k}"
            work.mkdir()
            out = work / target
            args = [a.format(out=out) for a in template]
            if killed(args, work, rng.uniform(0.05, 0.95) * duration, group):
                landed += 1
            extra = again if (out.exists() or (work / (target + ".parts")).exists()) else []
            if name == "sweep" and not (work / (target + ".parts")).exists():
                extra = ["--force"] if out.exists() else []
            r = run(args + extra, work)
            good = r.returncode == 0 and check(out, ref) and not leftovers(work)
            ok += good
            if not good:
                failures.append(f"kill {k}: rc {r.returncode} {r.stderr.strip()[-200:]} leftovers {leftovers(work)}")
            shutil.rmtree(work)
        summary[name] = {"kills": kills, "landed_mid_run": landed, "identical_after_rerun": ok, "failures": failures,
                         "run_seconds": round(duration, 1)}  # fmt: skip
        print(f"{name:12s} {landed}/{kills} kills landed mid-run; {ok}/{kills} reruns identical, nothing left behind")
        for f in failures:
            print("   ", f)
    print(json.dumps({"benchmark": "kill_test", **summary}))
    shutil.rmtree(root)


if __name__ == "__main__":
    main()
