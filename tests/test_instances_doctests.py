"""The worked examples in the instances / ceiling docstrings are run as tests."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["stages.common.ceiling", "stages.instances.layouts", "stages.instances.checks",
           "stages.instances.sources", "stages.instances.base", "stages.instances.params",
           "stages.instances.stations", "stages.instances.site", "stages.instances.feasibility"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    res = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0 and res.failed == 0
