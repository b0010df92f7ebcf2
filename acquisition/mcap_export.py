"""Export a log to MCAP for Foxglove: one JSON message per sample on a few topics.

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

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import Writer
from tqdm import tqdm

from racer5.acquisition.files import atomic_output
from racer5.acquisition.log import read_log
from racer5.acquisition.schema import topics as schema_topics

_NAMES = {"type": "array", "items": {"type": "string"}}


def _schema(title: str, properties: dict[str, Any]) -> bytes:
    return json.dumps({"title": title, "type": "object", "properties": properties}).encode()


def export_mcap(log_path: str | Path, out: str | Path, stride: int = 1) -> int:
    """Write ``out`` (atomically) from the log; returns the number of messages written."""
    log = read_log(log_path)
    out = Path(out)
    names = log.joint_names
    t_ns = np.round(log["time"] * 1e9).astype(np.int64)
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
