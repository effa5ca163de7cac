"""Shared fixtures: a small synthetic benchmark and paths to the real data excerpts."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_REAL = REPO.parent / "shared" / "data" / "real"


@pytest.fixture(scope="session")
def synthetic_samples():
    from vatools.synthetic.loader import SyntheticLoader

    return list(SyntheticLoader(scenes=6, seed=3))


@pytest.fixture(scope="session", autouse=True)
def _isolated_vatools_home(tmp_path_factory):
    """Caches (the rendered synthetic benchmark, imported weights) go to a per-session directory."""
    import os

    home = tmp_path_factory.mktemp("vatools_home")
    old = os.environ.get("VATOOLS_HOME")
    os.environ["VATOOLS_HOME"] = str(home)
    yield home
    if old is None:
        os.environ.pop("VATOOLS_HOME", None)
    else:
        os.environ["VATOOLS_HOME"] = old
