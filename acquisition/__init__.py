"""The paper's acquisition protocol on the simulated robot, and the HDF5 log format.

>>> from acquisition import load_config, run_sweep, read_log
"""

from racer5.acquisition.config import PRESETS, SweepConfig, load_config
from racer5.acquisition.log import SCHEMA_VERSION, Log, LogError, read_log
from racer5.acquisition.protocol import plan_sweep
from racer5.acquisition.runner import SweepError, run_sweep

__all__ = [
    "PRESETS",
    "SCHEMA_VERSION",
    "Log",
    "LogError",
    "SweepConfig",
    "SweepError",
    "load_config",
    "plan_sweep",
    "read_log",
    "run_sweep",
]
