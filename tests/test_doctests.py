"""The docstring examples of ``vatools.metrics``, ``vatools.dpvo_bridge`` and the UTM projection run as written."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest


def _modules(package: str) -> list[str]:
    root = importlib.import_module(package)
    return [package, *(info.name for info in pkgutil.walk_packages(root.__path__, prefix=f"{package}."))]


MODULES = _modules("vatools.metrics") + _modules("vatools.dpvo_bridge") + ["vatools.loaders.utm"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
                             verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} docstring examples of {name} failed"


def test_the_leaves_have_examples():
    attempted = sum(doctest.testmod(importlib.import_module(n), verbose=False).attempted for n in MODULES)
    assert attempted >= 12, attempted
