"""Export a log to MCAP for Foxglove and ROS 2 tools.

Two encodings (``racer5 export-mcap --schema``):

``ros2`` (the default): ``sensor_msgs/msg/JointState`` in ROS 2's CDR, the message every ROS and
Foxglove user knows (``name``, ``position``, ``velocity``, ``effort``), written with the
maintained ``mcap-ros2-support`` encoder, on

* ``/racer5/measured/joint_states``: q, qd and the measured torque, as the controller had them;
* ``/racer5/truth/joint_states``: the noise-free state and the true motor torque;
* ``/racer5/reference/joint_states``: the reference (no effort);
* ``/racer5/truth/tau_inertial``, ``.../tau_coriolis``, ... : each part of the true torque as a
  JointState's ``effort`` (position and velocity empty).

Accelerations and labels have no place in a JointState: they are in the ``json`` encoding.
Every message's header stamp and log time is the log's ``created`` time plus the sample time, so
the timeline reads as a date, not 1970. ``racer5 import`` reads these files back.

``json``: the schema of racer5 0.2, one JSON message per sample on a few topics.

Topics (all messages carry flat per-joint arrays in the log's joint order, SI units; a topic
whose channels the log lacks, such as truth in an imported log, is left out):

* ``/racer5/measured``: ``position``, ``velocity``, ``acceleration``, ``effort`` as the
  controller measured them (the channels a learner sees);
* ``/racer5/truth``: the noise-free ``position``, ``velocity``, ``acceleration``, the true
  motor ``effort`` and each of its parts (``tau_inertial``, ``tau_coriolis``, ...);
* ``/racer5/reference``: the reference trajectory;
* ``/racer5/labels``: ``episode``, ``segment``, ``moving_joint``, ``speed_level``.

Plot ``/racer5/measured.effort[1]`` beside ``/racer5/truth.effort[1]`` to see joint 2's
sensor noise. The resolved configuration is MCAP metadata ``racer5``; the MJCF is an
attachment ``racer5.xml``.
"""

from __future__ import annotations

import datetime as dt
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import Writer
from tqdm import tqdm

from racer5.acquisition.files import atomic_output
from racer5.acquisition.log import LogError, read_log
from racer5.acquisition.schema import topics as schema_topics

_NAMES = {"type": "array", "items": {"type": "string"}}


def _schema(title: str, properties: dict[str, Any]) -> bytes:
    return json.dumps({"title": title, "type": "object", "properties": properties}).encode()


SCHEMAS = ("ros2", "json")

JOINT_STATE = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""


def _stamps_ns(log: Any) -> np.ndarray:
    """Each sample's time in ns on the log's own date: its ``created`` time (UTC) plus the sample time."""
    created = log.attrs.get("created") or log.attrs.get("imported")
    try:
        start = int(dt.datetime.fromisoformat(str(created)).timestamp()) * 1_000_000_000
    except (TypeError, ValueError):
        start = 0
    return start + np.round((log["time"] - log["time"][0]) * 1e9).astype(np.int64)


def export_mcap(log_path: str | Path, out: str | Path, stride: int = 1, schema: str = "ros2") -> int:
    """Write ``out`` (atomically) from the log; returns the number of messages written."""
    if schema not in SCHEMAS:
        raise LogError(f"schema: {schema!r} is not one of {', '.join(SCHEMAS)}")
    log = read_log(log_path)
    out = Path(out)
    if schema == "ros2":
        return _export_ros2(log, out, stride)
    names = log.joint_names
    t_ns = _stamps_ns(log)
    array = {"type": "array", "items": {"type": "number"}, "minItems": len(names), "maxItems": len(names)}
    # the channels this log has (an imported log has no truth/ and no reference/)
    topics = {t: {f: c for f, c in fields.items() if c in log} for t, fields in schema_topics().items()}
    topics = {t: fields for t, fields in topics.items() if fields}
    count = 0
    with atomic_output(out) as tmp, open(tmp, "wb") as fh:
        writer = Writer(fh)
        writer.start(profile="", library="racer5")
        channels = {}
        for topic, fields in topics.items():
            properties = {"joint_names": _NAMES, **{f: array for f in fields}}
            sid = writer.register_schema(topic.rsplit("/", 1)[-1], "jsonschema", _schema(topic, properties))
            channels[topic] = writer.register_channel(topic, "json", sid)
        label_fields = ["episode", "segment", "moving_joint", "speed_level"]
        integer = {"type": "integer"}
        sid = writer.register_schema("labels", "jsonschema", _schema("labels", {f: integer for f in label_fields}))
        labels_channel = writer.register_channel("/racer5/labels", "json", sid)
        arrays: dict[str, dict[str, np.ndarray]] = {
            t: {f: log[c] for f, c in fields.items()} for t, fields in topics.items()
        }
        labels = {f: log[f] for f in label_fields}
        rows = range(0, len(t_ns), stride)
        bar = tqdm(rows, unit="sample", unit_scale=True, desc="export", disable=not sys.stderr.isatty())
        for i in bar:
            ts = int(t_ns[i])
            for topic, columns in arrays.items():
                msg = {"joint_names": names, **{f: a[i].tolist() for f, a in columns.items()}}
                writer.add_message(channels[topic], ts, json.dumps(msg, separators=(",", ":")).encode(), ts, i)
                count += 1
            lab = {f: int(a[i]) for f, a in labels.items()}
            writer.add_message(labels_channel, ts, json.dumps(lab).encode(), ts, i)
            count += 1
        meta: dict[str, str] = {
            k: str(log.attrs[k])
            for k in ("config", "seed", "sweep_id", "racer5_version", "mujoco_version", "schema_version")
            if k in log.attrs
        }
        writer.add_metadata("racer5", meta)
        if "mjcf" in log.attrs:
            writer.add_attachment(0, 0, "racer5.xml", "application/xml", log.attrs["mjcf"].encode())
        writer.finish()
    return count


def _export_ros2(log: Any, out: Path, stride: int) -> int:
    from mcap_ros2.writer import Writer as Ros2Writer

    names = log.joint_names
    empty: list[float] = []
    t_ns = _stamps_ns(log)
    states = {
        "/racer5/measured/joint_states": ("q", "qd", "tau"),
        "/racer5/truth/joint_states": ("truth/q", "truth/qd", "truth/tau"),
        "/racer5/reference/joint_states": ("reference/q", "reference/qd", None),
    }
    topics: dict[str, tuple[str | None, str | None, str | None]] = {
        t: cols for t, cols in states.items() if all(c is None or c in log for c in cols)
    }
    for channel in schema_topics().get("/racer5/truth", {}).values():
        if channel.startswith("truth/tau_") and channel in log:
            topics[f"/racer5/{channel}"] = (None, None, channel)
    arrays = {c: log[c] for cols in topics.values() for c in cols if c is not None}
    count = 0
    with atomic_output(out) as tmp, open(tmp, "wb") as fh:
        writer = Ros2Writer(fh)
        schema = writer.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        rows = range(0, len(t_ns), stride)
        bar = tqdm(rows, unit="sample", unit_scale=True, desc="export", disable=not sys.stderr.isatty())
        for i in bar:
            ts = int(t_ns[i])
            header = {"stamp": {"sec": ts // 1_000_000_000, "nanosec": ts % 1_000_000_000}, "frame_id": ""}
            for topic, (q, qd, tau) in topics.items():
                msg = {"header": header, "name": names,
                       "position": arrays[q][i].tolist() if q else empty,
                       "velocity": arrays[qd][i].tolist() if qd else empty,
                       "effort": arrays[tau][i].tolist() if tau else empty}  # fmt: skip
                writer.write_message(topic, schema, msg, log_time=ts, publish_time=ts, sequence=i)
                count += 1
        meta = {k: str(log.attrs[k]) for k in ("config", "seed", "sweep_id", "racer5_version", "mujoco_version",
                                               "schema_version", "created") if k in log.attrs}  # fmt: skip
        writer.add_metadata("racer5", meta)
        if "mjcf" in log.attrs:
            writer.add_attachment(0, 0, "racer5.xml", "application/xml", log.attrs["mjcf"].encode())
        writer.finish()
    return count
