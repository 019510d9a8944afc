"""The worked examples in the ingest modules' docstrings are tests too."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["stages.ingest.frames", "stages.ingest.clean", "stages.ingest.sidecar",
           "stages.ingest.model", "stages.ingest.readers.ros2_cdr"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str) -> None:
    result = doctest.testmod(importlib.import_module(name))
    assert result.attempted > 0 and result.failed == 0
