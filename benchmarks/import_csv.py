"""Import throughput: ``racer5 import`` of a 1M-row CSV beside pandas reading the same file.

The CSV is what a real 7-joint arm's export looks like: time, a trajectory column, position,
velocity and effort per joint (23 columns, 9 significant digits), 10 trajectories of 100k rows
at 1 kHz. The import reads it, checks time and NaNs per trajectory, derives qdd through the
zero-phase filter and writes the log; the baseline is ``pandas.read_csv`` of the file alone
(the floor: every import must parse the text). Target (issue 10): under 10 s on these machines.

Run: ``python benchmarks/import_csv.py [ROWS]`` (default 1,000,000).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from _common import interleaved_medians, report

from racer5.acquisition.importer import ImportConfig, import_logs


def make_csv(path: Path, rows: int, joints: int = 7, trajectories: int = 10) -> None:
    rng = np.random.default_rng(0)
    n = rows // trajectories
    t = np.arange(n) * 1e-3
    blocks = []
    for k in range(trajectories):
        w = rng.uniform(0.5, 5.0, joints)
        q = rng.uniform(0.2, 1.0, joints) * np.sin(w * t[:, None] + rng.uniform(0, 6, joints))
        qd = np.gradient(q, t, axis=0)
        tau = 20 * q + 2 * qd + rng.normal(0, 0.1, q.shape)
        blocks.append(np.concatenate([t[:, None], np.full((n, 1), k), q, qd, tau], axis=1))
    names = ["time", "traj", *[f"{c}_{j}" for c in ("pos", "vel", "effort") for j in range(1, joints + 1)]]
    pd.DataFrame(np.concatenate(blocks), columns=names).to_csv(path, index=False, float_format="%.9g")


def main() -> None:
    rows = int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "arm.csv"
        make_csv(src, rows)
        out = Path(tmp) / "arm.h5"
        config = ImportConfig(mapping={"episode": "traj"})

        def run_import() -> None:
            out.unlink(missing_ok=True)
            import_logs([src], out, config, log=lambda line: None)

        times = interleaved_medians({"import": run_import, "read_csv": lambda: pd.read_csv(src)}, repeat=3)
        report(
            "import_csv",
            {
                "rows": rows,
                "csv_megabytes": round(src.stat().st_size / 1e6, 1),
                "import_seconds": times["import"],
                "read_csv_seconds": times["read_csv"],
                "import_over_read_csv": times["import"] / times["read_csv"],
                "rows_per_second": rows / times["import"],
            },
        )


if __name__ == "__main__":
    main()
