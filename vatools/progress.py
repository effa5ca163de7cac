"""Progress bars on stderr for long loops (tqdm, shown only when stderr is a terminal)."""

from __future__ import annotations

import sys

from tqdm import tqdm


def progress(iterable, **kw):
    """``iterable`` wrapped in a tqdm bar on stderr (silent when stderr is not a terminal)."""
    return tqdm(iterable, disable=not sys.stderr.isatty(), file=sys.stderr, **kw)
