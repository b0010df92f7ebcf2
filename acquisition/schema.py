"""The log's channels, declared once: name, shape, dtype, units, storage, MCAP topic and field.

The writer (``racer5.acquisition.log``), the reader, the MCAP export and the format doc
(docs/hdf5-format.md, checked by a test) all follow this table. Every dataset written carries its
``units`` (and, per joint, ``joint_names``) as HDF5 attributes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from racer5.sim.parts import DRIVE_PARTS, TRUTH_PARTS


@dataclass(frozen=True)
class Channel:
    name: str  # the HDF5 dataset path
    kind: str  # time, measured, truth, reference, label, flag, assignment
    per_joint: bool  # (N, joints) if true, else (N,)
    dtype: type
    units: str
    compressed: bool  # LZF (after shuffle where one column); the float64 signals are stored uncompressed
    topic: str | None = None  # MCAP topic the channel is published on
    field: str | None = None  # its field name in that topic's messages
    width: int | None = None  # a fixed row width (3: a world-frame vector) where not per joint

    def row_shape(self, joints: int) -> tuple[int, ...]:
        """The shape of one row of the dataset for an arm of ``joints`` joints."""
        return (joints,) if self.per_joint else (self.width,) if self.width else ()


def _state(prefix: str, kind: str, topic: str, compressed: bool) -> tuple[Channel, ...]:
    fields = (("q", "rad", "position"), ("qd", "rad/s", "velocity"), ("qdd", "rad/s^2", "acceleration"))
    return tuple(Channel(f"{prefix}{c}", kind, True, np.float64, u, compressed, topic, f) for c, u, f in fields)


_SPARSE = tuple(f"tau_{p}" for p in DRIVE_PARTS)  # mostly zeros: these parts compress well

CHANNELS: tuple[Channel, ...] = (
    Channel("time", "time", False, np.float64, "s", True),
    *_state("", "measured", "/racer5/measured", compressed=False),
    Channel("tau", "measured", True, np.float64, "N m", False, "/racer5/measured", "effort"),
    *_state("truth/", "truth", "/racer5/truth", compressed=False),
    Channel("truth/tau", "truth", True, np.float64, "N m", False, "/racer5/truth", "effort"),
    *(Channel(f"truth/{p}", "truth", True, np.float64, "N m", p in _SPARSE, "/racer5/truth", p) for p in TRUTH_PARTS),
    *_state("reference/", "reference", "/racer5/reference", compressed=True),
    Channel("episode", "label", False, np.int32, "1", True),
    Channel("segment", "label", False, np.int32, "1", True),
    Channel("moving_joint", "label", False, np.int8, "1", True),
    Channel("speed_level", "label", False, np.int8, "1", True),
    Channel("truth/saturated", "flag", True, np.uint8, "1", True),
    # optional: a given train/test assignment (0 train, 1 test), from ``racer5 import``
    Channel("split", "assignment", False, np.int8, "1", True),
    # a sweep with [contacts] on (schema 4, racer5.sim.contacts): the contact's truth, mostly zeros;
    # not a tau_* part: motor torque = sum of the tau_* parts - external_tau
    Channel("truth/contact", "contact", False, np.uint8, "1", True, "/racer5/contact", "in_contact"),
    Channel("truth/contact_link", "contact", False, np.int32, "1", True, "/racer5/contact", "link"),
    Channel("truth/contact_force", "contact", False, np.float64, "N", True, "/racer5/contact", "force", width=3),
    Channel("truth/contact_point", "contact", False, np.float64, "m", True, "/racer5/contact", "point", width=3),
    Channel("truth/external_tau", "contact", True, np.float64, "N m", True, "/racer5/contact", "external_effort"),
    # a sweep with [effects.drive] on (schema 5, racer5.sim.drive): the motor side, the joints' temperature and
    # the two parts the elastic drive adds: motor torque = sum of the tau_* parts (these two included)
    Channel("truth/q_motor", "drive", True, np.float64, "rad", False, "/racer5/drive", "motor_position"),
    Channel("truth/qd_motor", "drive", True, np.float64, "rad/s", False, "/racer5/drive", "motor_velocity"),
    Channel("truth/qdd_motor", "drive", True, np.float64, "rad/s^2", False, "/racer5/drive", "motor_acceleration"),
    Channel("truth/temperature", "drive", True, np.float64, "degC", False, "/racer5/drive", "temperature"),
    Channel("truth/tau_elastic", "drive", True, np.float64, "N m", False, "/racer5/drive", "tau_elastic"),
    Channel("truth/tau_ripple", "drive", True, np.float64, "N m", False, "/racer5/drive", "tau_ripple"),
)
BY_NAME = {c.name: c for c in CHANNELS}


def names(*kinds: str) -> tuple[str, ...]:
    """Channel names of the given kinds, in table order."""
    return tuple(c.name for c in CHANNELS if c.kind in kinds)


def topics() -> dict[str, dict[str, str]]:
    """MCAP topic -> {message field: channel}."""
    out: dict[str, dict[str, str]] = {}
    for c in CHANNELS:
        if c.topic is not None and c.field is not None:
            out.setdefault(c.topic, {})[c.field] = c.name
    return out
