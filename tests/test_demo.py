"""The README's main job, end to end on the smoke preset."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path: Path, racer5) -> None:
    r = racer5("demo", "--preset", "smoke", "--epochs", "1", "--out", str(tmp_path / "demo"), "--workers", "1")
    assert r.returncode == 0, r.stderr
    report = (tmp_path / "demo" / "report.md").read_text()
    assert "Table 2" in report and "cascade-scaled" in report and "actual_vs_predicted.png" in report
    for test in ("offset grid", "excitation", "payload 2 kg", "unseen speeds", "unseen configurations"):
        assert f"### {test} (" in report, test
    assert "On data the models never saw" in report and "generalisation.png" in report
    assert "## The test battery" in report and "| oracle |" in report
    assert "## Contact detection: a small version" in report and (tmp_path / "demo" / "contact_example.png").exists()
    again = racer5("demo", "--preset", "smoke", "--epochs", "1", "--out", str(tmp_path / "demo"))
    assert again.returncode == 2 and "--force" in again.stderr


@pytest.mark.parametrize("preset", ["smoke", "demo"])
def test_the_contact_sections_sweep_plans_on_every_demo_preset(preset: str) -> None:
    """The demo's contact sweep on its own preset (the end-to-end test runs smoke only: a 40 s budget
    below the demo preset's 49 s pick-place episode once failed the README's command 1 there)."""
    from racer5.acquisition.config import load_config
    from racer5.acquisition.protocol import plan_sweep
    from racer5.demo import contact_config
    from racer5.learn.battery import battery_configs

    short = contact_config(battery_configs(load_config(preset=preset))["pick-place"])
    plan = plan_sweep(short, short.robot_limits())
    seconds = sum(e.n_samples for e in plan.episodes) * short.sample_period
    assert len(plan.episodes) == 1 and 15 < seconds < 45, seconds
