"""``pipeline record``: make a demonstration in VR from the browser (WebXR, three.js, IWER).

:mod:`stages.record.scene` builds the task scene from the config (pure),
:mod:`stages.record.take` turns a streamed take into a recording folder and checks it with the
ingest and segment stages' own code (pure apart from the folder it writes), and
:mod:`stages.record.server` is the thin aiohttp shell that serves ``static/``. See
``docs/record.md``.
"""
