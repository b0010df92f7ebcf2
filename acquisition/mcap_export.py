"""Export a log to MCAP for Foxglove and ROS 2 tools.

Two encodings (``racer5 export-mcap --schema``):

``ros2`` (the default): ``sensor_msgs/msg/JointState`` in ROS 2's CDR, the message every ROS and
Foxglove user knows (``name``, ``position``, ``velocity``, ``effort``), written with the
maintained ``mcap-ros2-support`` encoder, on

* ``/racer5/measured/joint_states``: q, qd and the measured torque, as the controller had them;
* ``/racer5/truth/joint_states``: the noise-free state and the true motor torque;
* ``/racer5/reference/joint_states``: the reference (no effort);
* ``/racer5/truth/tau_inertial``, ``.../tau_coriolis``, ... : each part of the true torque as a
  JointState's ``effort`` (position and velocity empty);
* in a log with contacts (docs/contacts.md): ``/racer5/truth/external_tau`` (a JointState's
  ``effort``), ``/racer5/contact/wrench`` (``geometry_msgs/msg/WrenchStamped``, the contact force
  in ``world``, zero out of contact) and ``/racer5/contact/point`` (``geometry_msgs/msg/PointStamped``).

and, where the log holds its MJCF, for Foxglove's 3D panel (protobuf, the maintained
``foxglove-schemas-protobuf`` messages):

* ``/tf``: ``foxglove.FrameTransforms``, every body's pose in ``world`` from MuJoCo's forward
  kinematics of the true angles (the measured ones in an imported log), at ``pose_rate`` Hz
  (default 50; ``--pose-rate 0`` leaves them out);
* ``/racer5/scene``: one ``foxglove.SceneUpdate`` at the start: each body's capsules, cylinders,
  boxes and spheres as primitives locked to its frame (``frame_locked``), so the arm moves with
  ``/tf``. Add a 3D panel, pick the ``world`` frame, and press play.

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
* ``/racer5/labels``: ``episode``, ``segment``, ``moving_joint``, ``speed_level``;
* ``/racer5/contact`` (a log with contacts): ``in_contact``, ``link``, ``force``, ``point`` (world
  frame) and ``external_effort`` (per joint).

Plot ``/racer5/measured.effort[1]`` beside ``/racer5/truth.effort[1]`` to see joint 2's
sensor noise. The resolved configuration is MCAP metadata ``racer5``; the MJCF is an
attachment ``racer5.xml``.
"""

from __future__ import annotations

import datetime as dt
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.writer import Writer
from tqdm import tqdm

from racer5.acquisition.files import atomic_output
from racer5.acquisition.log import LogError, read_log
from racer5.acquisition.schema import BY_NAME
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

_HEADER = JOINT_STATE[JOINT_STATE.index("=" * 80) :]
WRENCH_STAMPED = (
    """std_msgs/Header header
geometry_msgs/Wrench wrench
================================================================================
MSG: geometry_msgs/Wrench
geometry_msgs/Vector3 force
geometry_msgs/Vector3 torque
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
"""
    + _HEADER
)
POINT_STAMPED = (
    """std_msgs/Header header
geometry_msgs/Point point
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
"""
    + _HEADER
)


def _strided(log: Any, names: list[str], stride: int) -> Iterator[tuple[int, int, int, dict[str, np.ndarray]]]:
    """Every ``stride``-th row of the log as (row, row in its block, its time stamp in ns, the
    block of ``names``), read a block at a time, with a progress bar on a terminal. The stamps
    are the log's own date: its ``created`` time (UTC) plus the sample time."""
    created = log.attrs.get("created") or log.attrs.get("imported")
    try:
        epoch = int(dt.datetime.fromisoformat(str(created)).timestamp()) * 1_000_000_000
    except (TypeError, ValueError):
        epoch = 0
    t0 = None
    with tqdm(total=len(range(0, len(log), stride)), unit="sample", unit_scale=True, desc="export",
              disable=not sys.stderr.isatty()) as bar:  # fmt: skip
        for start, block in log.blocks([*names, "time"]):
            t0 = block["time"][0] if t0 is None else t0
            stamps = epoch + np.round((block["time"] - t0) * 1e9).astype(np.int64)
            first = start + (-start) % stride
            for i in range(first, start + len(stamps), stride):
                yield i, i - start, int(stamps[i - start]), block
            bar.update(len(range(first, start + len(stamps), stride)))


def export_mcap(
    log_path: str | Path, out: str | Path, stride: int = 1, schema: str = "ros2", pose_rate: float = 50.0
) -> int:
    """Write ``out`` (atomically) from the log; returns the number of messages written."""
    if schema not in SCHEMAS:
        raise LogError(f"schema: {schema!r} is not one of {', '.join(SCHEMAS)}")
    if not (pose_rate >= 0 and np.isfinite(pose_rate)):
        raise LogError(f"--pose-rate: {pose_rate:g} must be a rate in Hz >= 0")
    log = read_log(log_path, lazy=True)  # streamed: a block of rows at a time (Log.blocks)
    out = Path(out)
    if schema == "ros2":
        return _export_ros2(log, out, stride, pose_rate)
    names = log.joint_names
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
            properties = {"joint_names": _NAMES, **{f: _property(BY_NAME[c], array) for f, c in fields.items()}}
            sid = writer.register_schema(topic.rsplit("/", 1)[-1], "jsonschema", _schema(topic, properties))
            channels[topic] = writer.register_channel(topic, "json", sid)
        label_fields = ["episode", "segment", "moving_joint", "speed_level"]
        integer = {"type": "integer"}
        sid = writer.register_schema("labels", "jsonschema", _schema("labels", {f: integer for f in label_fields}))
        labels_channel = writer.register_channel("/racer5/labels", "json", sid)
        needed = list(dict.fromkeys([*(c for fields in topics.values() for c in fields.values()), *label_fields]))
        for i, j, ts, block in _strided(log, needed, stride):
            for topic, fields in topics.items():
                msg = {"joint_names": names, **{f: block[c][j].tolist() for f, c in fields.items()}}
                writer.add_message(channels[topic], ts, json.dumps(msg, separators=(",", ":")).encode(), ts, i)
                count += 1
            lab = {f: int(block[f][j]) for f in label_fields}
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


def _property(channel: Any, joints: dict[str, Any]) -> dict[str, Any]:
    """A channel's JSON schema: per joint, a world-frame vector or one number."""
    if channel.per_joint:
        return joints
    if channel.width:
        return {"type": "array", "items": {"type": "number"}, "minItems": channel.width, "maxItems": channel.width}
    return {"type": "number"}


class _Scene:
    """Foxglove 3D messages of an arm: its bodies' frames and link primitives (protobuf)."""

    def __init__(self, mjcf: str) -> None:
        self.model = mujoco.MjModel.from_xml_string(mjcf)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.bodies = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body_{b}" for b in range(m.nbody)]
        self.bodies[0] = "world"

    def transforms(self, q: np.ndarray, ts: int) -> Any:
        m, d = self.model, self.data
        d.qpos[: len(q)] = q
        mujoco.mj_kinematics(m, d)
        msg = FrameTransforms()
        for b in range(1, m.nbody):
            t = msg.transforms.add()
            t.timestamp.FromNanoseconds(ts)
            t.parent_frame_id, t.child_frame_id = "world", self.bodies[b]
            t.translation.x, t.translation.y, t.translation.z = (float(v) for v in d.xpos[b])
            w, x, y, z = (float(v) for v in d.xquat[b])
            t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w = x, y, z, w
        return msg

    def update(self, ts: int) -> Any:
        m = self.model
        kinds = mujoco.mjtGeom
        msg = SceneUpdate()
        entities: dict[int, Any] = {}
        for g in range(m.ngeom):
            b, kind = int(m.geom_bodyid[g]), int(m.geom_type[g])
            if b == 0 or kind not in (
                kinds.mjGEOM_CAPSULE,
                kinds.mjGEOM_CYLINDER,
                kinds.mjGEOM_BOX,
                kinds.mjGEOM_SPHERE,
            ):
                continue
            if b not in entities:
                e = msg.entities.add()
                e.timestamp.FromNanoseconds(ts)
                e.frame_id = e.id = self.bodies[b]
                e.frame_locked = True
                entities[b] = e
            rgba = m.mat_rgba[m.geom_matid[g]] if m.geom_matid[g] >= 0 else m.geom_rgba[g]
            size, pos, quat = m.geom_size[g], m.geom_pos[g], m.geom_quat[g]
            e = entities[b]
            if kind in (kinds.mjGEOM_CAPSULE, kinds.mjGEOM_CYLINDER):
                c = e.cylinders.add()
                _pose(c.pose, pos, quat)
                c.size.x = c.size.y = 2 * float(size[0])
                c.size.z = 2 * float(size[1])
                c.bottom_scale = c.top_scale = 1.0
                _color(c.color, rgba)
                if kind == kinds.mjGEOM_CAPSULE:  # a capsule: the cylinder and a sphere at either end
                    axis = np.zeros(3)
                    mujoco.mju_rotVecQuat(axis, np.array([0.0, 0.0, float(size[1])]), quat)
                    for end in (pos + axis, pos - axis):
                        sp = e.spheres.add()
                        _pose(sp.pose, end, quat)
                        sp.size.x = sp.size.y = sp.size.z = 2 * float(size[0])
                        _color(sp.color, rgba)
            elif kind == kinds.mjGEOM_BOX:
                c = e.cubes.add()
                _pose(c.pose, pos, quat)
                c.size.x, c.size.y, c.size.z = (2 * float(v) for v in size)
                _color(c.color, rgba)
            else:
                sp = e.spheres.add()
                _pose(sp.pose, pos, quat)
                sp.size.x = sp.size.y = sp.size.z = 2 * float(size[0])
                _color(sp.color, rgba)
        return msg


def _pose(pose: Any, pos: np.ndarray, quat: np.ndarray) -> None:
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in pos)
    w, x, y, z = (float(v) for v in quat)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = x, y, z, w


def _color(color: Any, rgba: np.ndarray) -> None:
    color.r, color.g, color.b, color.a = (float(v) for v in rgba)


def _export_ros2(log: Any, out: Path, stride: int, pose_rate: float = 50.0) -> int:
    from mcap_protobuf.schema import register_schema
    from mcap_ros2.writer import Writer as Ros2Writer

    names = log.joint_names
    empty: list[float] = []
    topics = _joint_state_topics(log)
    contact = "truth/contact_force" in log
    count = 0
    if "mjcf" in log.attrs and pose_rate > 0:
        log.robot()  # a MJCF that does not load: one line, before anything is written
    scene = _Scene(str(log.attrs["mjcf"])) if "mjcf" in log.attrs and pose_rate > 0 else None
    pose_q = "truth/q" if "truth/q" in log else "q"
    needed = list(dict.fromkeys([*(c for cols in topics.values() for c in cols if c is not None), pose_q,
                                 *(("truth/contact_force", "truth/contact_point") if contact else ())]))  # fmt: skip
    period = _sample_period(log)
    pose_every = max(1, round(1.0 / (pose_rate * period))) if pose_rate > 0 else 0
    with atomic_output(out) as tmp, open(tmp, "wb") as fh:
        writer = Ros2Writer(fh)
        schema = writer.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        if contact:
            wrench = writer.register_msgdef("geometry_msgs/msg/WrenchStamped", WRENCH_STAMPED)
            point = writer.register_msgdef("geometry_msgs/msg/PointStamped", POINT_STAMPED)
        if scene is not None:
            raw = writer._writer  # the mcap writer under the ROS 2 one: one file, both encodings
            tf = raw.register_channel("/tf", "protobuf", register_schema(raw, FrameTransforms))
            scene_channel = raw.register_channel("/racer5/scene", "protobuf", register_schema(raw, SceneUpdate))
        for i, j, ts, block in _strided(log, needed, stride):
            if scene is not None and i == 0:  # the links, once, at the first sample's time
                raw.add_message(scene_channel, ts, scene.update(ts).SerializeToString(), ts, 0)
                count += 1
            if scene is not None and i % pose_every == 0:
                raw.add_message(tf, ts, scene.transforms(block[pose_q][j], ts).SerializeToString(), ts, i)
                count += 1
            header = {"stamp": {"sec": ts // 1_000_000_000, "nanosec": ts % 1_000_000_000}, "frame_id": ""}
            for topic, (q, qd, tau) in topics.items():
                msg = {"header": header, "name": names,
                       "position": block[q][j].tolist() if q else empty,
                       "velocity": block[qd][j].tolist() if qd else empty,
                       "effort": block[tau][j].tolist() if tau else empty}  # fmt: skip
                writer.write_message(topic, schema, msg, log_time=ts, publish_time=ts, sequence=i)
                count += 1
            if contact:
                count += _write_contact(writer, wrench, point, header, block, j, ts, i)
        _finish_ros2(writer, log)
    return count


def _joint_state_topics(log: Any) -> dict[str, tuple[str | None, str | None, str | None]]:
    """A JointState topic per state topic of the channel table the log has, and one per torque part
    of the truth: topic -> its (position, velocity, effort) channels."""
    states = {
        f"{topic}/joint_states": (fields["position"], fields["velocity"], fields.get("effort"))
        for topic, fields in schema_topics().items()
        if "position" in fields
    }
    topics: dict[str, tuple[str | None, str | None, str | None]] = {
        t: cols for t, cols in states.items() if all(c is None or c in log for c in cols)
    }
    for channel in (*schema_topics().get("/racer5/truth", {}).values(), "truth/external_tau"):
        if channel.startswith(("truth/tau_", "truth/external_tau")) and channel in log:
            topics[f"/racer5/{channel}"] = (None, None, channel)
    return topics


def _sample_period(log: Any) -> float:
    """The log's sample period (s): its attribute, else the median step of its ``time``."""
    if "sample_period" in log.attrs:
        return float(log.attrs["sample_period"])
    return float(np.median(np.diff(log["time"]))) if len(log) > 1 else 1.0


def _write_contact(writer: Any, wrench: Any, point: Any, header: dict[str, Any], block: dict[str, np.ndarray], j: int,
                   ts: int, i: int) -> int:  # fmt: skip
    """One sample's contact as a WrenchStamped and a PointStamped in the world frame; the messages written."""
    world = {**header, "frame_id": "world"}
    f, p = (dict(zip("xyz", block[c][j].tolist(), strict=True)) for c in ("truth/contact_force", "truth/contact_point"))
    msg = {"header": world, "wrench": {"force": f, "torque": {"x": 0.0, "y": 0.0, "z": 0.0}}}
    writer.write_message("/racer5/contact/wrench", wrench, msg, log_time=ts, publish_time=ts, sequence=i)
    writer.write_message("/racer5/contact/point", point, {"header": world, "point": p}, log_time=ts,
                         publish_time=ts, sequence=i)  # fmt: skip
    return 2


def _finish_ros2(writer: Any, log: Any) -> None:
    """The file's ``racer5`` metadata (configuration, seed, versions) and the MJCF attached; closed."""
    meta = {k: str(log.attrs[k]) for k in ("config", "seed", "sweep_id", "racer5_version", "mujoco_version",
                                           "schema_version", "created") if k in log.attrs}  # fmt: skip
    writer.add_metadata("racer5", meta)
    if "mjcf" in log.attrs:
        writer.add_attachment(0, 0, "racer5.xml", "application/xml", log.attrs["mjcf"].encode())
    writer.finish()
