"""MCAP pose streams: ``foxglove.PoseInFrame`` (protobuf or JSON) or ROS 2
``geometry_msgs/msg/PoseStamped`` (CDR).

The topic is the sidecar's ``topic``, or the only pose channel in the file. Sample time is the
message's own stamp (``time_source = "header"``) or the MCAP log time (``"log_time"``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError
from stages.ingest.model import PoseStream
from stages.ingest.readers.ros2_cdr import POSE_STAMPED_NAME, decode_pose_stamped
from stages.ingest.readers.tables import make_stream
from stages.ingest.sidecar import SourceSpec

POSE_IN_FRAME_NAME = "foxglove.PoseInFrame"
POSE_SCHEMAS = (POSE_IN_FRAME_NAME, POSE_STAMPED_NAME)


def read_mcap(source: SourceSpec) -> PoseStream:
    """Read one pose topic of an MCAP file into a canonical PoseStream."""
    from mcap.reader import make_reader

    path = source.file
    if not path.is_file():
        raise InputError(path, None, "pose stream file not found")
    if path.stat().st_size == 0:
        raise InputError(path, None, "empty file")
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None:
                raise ValueError("no summary section")
            chans = {c.topic: (c, summary.schemas.get(c.schema_id))
                     for c in summary.channels.values()}
            poses = sorted(t for t, (_c, s) in chans.items() if s and s.name in POSE_SCHEMAS)
            topic = source.topic
            if topic is None:
                if len(poses) != 1:
                    raise InputError(path, "channels",
                                     f"{'no' if not poses else len(poses)} pose channels "
                                     f"({'/'.join(POSE_SCHEMAS)}) found {poses or sorted(chans)}"
                                     "; set [source] topic")
                topic = poses[0]
            elif topic not in chans:
                raise InputError(path, "channels",
                                 f"topic {topic!r} not found; topics: {sorted(chans)}")
            elif topic not in poses:
                sch = chans[topic][1]
                raise InputError(path, f"topic {topic}",
                                 f"schema {sch.name if sch else None!r} is not one of "
                                 f"{list(POSE_SCHEMAS)}")
            channel, schema = chans[topic]
            assert schema is not None  # topic is in `poses`, which requires a schema
            rows = _decode_all(reader, topic, schema.name, channel.message_encoding, path,
                               source.time_source)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure of the MCAP library is damage
        raise InputError(path, None, f"not a readable MCAP file ({type(exc).__name__}: {exc})"
                         ) from None
    if not rows:
        raise InputError(path, f"topic {topic}", "empty: no messages")
    t_ns = np.array([r[0] for r in rows], dtype=np.int64)
    vals = np.array([r[1] for r in rows], dtype=float)  # x y z qx qy qz qw
    q_wxyz = vals[:, [6, 3, 4, 5]]
    line = np.arange(1, len(rows) + 1, dtype=np.int64)
    bad = np.flatnonzero(~np.all(np.isfinite(vals), axis=1))
    if bad.size:
        raise InputError(path, f"message {bad[0] + 1}", f"non-finite value on topic {topic}")
    t_s = (t_ns - t_ns[0]).astype(float) * 1e-9
    return make_stream(source, t_s, vals[:, :3], q_wxyz, line, unit_label="message")


def _decode_all(reader: Any, topic: str, schema_name: str, encoding: str, path: Path,
                time_source: str) -> list[tuple[int, tuple[float, ...]]]:
    rows: list[tuple[int, tuple[float, ...]]] = []
    if schema_name == POSE_STAMPED_NAME:
        if encoding != "cdr":
            raise InputError(path, f"topic {topic}", f"PoseStamped must be CDR, got {encoding!r}")
        for k, (_s, _c, msg) in enumerate(reader.iter_messages(topics=[topic])):
            try:
                sec, nsec, _fid, p, q = decode_pose_stamped(msg.data)
            except ValueError as exc:
                raise InputError(path, f"message {k + 1}", str(exc)) from None
            t = msg.log_time if time_source == "log_time" else sec * 1_000_000_000 + nsec
            rows.append((int(t), (*p, *q)))
        return rows
    if encoding == "json":
        for k, (_s, _c, msg) in enumerate(reader.iter_messages(topics=[topic])):
            try:
                d = json.loads(msg.data)
                ts, pose = d.get("timestamp", {}), d["pose"]
                p, q = pose["position"], pose["orientation"]
                t = msg.log_time if time_source == "log_time" else (
                    int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", 0)))
                rows.append((int(t), (p["x"], p["y"], p["z"], q["x"], q["y"], q["z"], q["w"])))
            except (KeyError, TypeError, ValueError) as exc:
                raise InputError(path, f"message {k + 1}", f"bad PoseInFrame JSON ({exc})"
                                 ) from None
        return rows
    if encoding != "protobuf":
        raise InputError(path, f"topic {topic}", f"unsupported message encoding {encoding!r}")
    from mcap_protobuf.decoder import DecoderFactory

    dec = DecoderFactory()
    decoder: Any = None
    for s, _c, msg in reader.iter_messages(topics=[topic]):
        if decoder is None:
            decoder = dec.decoder_for("protobuf", s)
            if decoder is None:
                raise InputError(path, f"topic {topic}", "no protobuf schema to decode with")
        m = decoder(msg.data)
        p, q = m.pose.position, m.pose.orientation
        t = msg.log_time if time_source == "log_time" else (
            int(m.timestamp.seconds) * 1_000_000_000 + int(m.timestamp.nanos))
        rows.append((int(t), (p.x, p.y, p.z, q.x, q.y, q.z, q.w)))
    return rows
