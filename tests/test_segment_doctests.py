"""The worked examples in the se3 / screw / segment docstrings are run as tests."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["stages.common.se3", "stages.common.screw", "stages.segment.core",
           "stages.segment.noise", "stages.segment.reference",
           "stages.segment.transfer", "stages.segment.synthetic"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str) -> None:
    res = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0 and res.failed == 0
