"""``racer5 adapt``: an unknown payload found from 30 s of excitation, timed and checked against the truth.

A smoke excitation without a payload identifies the arm (``racer5 identify``'s model, saved as a
checkpoint); 30 s of excitation with a 2 kg payload at (20, 0, 60) mm with a full inertia is the short
log. Timed: the whole :func:`racer5.learn.adapt.adapt_model` (loading the model and the log, the
model's prediction, the payload's regressor, both fits, writing the adapted checkpoint) and the fit
alone. Target (issue 24): adapt <= 10 s on 2 cores; mass within 5 %, centre of mass within 1 cm.

Run: ``python benchmarks/adapt.py`` (two smoke sweeps and an identification first, about a minute).
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from _common import interleaved_medians, report

from racer5 import api
from racer5.acquisition.config import load_config
from racer5.acquisition.runner import run_sweep

TRUE_COM = np.array([0.02, 0.0, 0.06])


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        train = load_config(preset="smoke", protocol="excitation", seed=5)
        run_sweep(replace(train, excitation=replace(train.excitation, episodes=12)), tmp_path / "train.h5",
                  progress=False)  # fmt: skip
        api.identify(tmp_path / "train.h5", tmp_path / "identified")
        loaded = load_config(preset="smoke", protocol="excitation", payload_kg=2.0, payload_com_m=list(TRUE_COM),
                             payload_inertia=[0.004, 0.005, 0.003, 0.0, 0.0, 0.0])  # fmt: skip
        run_sweep(replace(loaded, excitation=replace(loaded.excitation, episodes=3)), tmp_path / "short.h5",
                  progress=False)  # fmt: skip
        out = tmp_path / "adapted"

        def adapt() -> None:
            shutil.rmtree(out, ignore_errors=True)
            api.adapt(tmp_path / "identified", tmp_path / "short.h5", out)

        times = interleaved_medians({"adapt": adapt}, repeat=3)
        r = api.adapt(tmp_path / "identified", tmp_path / "short.h5", out, force=True)
        report(
            "adapt",
            {
                "adapt_seconds": times["adapt"],
                "rows": r["rows"],
                "mass_error_percent": 100 * (r["payload_mass_kg"] - 2.0) / 2.0,
                "com_error_mm": 1e3 * float(np.linalg.norm(np.array(r["payload_com_m"]) - TRUE_COM)),
                "residual_nmse_before": r["residual_nmse_before"],
                "residual_nmse_after": r["residual_nmse_after"],
            },
        )


if __name__ == "__main__":
    main()
