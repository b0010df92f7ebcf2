"""Shared fixtures: small sweeps made once per test session (nothing downloads)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

# Offscreen rendering (racer5 replay) without a display: set before anything imports mujoco.
if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("MUJOCO_GL", "egl")

from racer5.acquisition.config import load_config
from racer5.acquisition.runner import run_sweep
from racer5.workers import one_blas_thread

one_blas_thread()  # as the command line does: the tests' in-process fits on one BLAS thread each


def _stat(pid: int) -> list[str]:
    """The fields of ``/proc/PID/stat`` after the name (which may hold spaces): [0] is the state,
    [19] the start time in clock ticks since boot. OSError where the process is gone."""
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def _child_pids(pid: int, running: bytes | None = None, min_age: float = 0.0) -> list[int]:
    """Live child processes of ``pid`` (Linux /proc), only those whose command line holds ``running``
    and that have been alive for ``min_age`` seconds.

    ``min_age`` tells a worker (a fork that keeps its parent's command line) from a child that
    ``subprocess`` starts (glfw's version probe at ``import mujoco``, h5py's ``uname -p``): that
    one shows its parent's command line too, for the moment between its fork and its exec.
    """
    try:
        children = [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []
    out = []
    for c in children:
        try:
            cmdline = Path(f"/proc/{c}/cmdline").read_bytes()
            started = int(_stat(c)[19])
            uptime = float(Path("/proc/uptime").read_text().split()[0])
        except (OSError, IndexError, ValueError):
            continue
        if running is not None and running not in cmdline:
            continue
        if uptime - started / os.sysconf("SC_CLK_TCK") < min_age:
            continue
        try:  # it may have exec'd since (or ended: a zombie's command line is empty)
            if running is not None and running not in Path(f"/proc/{c}/cmdline").read_bytes():
                continue
        except OSError:
            continue
        out.append(c)
    return out


@pytest.fixture(scope="session")
def child_pids():
    """``child_pids(pid, running=None, min_age=0.0)``: the worker processes a test is about to kill."""
    return _child_pids


def _gone(pid: int, within: float) -> bool:
    """Whether process ``pid`` is dead (gone, or a zombie not yet reaped) within ``within`` seconds."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        try:
            state = _stat(pid)[0]
        except (OSError, IndexError):
            return True
        if state == "Z":
            return True
        time.sleep(0.02)
    return False


@pytest.fixture
def gone():
    """``gone(pid, within)``: whether the process has died within ``within`` seconds (Linux /proc)."""
    return _gone


@pytest.fixture(scope="session")
def byo():
    """tests/byo.py: real-looking logs of the test arms (tests/assets), loaded by path (with
    --import-mode=importlib tests/ is not on sys.path, and putting it there would make tests/sim
    importable as ``sim``)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("racer5_tests_byo", Path(__file__).parent / "byo.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def smoke_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke preset, closed loop: a few thousand samples with every effect on."""
    out = tmp_path_factory.mktemp("logs") / "smoke.h5"
    run_sweep(load_config(preset="smoke"), out, progress=False)
    return out


@pytest.fixture(scope="session")
def contact_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke preset pushed by force pulses (``[contacts]``, 60 a minute: about ten of them)."""
    out = tmp_path_factory.mktemp("logs") / "smoke-contacts.h5"
    run_sweep(load_config(preset="smoke", contacts={"enabled": True, "rate_per_min": 60.0}), out, progress=False)
    return out


@pytest.fixture(scope="session")
def smoke_ideal_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("logs") / "smoke-ideal.h5"
    run_sweep(load_config(preset="smoke", mode="ideal"), out, progress=False)
    return out


@pytest.fixture(scope="session")
def demo_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The demo preset, closed loop (about 234k samples, a few seconds on 2 workers): the
    experiment-fidelity targets are stated on it."""
    out = tmp_path_factory.mktemp("logs") / "demo.h5"
    run_sweep(load_config(preset="demo"), out, workers=2, progress=False)
    return out


REGRESSION_SWEEP = {"preset": "smoke", "speed_levels": [0.1, 0.2, 0.3], "configurations": 2, "seed": 3}


@pytest.fixture(scope="session")
def regression_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """About 16k closed-loop samples; the CI regression on simulated truth trains on it."""
    out = tmp_path_factory.mktemp("logs") / "regression.h5"
    run_sweep(load_config(**REGRESSION_SWEEP), out, progress=False)
    return out


@pytest.fixture(scope="session")
def regression_offset_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The regression sweep's grid offset by half a step, with a new seed: the other-sweep test."""
    from racer5.acquisition.config import offset_grid

    out = tmp_path_factory.mktemp("logs") / "regression-offset.h5"
    run_sweep(offset_grid(load_config(**REGRESSION_SWEEP)), out, progress=False)
    return out


@pytest.fixture
def synthetic_log(tmp_path: Path):
    """Factory: a tiny log in the racer5 format, optionally broken in a named way."""
    import json

    import numpy as np

    from racer5.acquisition.config import SweepConfig
    from racer5.acquisition.log import JOINT_CHANNELS, root_attributes, write_log
    from racer5.sim.robot import model_xml

    def make(name: str = "synthetic.h5", n: int = 600, episodes: int = 6, edit=None) -> Path:
        rng = np.random.default_rng(0)
        columns = {c: rng.normal(size=(n, 6)) for c in JOINT_CHANNELS}
        columns["time"] = np.arange(n) * 0.002
        columns["episode"] = np.repeat(np.arange(episodes), n // episodes).astype(np.int32)
        columns["segment"] = columns["episode"].copy()
        columns["moving_joint"] = np.zeros(n, np.int8)
        columns["speed_level"] = np.zeros(n, np.int8)
        columns["truth/saturated"] = np.zeros((n, 6), np.uint8)
        attrs = root_attributes(SweepConfig().to_json(), model_xml(), 0)
        if edit:
            edit(columns, attrs)
        path = tmp_path / name
        write_log(path, attrs, columns, {"index": np.arange(episodes)}, compress=False)
        _ = json
        return path

    return make


@pytest.fixture(scope="session")
def racer5_exe() -> Path:
    """The installed console script (beside this interpreter)."""
    import sys

    return Path(sys.executable).with_name("racer5")


@pytest.fixture(scope="session")
def racer5(racer5_exe: Path):
    """Run ``racer5 ARGS...`` as a user would; returns the CompletedProcess (text output)."""
    import subprocess

    def run(*args: str, **kw) -> subprocess.CompletedProcess:
        return subprocess.run([str(racer5_exe), *args], capture_output=True, text=True, **kw)

    return run
