"""Artifact helpers every stage uses: one MCAP writer, one MCAP reader, one Rerun opener.

MCAP files are written with foxglove-sdk through an explicit ``foxglove.Context`` (never the
global one), explicit integer-nanosecond log times and a fixed profile, so identical inputs
give byte-identical files that the cache can content-hash. Spatial data uses Foxglove's
well-known protobuf schemas (``PoseInFrame``, ``FrameTransforms``, ``SceneUpdate``,
``JointStates``) so the files open in Foxglove's 3D panel; stage-specific records go on JSON
Schema channels. Rerun ``.rrd`` files are leaves: they are never inputs and never hashed
(their bytes contain time-based ids).
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError

#: Rerun application id shared by all stages.
RERUN_APP_ID = "construction_pipeline"
#: MCAP header profile written by every stage.
MCAP_PROFILE = "construction_pipeline"
#: Encodings.
JSON_ENCODING = "json"
JSON_SCHEMA_ENCODING = "jsonschema"


#: Numeric arrays with at least this many elements are stored in JSON records as
#: ``{"__ndarray__": <base64 of the little-endian bytes>, "dtype": "<f8", "shape": [...]}``:
#: exact (NaN and inf included) and ~50x faster to write and read than decimal JSON.
#: :class:`McapReader` turns them back into numpy arrays; smaller arrays stay JSON lists.
ARRAY_B64_MIN = 1024
NDARRAY_KEY = "__ndarray__"


def _b64_array(a: np.ndarray) -> dict[str, Any]:
    import base64

    dt = "<f8" if a.dtype.kind == "f" else "<i8"
    data = np.ascontiguousarray(a, dtype=dt)
    return {NDARRAY_KEY: base64.b64encode(data.tobytes()).decode("ascii"), "dtype": dt,
            "shape": list(a.shape)}


def _decode_ndarray(d: dict[str, Any]) -> Any:
    if NDARRAY_KEY in d and len(d) == 3:
        import base64

        raw = base64.b64decode(d[NDARRAY_KEY])
        return np.frombuffer(raw, dtype=d["dtype"]).reshape(d["shape"]).copy()
    return d


def loads_record(data: bytes | str) -> Any:
    """Parse a JSON record written by :class:`McapWriter` (base64 arrays -> numpy)."""
    return json.loads(data, object_hook=_decode_ndarray)


def to_jsonable(obj: Any) -> Any:
    """Convert numpy arrays/scalars (recursively) to JSON-able Python; non-finite floats -> None.

    Numeric arrays of :data:`ARRAY_B64_MIN` elements or more become base64 objects.

    Example:
        >>> to_jsonable({"a": np.array([1.0, np.inf]), "b": np.int64(3)})
        {'a': [1.0, None], 'b': 3}
    """
    # exact-type fast paths first (records hold ~1e5 plain floats; the ABC check below is
    # the slow part); subclasses such as numpy's float64 take the general path
    t = type(obj)
    if t is float:
        return obj if math.isfinite(obj) else None
    if t is str or t is int or t is bool or obj is None:
        return obj
    if t is list or t is tuple:  # rows of plain floats (``tolist()``) without a call each
        isfinite = math.isfinite
        return [v if type(v) is float and isfinite(v) else to_jsonable(v) for v in obj]
    if t is dict:
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        if obj.size >= ARRAY_B64_MIN and obj.dtype.kind in "fiu":
            return _b64_array(obj)
        if obj.dtype.kind == "f" and not np.all(np.isfinite(obj)):
            o = obj.astype(object)
            o[~np.isfinite(obj)] = None
            return o.tolist()
        return obj.tolist()
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps_canonical(obj: Any) -> bytes:
    """Canonical JSON bytes (sorted keys, no spaces, no NaN): used for records and hashes."""
    return json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"),
                      allow_nan=False).encode()


class McapWriter:
    """Deterministic MCAP writer (a context manager).

    Args:
        path: destination; it must be the temporary path from ``UnitIO.out`` (it is created or
            overwritten).
        meta: written as the ``pipeline`` metadata record (stage, unit, params, code hash).

    All ``log_time_ns`` arguments are integer nanoseconds on the stage's own clock (e.g. demo
    time or sim time), never wall-clock time.
    """

    def __init__(self, path: str | Path, meta: Mapping[str, Any] | None = None) -> None:
        import foxglove
        from foxglove.mcap import MCAPWriteOptions

        self.path = Path(path)
        self._ctx = foxglove.Context()
        opts = MCAPWriteOptions(profile=MCAP_PROFILE, compression_threads=0)
        self._writer = foxglove.open_mcap(
            self.path, allow_overwrite=True, context=self._ctx, writer_options=opts
        )
        self._channels: dict[str, Any] = {}
        self._closed = False
        if meta:
            self.metadata("pipeline", {k: _meta_str(v) for k, v in meta.items()})

    # -- context manager
    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if not self._closed:
            self._writer.close()
            self._closed = True

    # -- records
    def metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """A metadata record ``name`` with string values (non-strings are JSON-encoded)."""
        self._writer.write_metadata(name, {k: _meta_str(v) for k, v in values.items()})

    def _json_channel(self, topic: str, schema_name: str, schema: Mapping[str, Any] | None) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            import foxglove

            schema_obj = foxglove.Schema(
                name=schema_name,
                encoding=JSON_SCHEMA_ENCODING,
                data=dumps_canonical(schema or {"type": "object"}),
            )
            ch = foxglove.Channel(topic, schema=schema_obj, message_encoding=JSON_ENCODING,
                                  context=self._ctx)
            self._channels[topic] = ch
        return ch

    def json(self, topic: str, record: Mapping[str, Any], log_time_ns: int, schema_name: str,
             schema: Mapping[str, Any] | None = None) -> None:
        """One JSON record on a JSON Schema channel (arrays become lists, non-finite -> null)."""
        ch = self._json_channel(topic, schema_name, schema)
        ch.log(dumps_canonical(record), log_time=int(log_time_ns))

    def _typed(self, topic: str, cls_name: str) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            import foxglove.channels as fc

            ch = getattr(fc, cls_name)(topic, context=self._ctx)
            self._channels[topic] = ch
        return ch

    def message(self, topic: str, channel_cls: str, msg: Any, log_time_ns: int) -> None:
        """Log a Foxglove well-known message on ``topic`` (``channel_cls``: the name of its
        ``foxglove.channels`` class, e.g. ``"FrameTransformsChannel"``)."""
        self._typed(topic, channel_cls).log(msg, log_time=int(log_time_ns))

    def attach(self, name: str, data: bytes, media_type: str, log_time_ns: int = 0) -> None:
        """An MCAP attachment (e.g. a robot description) with explicit times."""
        self._writer.attach(log_time=int(log_time_ns), create_time=int(log_time_ns), name=name,
                            media_type=media_type, data=data)

    def poses(self, topic: str, log_time_ns: np.ndarray, frame_id: str, position_m: np.ndarray,
              quat_wxyz: np.ndarray) -> None:
        """Many ``foxglove.PoseInFrame`` messages at once, one per row (no per-row maths).

        Args:
            log_time_ns: (N,) integer nanoseconds.
            position_m: (N, 3) positions in ``frame_id``.
            quat_wxyz: (N, 4) unit quaternions ``[w, x, y, z]``.
        """
        from foxglove.messages import Pose, PoseInFrame, Quaternion, Timestamp, Vector3

        ch = self._typed(topic, "PoseInFrameChannel")
        P = np.asarray(position_m, dtype=float).tolist()
        Q = np.asarray(quat_wxyz, dtype=float).tolist()
        T = np.asarray(log_time_ns, dtype=np.int64).tolist()
        for k in range(len(T)):
            x, y, z = P[k]
            qw, qx, qy, qz = Q[k]
            t = T[k]
            ch.log(PoseInFrame(
                timestamp=Timestamp(sec=t // 1_000_000_000, nsec=t % 1_000_000_000),
                frame_id=frame_id,
                pose=Pose(position=Vector3(x=x, y=y, z=z),
                          orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))), log_time=t)

def _meta_str(v: Any) -> str:
    return v if isinstance(v, str) else dumps_canonical(v).decode()


def _json_decoder_factory() -> Any:
    from mcap.decoder import DecoderFactory

    class _JsonDecoderFactory(DecoderFactory):
        def decoder_for(self, message_encoding: str, schema: Any) -> Any:
            if message_encoding != JSON_ENCODING:
                return None
            return loads_record

    return _JsonDecoderFactory()


class McapReader:
    """Reads any artifact of this project (and any MCAP with JSON or protobuf channels).

    Raises:
        InputError: the file is missing, empty, not MCAP, or damaged (with what was readable).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(self.path, None, "file not found")
        if self.path.stat().st_size == 0:
            raise InputError(self.path, None, "empty file")
        with open(self.path, "rb") as f:
            magic = f.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise InputError(self.path, "header", "not an MCAP file (bad magic bytes)")

    @contextlib.contextmanager
    def _reader(self) -> Iterator[Any]:
        from mcap.reader import make_reader
        from mcap_protobuf.decoder import DecoderFactory

        with open(self.path, "rb") as f:
            yield make_reader(f, decoder_factories=[DecoderFactory(), _json_decoder_factory()])

    def _fail(self, exc: Exception) -> InputError:
        return InputError(self.path, None, f"damaged MCAP file ({type(exc).__name__}: {exc})")

    def metadata(self) -> dict[str, dict[str, str]]:
        """All metadata records, by name."""
        try:
            with self._reader() as r:
                return {m.name: dict(m.metadata) for m in r.iter_metadata()}
        except Exception as exc:  # noqa: BLE001 - any decode failure is damage
            raise self._fail(exc) from exc

    def summary(self) -> dict[str, Any]:
        """Channels (topic, schema, encoding, message count), time range and metadata names."""
        try:
            with self._reader() as r:
                s = r.get_summary()
                if s is None:
                    raise ValueError("no summary section")
                counts = s.statistics.channel_message_counts if s.statistics else {}
                chans = []
                for cid, ch in sorted(s.channels.items()):
                    sch = s.schemas.get(ch.schema_id)
                    chans.append({
                        "topic": ch.topic, "schema": sch.name if sch else "",
                        "encoding": ch.message_encoding, "messages": int(counts.get(cid, 0)),
                    })
                st = s.statistics
                names = [m.name for m in r.iter_metadata()]
                header = r.get_header()
                return {
                    "path": str(self.path), "profile": header.profile, "library": header.library,
                    "messages": int(st.message_count) if st else sum(c["messages"] for c in chans),
                    "start_time_ns": int(st.message_start_time) if st else None,
                    "end_time_ns": int(st.message_end_time) if st else None,
                    "channels": chans, "metadata": names,
                }
        except InputError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc) from exc

    def json(self, topic: str) -> list[tuple[int, dict[str, Any]]]:
        """All messages of a JSON channel as ``(log_time_ns, record)``, in log-time order."""
        return [(t, m) for t, m in self.messages(topic)]

    def messages(self, topic: str) -> list[tuple[int, Any]]:
        """Decoded messages of one topic as ``(log_time_ns, message)``, in log-time order."""
        try:
            with self._reader() as r:
                return [(msg.log_time, dec) for _s, _c, msg, dec in
                        r.iter_decoded_messages(topics=[topic])]
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc) from exc

    def one_json(self, topic: str) -> dict[str, Any]:
        """The single JSON record a stage wrote on ``topic`` (error if absent)."""
        recs = self.json(topic)
        if not recs:
            raise InputError(self.path, topic, "no record on this topic")
        return recs[-1][1]

    def recover(self) -> list[tuple[str, int, bytes]]:
        """Raw ``(topic, log_time_ns, data)`` of every message readable before any damage."""
        from mcap.reader import NonSeekingReader

        out: list[tuple[str, int, bytes]] = []
        with open(self.path, "rb") as f:
            try:
                for _s, ch, msg in NonSeekingReader(f).iter_messages(log_time_order=False):
                    out.append((ch.topic, msg.log_time, msg.data))
            except Exception:  # noqa: BLE001 - stop at the damage
                pass
        return out


@contextlib.contextmanager
def open_rrd(path: str | Path, recording_id: str,
             blueprint: Any = None) -> Iterator[Any]:
    """A ``rerun.RecordingStream`` saving to ``path`` (the temporary path from ``UnitIO.out``).

    Stages of one chain pass the same ``recording_id`` so their files merge in the viewer.
    ``blueprint`` (a ``rerun.blueprint.Blueprint``) is the file's default layout. The time
    is reset on entry and exit; the stream is flushed and closed when the block exits.
    """
    import rerun as rr

    rec = rr.RecordingStream(RERUN_APP_ID, recording_id=recording_id)
    rec.save(str(path), default_blueprint=blueprint)
    # time is kept per thread and recording id: a stage run earlier in this thread on the
    # same recording id would leak its timeline values (e.g. plan_step) into this file
    rec.reset_time()
    try:
        yield rec
    finally:
        rec.reset_time()
        rec.flush()
        rec.disconnect()
