"""Kept for callers of racer5 0.1/0.2 that import ``racer5.sim.config``: the one config system is
``racer5.config`` (shared by sweeps, training and tuning)."""

from racer5.config import (  # noqa: F401
    JOINT_NAMES,
    NJ,
    ConfigError,
    JointVector,
    check_joint_range,
    check_range,
    from_mapping,
    qualify,
    to_mapping,
)
