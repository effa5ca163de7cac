"""Progress on stderr for long loops: a tqdm bar on a terminal, a line every ~10 % otherwise.

Piped or logged runs (CI, ``nohup``, ``| tee``) get plain lines such as ``predict cv: 40 % (12/30 batch)``
instead of silence, at most one per 10 % step and per :data:`MIN_INTERVAL_S` (short loops stay quiet, the
last line always comes); ``vatools -q`` (:func:`set_quiet`) turns both off.
"""

from __future__ import annotations

import sys
import time

from tqdm import tqdm

_QUIET = False
#: the least time between two piped progress lines
MIN_INTERVAL_S = 2.0


def set_quiet(quiet: bool) -> None:
    """Silence (or restore) every progress display of this process."""
    global _QUIET
    _QUIET = bool(quiet)


def progress(iterable, *, desc: str = "", unit: str = "it", total: int | None = None, **kw):
    """``iterable`` with progress on stderr: tqdm on a terminal, a line per ~10 % step when piped."""
    if _QUIET:
        return iter(iterable)
    if sys.stderr.isatty():
        return tqdm(iterable, file=sys.stderr, desc=desc, unit=unit, total=total, **kw)
    if total is None:
        try:
            total = len(iterable)
        except TypeError:
            total = None
    return _lines(iterable, desc, unit, total)


def _lines(iterable, desc: str, unit: str, total: int | None):
    start = last = time.monotonic()
    shown = 0
    done = 0
    for item in iterable:
        yield item
        done += 1
        now = time.monotonic()
        if total:
            tenth = done * 10 // total
            if tenth > shown and (now - last >= MIN_INTERVAL_S or (done == total and now - start >= MIN_INTERVAL_S)):
                shown, last = tenth, now
                print(f"{desc}: {100 * done // total} % ({done}/{total} {unit}, {now - start:.0f} s)", file=sys.stderr,
                      flush=True)
    if not total and done and time.monotonic() - start >= MIN_INTERVAL_S:
        print(f"{desc}: {done} {unit} in {time.monotonic() - start:.0f} s", file=sys.stderr, flush=True)
