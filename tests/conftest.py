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
