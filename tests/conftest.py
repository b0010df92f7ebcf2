"""Shared fixtures: small sweeps made once per test session (nothing downloads)."""

from __future__ import annotations

from pathlib import Path

import pytest

from acquisition.config import load_config
from acquisition.runner import run_sweep


@pytest.fixture(scope="session")
def smoke_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke preset, closed loop: a few thousand samples with every effect on."""
    out = tmp_path_factory.mktemp("logs") / "smoke.h5"
    run_sweep(load_config(preset="smoke"), out, progress=False)
    return out


@pytest.fixture(scope="session")
def smoke_ideal_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("logs") / "smoke-ideal.h5"
    run_sweep(load_config(preset="smoke", mode="ideal"), out, progress=False)
    return out
