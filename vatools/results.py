"""Run directories: ``summary.json``, ``per_sample.parquet``, ``config.json`` (and the predictions file).

``summary.json`` layout (``SCHEMA_VERSION`` 2)::

    {"schema_version": 2, "vatools_version": "...", "git_sha": "..." | null, "created_utc": "...",
     "model": {"name", "distribution", "version", "checkpoint", "checkpoint_sha256"},
     "dataset": {"name", "split", "root", "num_samples", "token_list_sha256"},
     "protocols": {family: {"name", "version", ...}},
     "config": {...},
     "metrics": {name: {"value", "unit", "higher_is_better", "n", "protocol": {"name", "version"}, ...}},
     "skipped": {name: reason}}

Every file is written atomically; ``summary.json`` is written last, so its presence marks a finished run.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
import subprocess
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .atomic import atomic_write, atomic_write_json
from .errors import RunDirectoryError

SCHEMA_VERSION = 2
SUMMARY = "summary.json"
PER_SAMPLE = "per_sample.parquet"
CONFIG = "config.json"
PREDICTIONS = "predictions.parquet"


def vatools_version() -> str:
    """The installed vatools version."""
    from . import __version__

    return __version__


def git_sha() -> str | None:
    """The commit of the vatools checkout in use, if it is a git checkout (None otherwise)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def token_list_sha256(tokens: Iterable[str]) -> str:
    """sha256 of the tokens joined by newlines, in the given order."""
    return hashlib.sha256("\n".join(tokens).encode()).hexdigest()


def file_sha256(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """The sha256 (hex) of the file at ``path``, read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def _json_safe(value: Any) -> Any:
    """Replace NaN/inf by None and numpy scalars/arrays by Python values."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        return _json_safe(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def metric_entry(value, *, unit: str | None, higher_is_better: bool, n: int, protocol: dict, **extra) -> dict:
    """One ``summary.json`` metric record; ``protocol`` is (or contains) the protocol's ``{"name", "version"}``."""
    if not (isinstance(protocol, dict) and "name" in protocol and "version" in protocol):
        raise TypeError(f"metric_entry: protocol must be a {{name, version}} record, got {protocol!r}")
    return _json_safe({"value": None if value is None else float(value), "unit": unit,
                       "higher_is_better": bool(higher_is_better), "n": int(n),
                       "protocol": {"name": protocol["name"], "version": protocol["version"]}, **extra})


def protocol_name(record: dict) -> str | None:
    """The protocol name of a metric record (``None`` when it has none)."""
    p = record.get("protocol")
    return p.get("name") if isinstance(p, dict) else p


@dataclass
class RunResult:
    """What ``evaluate``/``score`` return and write: the summary, per-sample rows and the run directory."""

    summary: dict
    per_sample: list[dict] = field(default_factory=list)
    out_dir: Path | None = None

    @property
    def metrics(self) -> dict:
        """The summary's metric records by name."""
        return self.summary["metrics"]

    def value(self, name: str):
        """The value of metric ``name``."""
        return self.summary["metrics"][name]["value"]


def new_summary(*, model: dict, dataset: dict, protocols: dict, config: dict) -> dict:
    """A new summary with the versions, the git commit and the run's records (no metrics yet)."""
    return {
        "schema_version": SCHEMA_VERSION,
        "vatools_version": vatools_version(),
        "git_sha": git_sha(),
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "model": model,
        "dataset": dataset,
        "protocols": protocols,
        "config": config,
        "metrics": {},
        "skipped": {},
    }


def write_per_sample(path: Path, rows: Sequence[dict]) -> None:
    """Write per-sample rows as Parquet (the union of their columns), atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns: dict[str, list] = {}
    for r in rows:
        for k in r:
            columns.setdefault(k, [])
    for r in rows:
        for k, values in columns.items():
            v = r.get(k)
            values.append(None if isinstance(v, float) and math.isnan(v) else v)
    table = pa.table(columns) if columns else pa.table({"token": pa.array([], pa.string())})
    atomic_write(path, lambda f: pq.write_table(table, f))


def read_per_sample(path: str | os.PathLike) -> list[dict]:
    """The rows of a ``per_sample.parquet``."""
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


def write_run(out_dir: str | os.PathLike, result: RunResult, *, summary: bool | None = None) -> Path:
    """Write a run directory and return its path.

    ``config.json`` and ``per_sample.parquet`` with ``summary=False``, ``summary.json`` with ``summary=True``,
    or all three, the summary last (None).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if summary is not True:
        atomic_write_json(out / CONFIG, _json_safe(result.summary.get("config", {})))
        write_per_sample(out / PER_SAMPLE, result.per_sample)
    if summary is not False:
        atomic_write_json(out / SUMMARY, _json_safe(result.summary))
    result.out_dir = out
    return out


def read_run(run_dir: str | os.PathLike) -> RunResult:
    """A finished run directory's summary and per-sample rows."""
    run_dir = Path(run_dir)
    summary_path = run_dir / SUMMARY
    if not summary_path.exists():
        raise RunDirectoryError(f"not a finished run directory (no {SUMMARY})", path=str(run_dir))
    summary = json.loads(summary_path.read_text())
    rows = read_per_sample(run_dir / PER_SAMPLE) if (run_dir / PER_SAMPLE).exists() else []
    return RunResult(summary, rows, run_dir)


def check_token(run: RunResult, token: str) -> None:
    """Raise a ConfigError when ``token`` is not one of ``run``'s samples, naming the closest tokens."""
    import difflib

    from .errors import ConfigError

    tokens = [r["token"] for r in run.per_sample]
    if token in set(tokens):
        return
    close = difflib.get_close_matches(token, tokens, n=3, cutoff=0.6)
    hint = f"; did you mean {', '.join(repr(t) for t in close)}?" if close else ""
    raise ConfigError(f"token {token!r} is not in the run's {PER_SAMPLE} ({len(tokens)} samples){hint}")
