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
