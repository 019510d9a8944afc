"""Readers: one per source format, each returning a :class:`~stages.ingest.model.PoseStream`
in the canonical frame (right-handed, Z up, metres, seconds).

Column layouts (exact): docs/recording_formats.md.
"""

from __future__ import annotations

from collections.abc import Callable

from stages.ingest.model import PoseStream
from stages.ingest.sidecar import SourceSpec


def read_stream(source: SourceSpec) -> PoseStream:
    """Read the pose stream a sidecar's ``[source]`` describes.

    Raises:
        pipeline.errors.InputError: unreadable or malformed file (names file, line, problem).
    """
    from stages.ingest.readers import mcap_poses, tables

    readers: dict[str, Callable[[SourceSpec], PoseStream]] = {
        "csv": tables.read_csv,
        "unity_log": tables.read_unity_log,
        "unreal_csv": tables.read_unreal_csv,
        "tum": tables.read_tum,
        "mcap": mcap_poses.read_mcap,
    }
    return readers[source.format](source)
