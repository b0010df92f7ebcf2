"""The paper's acquisition protocol on the simulated robot, and the HDF5 log format.

>>> from racer5.acquisition import load_config, run_sweep, read_log

Names are imported on first use, so that the command line can read the sweep's named choices
(:mod:`racer5.acquisition.presets`) without compiling the simulator.
"""

from __future__ import annotations

from typing import Any

from racer5.lazy import export as _export

_EXPORTS = {
    "PRESETS": "racer5.acquisition.presets",
    "SCHEMA_VERSION": "racer5.acquisition.log",
    "Log": "racer5.acquisition.log",
    "LogError": "racer5.acquisition.log",
    "SweepConfig": "racer5.acquisition.config",
    "SweepError": "racer5.acquisition.runner",
    "load_config": "racer5.acquisition.config",
    "plan_sweep": "racer5.acquisition.protocol",
    "read_log": "racer5.acquisition.log",
    "run_sweep": "racer5.acquisition.runner",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    return _export(__name__, _EXPORTS, name)
