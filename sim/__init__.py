"""The simulated Racer-5: model, rigid-body ground truth, non-ideal effects, data makers.

>>> from racer5.sim import Simulator, Reference
"""

from racer5.config import ConfigError
from racer5.sim.dynamics import RigidBodyModel, RigidBodyTorques
from racer5.sim.effects import DeadzoneConfig, EffectsConfig, FrictionConfig, SaturationConfig, SensorConfig
from racer5.sim.robot import (
    DEFAULT_JOINT_GROUPS,
    HOME_QPOS,
    JOINT_NAMES,
    Racer5,
    SimulationDiverged,
    load_model,
    model_xml,
)
from racer5.sim.simulate import TRUTH_PARTS, ControllerConfig, Record, Reference, Simulator

__all__ = [
    "DEFAULT_JOINT_GROUPS",
    "HOME_QPOS",
    "JOINT_NAMES",
    "TRUTH_PARTS",
    "ConfigError",
    "ControllerConfig",
    "DeadzoneConfig",
    "EffectsConfig",
    "FrictionConfig",
    "Racer5",
    "Record",
    "Reference",
    "RigidBodyModel",
    "RigidBodyTorques",
    "SaturationConfig",
    "SensorConfig",
    "SimulationDiverged",
    "Simulator",
    "load_model",
    "model_xml",
]
