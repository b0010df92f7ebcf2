"""Identification: ``racer5 identify`` on a log, the physically consistent fit beside the least squares.

Both fit the same 12,000 evenly spaced rows of the log (computing the regressor on them is most of
the least squares' time); the consistent fit adds its Gram reduction, the friction grid searches
and the L-BFGS-B rounds (:mod:`racer5.learn.identification`). Target (issue 24): the consistent fit
on the demo log <= 30 s on 2 cores.

Run: ``python benchmarks/identify.py [LOG]`` (default: a demo sweep made in a temporary directory,
about a minute).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
from _common import interleaved_medians, report

from racer5.learn.data import load_dataset
from racer5.learn.physics import _IDENTIFIED, identify_rows, identify_rows_least_squares


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        if len(sys.argv) > 1:
            log = Path(sys.argv[1])
        else:
            from racer5.acquisition.config import load_config
            from racer5.acquisition.runner import run_sweep

            log = Path(tmp) / "demo.h5"
            run_sweep(load_config(preset="demo"), log, workers=2, progress=False)
        data = load_dataset(str(log))
        rows = np.arange(len(data))

        def fit(kind):  # uncached: each repeat fits again
            def run() -> None:
                _IDENTIFIED.clear()
                (identify_rows if kind == "consistent" else identify_rows_least_squares)(data, rows)

            return run

        times = interleaved_medians({"consistent": fit("consistent"), "least_squares": fit("ls")}, repeat=3)
        model = identify_rows(data, rows)
        report(
            "identify",
            {
                "samples": len(data),
                "rows_fitted": model.fit["rows"],
                "consistent_seconds": times["consistent"],
                "least_squares_seconds": times["least_squares"],
                "consistent_over_least_squares": times["consistent"] / times["least_squares"],
                "iterations": model.fit["iterations"],
            },
        )


if __name__ == "__main__":
    main()
