"""Where vatools keeps caches and imported weights: ``$VATOOLS_HOME`` (default ``~/.cache/vatools``)."""

from __future__ import annotations

import os
from pathlib import Path


def vatools_home() -> Path:
    """The vatools data directory (created on first use)."""
    home = Path(os.environ.get("VATOOLS_HOME") or Path.home() / ".cache" / "vatools")
    home.mkdir(parents=True, exist_ok=True)
    return home
