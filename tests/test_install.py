"""The installed package is what the tests exercise, and it installs one name: racer5."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path, PurePosixPath

import pytest


def test_tests_import_the_installed_package() -> None:
    """CI sets RACER5_TEST_INSTALLED=1: then every layer must come from site-packages."""
    if os.environ.get("RACER5_TEST_INSTALLED") != "1":
        pytest.skip("an editable install imports the source tree (CI sets RACER5_TEST_INSTALLED=1)")
    from racer5 import acquisition, learn, models, sim

    for module in (sim, acquisition, models, learn):
        assert "site-packages" in str(module.__file__), module.__file__


def test_the_wheel_holds_one_top_level_package(tmp_path) -> None:
    """What pip would install from this tree: only racer5/ (with the assets), whatever the install here."""
    pytest.importorskip("setuptools")
    repo = Path(__file__).resolve().parents[1]
    # built from a copy: a build in the tree leaves build/ and racer5.egg-info/ there, which
    # `python -m pytest` (the current directory on sys.path) would then find as the installed racer5
    source = tmp_path / "src"
    shutil.copytree(repo, source, ignore=shutil.ignore_patterns(
        ".git", ".venv*", "build", "*.egg-info", "__pycache__", ".*_cache", "racer5-demo", "*.h5"))  # fmt: skip
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(tmp_path), str(source)], check=True, capture_output=True)  # fmt: skip
    (wheel,) = tmp_path.glob("racer5-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"racer5"}, sorted(top)
    for module in ("racer5/sim/simulate.py", "racer5/learn/experiments.py", "racer5/assets/racer5.xml",
                   "racer5/acquisition/log.py", "racer5/models/architectures.py", "racer5/cli.py"):  # fmt: skip
        assert module in names, module


def test_only_racer5_is_installed_at_top_level() -> None:
    """No top-level ``sim``, ``models``, ``learn`` or ``acquisition`` to collide with users' code."""
    dist = importlib.metadata.distribution("racer5")
    top_level = (dist.read_text("top_level.txt") or "").split()
    assert top_level in ([], ["racer5"]), top_level
    installed = {PurePosixPath(str(f)).parts[0] for f in dist.files or []}
    # an editable install adds its finder module (__editable___racer5_*_finder.py) beside the package
    ignored = ("..", "__pycache__")
    code = {p for p in installed if p not in ignored and not p.endswith((".dist-info", ".pth"))}
    assert {p for p in code if not p.startswith("__editable__")} <= {"racer5"}, sorted(code)
    for old in ("sim", "models", "learn", "acquisition"):
        assert importlib.util.find_spec(old) is None, f"a top-level {old!r} is importable"


def test_the_version_comes_from_the_package_metadata() -> None:
    import racer5

    assert racer5.__version__ == importlib.metadata.version("racer5") == "0.2.0"


def test_the_public_api_is_racer5_star() -> None:
    import racer5
    from racer5.acquisition.log import read_log
    from racer5.acquisition.runner import run_sweep
    from racer5.learn.checkpoint import TorquePredictor

    assert (racer5.read_log, racer5.run_sweep, racer5.TorquePredictor) == (read_log, run_sweep, TorquePredictor)
    for name in racer5.__all__:
        assert getattr(racer5, name) is not None


def test_the_model_ships_with_the_package() -> None:
    from racer5.sim.robot import asset_path

    assert asset_path("racer5.xml").exists() and asset_path("scene.xml").exists()


def test_console_script_lists_every_command(racer5) -> None:
    out = racer5("--help", check=True).stdout
    for command in ("sweep", "info", "export-mcap", "train", "predict", "compare", "tune", "demo"):
        assert command in out


def test_blas_runs_on_one_thread_unless_the_user_set_a_count(tmp_path) -> None:
    import os
    import subprocess
    import sys

    code = (
        "import numpy, threadpoolctl; from racer5.workers import one_blas_thread; one_blas_thread(); "
        "print([p['num_threads'] for p in threadpoolctl.threadpool_info() if p['user_api'] == 'blas'])"
    )
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    plain = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert set(eval(plain.stdout)) == {1}
    told = subprocess.run([sys.executable, "-c", code], env={**env, "OPENBLAS_NUM_THREADS": "2"},
                          capture_output=True, text=True, check=True)  # fmt: skip
    assert set(eval(told.stdout)) == {2}
