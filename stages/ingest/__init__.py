"""The ingest stage: read a VR recording, validate it, convert it to the canonical frame, clean it.

Pure core: :mod:`stages.ingest.readers` (text/MCAP -> :class:`~stages.ingest.model.PoseStream`),
:mod:`stages.ingest.frames` (source conventions -> right-handed, Z up, metres, seconds),
:mod:`stages.ingest.clean` (duplicates, quaternion signs, renormalisation, gaps, resampling,
smoothing) and :mod:`stages.ingest.core` (sidecar-vs-data checks, the
:class:`~stages.ingest.model.Demonstration`). Thin shell: :mod:`stages.ingest.stage`.
"""
