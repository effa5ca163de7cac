"""The predictions file: the interchange format any model can write, in any language.

Layout (Parquet, or JSON-lines with the same keys, one object per line):

=============  ==========================  =====================================================
column         type                        meaning
=============  ==========================  =====================================================
token          string, unique              the sample token
trajectory     list of [x, y, yaw] rows    ego frame of the anchor, metres / radians, k = 1..T;
                                           or [x, y] rows in every row (headings are then derived
                                           where a convention needs them; PDMS needs yaw);
                                           null only in a video-only row (with a video column)
dt_s           float > 0                   time between trajectory rows
video_path     string, optional            a video file or frame folder, relative to the file
video_frames   list of strings, optional   the video as frame files, relative to the file
mode           string, optional            "trajectory", "video" or "joint"
anything else  scalars, optional           kept as ``Prediction.meta``
=============  ==========================  =====================================================

A NAVSIM submission pickle (``.pkl``: ``{"team_name", ..., "predictions": [{token: Trajectory}]}``) is read
as it is, through stand-ins for NAVSIM's classes (:mod:`vatools.loaders.navsim_submission`).

:func:`validate_predictions` reports every problem it finds (one :class:`Problem` per line, naming token,
column and value); :func:`read_predictions` raises :class:`~vatools.errors.PredictionsFileError` on the
first one. Nothing is dropped silently.
"""

from __future__ import annotations

import difflib
import json
import math
import os
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .errors import PredictionsFileError
from .schema import MODES, Prediction

REQUIRED_COLUMNS = ("token", "trajectory", "dt_s")
OPTIONAL_COLUMNS = ("video_path", "video_frames", "mode")
JSONL_SUFFIXES = (".jsonl", ".json", ".ndjson")
PICKLE_SUFFIXES = (".pkl", ".pickle")


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a predictions file."""

    message: str
    token: str | None = None
    column: str | None = None

    def __str__(self) -> str:
        parts = []
        if self.token is not None:
            parts.append(f"token {self.token!r}")
        if self.column is not None:
            parts.append(f"column {self.column!r}")
        return ": ".join([*parts, self.message])


@dataclass
class ValidationReport:
    """What :func:`validate_predictions` found."""

    path: str
    num_rows: int = 0
    problems: list[Problem] = field(default_factory=list)
    missing_tokens: list[str] = field(default_factory=list)
    predictions: dict = field(default_factory=dict)
    samples: list = field(default_factory=list)

    def raise_on_problems(self) -> None:
        """Raise :class:`PredictionsFileError` naming the first problem (and how many more there are)."""
        if self.problems:
            p = self.problems[0]
            more = (f" (and {len(self.problems) - 1} more problems; `vatools validate` lists them)"
                    if len(self.problems) > 1 else "")
            raise PredictionsFileError(p.message + more, path=self.path, token=p.token, column=p.column)

    @property
    def ok(self) -> bool:
        """Whether the file has no problem and no expected token is missing."""
        return not self.problems and not self.missing_tokens

    def lines(self) -> list[str]:
        """One line per problem, each starting with the file name; the missing count last."""
        out = [f"{self.path}: {p}" for p in self.problems]
        if self.missing_tokens:
            shown = ", ".join(repr(t) for t in self.missing_tokens[:5])
            more = " …" if len(self.missing_tokens) > 5 else ""
            out.append(f"{self.path}: {len(self.missing_tokens)} expected token(s) have no prediction: "
                       f"{shown}{more}")
        return out


def _is_jsonl(path: Path) -> bool:
    return path.suffix.lower() in JSONL_SUFFIXES


def _read_rows(path: Path) -> tuple[list[str], list[dict], list[Problem]]:
    """Columns, rows and the line-level problems of a predictions file (every bad JSON line is reported).

    Raises:
        PredictionsFileError: the file is missing or not readable at all.
    """
    if not path.exists():
        raise PredictionsFileError("file not found", path=str(path))
    if path.suffix.lower() in PICKLE_SUFFIXES:
        return _read_navsim_submission(path)
    if _is_jsonl(path):
        rows, columns, problems = [], {}, []
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise PredictionsFileError(f"not UTF-8 text: {exc}", path=str(path)) from None
        for lineno, line in enumerate(text.splitlines(), 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as exc:
                problems.append(Problem(f"line {lineno}: invalid JSON ({exc.msg})"))
                continue
            if not isinstance(row, dict):
                problems.append(Problem(f"line {lineno}: expected a JSON object"))
                continue
            rows.append(row)
            columns.update(dict.fromkeys(row))
        return list(columns), rows, problems
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise PredictionsFileError(f"not a readable Parquet file ({exc})", path=str(path)) from None
    return table.column_names, table.to_pylist(), []


def _check_number(value) -> str | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"expected a number, got {value!r}"[:120]
    try:
        as_float = float(value)
    except OverflowError:
        return f"number out of range ({str(value)[:20]}…, {len(str(value))} digits)"
    if not math.isfinite(as_float):
        return f"non-finite value {value}"
    return None


def _check_rows(columns: list[str], rows: list[dict], expected: set[str] | None) -> list[Problem]:
    known = REQUIRED_COLUMNS + OPTIONAL_COLUMNS
    unknown = [c for c in columns if c not in known]
    problems = []
    for c in REQUIRED_COLUMNS:
        if c not in columns:
            close = difflib.get_close_matches(c, unknown, n=1, cutoff=0.75)
            hint = f"; column {close[0]!r} looks like a misspelling of it" if close else ""
            problems.append(Problem(f"missing required column (file has {columns}){hint}", column=c))
    for c in unknown:
        close = difflib.get_close_matches(c, known, n=1, cutoff=0.75)
        if close and close[0] in columns:
            continue   # both spellings present: the other one is kept as meta
        if close:
            problems.append(Problem(f"unknown column (did you mean {close[0]!r}?); other extra columns are kept as "
                                    "meta, this one looks like a typo", column=c))
    if any(p.column in REQUIRED_COLUMNS for p in problems):
        return problems
    for c in columns:   # an extra column becomes a typed Parquet column: one type per column
        if c in known:
            continue
        kinds = {"number" if isinstance(r[c], (int, float)) and not isinstance(r[c], bool) else type(r[c]).__name__
                 for r in rows if r.get(c) is not None}
        if len(kinds) > 1:
            problems.append(Problem(f"extra column mixes value types {sorted(kinds)}; give it one type", column=c))
    counts = Counter(r.get("token") for r in rows)
    lengths: Counter = Counter()
    widths: Counter = Counter()
    for r in rows:
        traj = r.get("trajectory")
        if isinstance(traj, list):
            lengths[len(traj)] += 1
            if traj and isinstance(traj[0], (list, tuple)):
                widths[len(traj[0])] += 1
    common_length = lengths.most_common(1)[0][0] if lengths else None
    common_width = widths.most_common(1)[0][0] if widths else 3
    reported_duplicates = set()
    for i, r in enumerate(rows):
        token = r.get("token")
        if not isinstance(token, str) or not token:
            problems.append(Problem(f"row {i}: token must be a non-empty string, got {token!r}", column="token"))
            continue
        if counts[token] > 1 and token not in reported_duplicates:
            reported_duplicates.add(token)
            problems.append(Problem(f"duplicate token ({counts[token]} rows)", token=token, column="token"))
        if expected is not None and token not in expected:
            problems.append(Problem("unknown token (not in the expected token list)", token=token, column="token"))
        traj = r.get("trajectory")
        if traj is None and (r.get("video_path") is not None or r.get("video_frames") is not None):
            pass   # a video-only prediction
        elif not isinstance(traj, list) or not traj:
            problems.append(Problem(f"expected a non-empty list of [x, y, yaw] rows, got {traj!r}", token=token,
                                    column="trajectory"))
        else:
            if len(traj) != common_length:
                problems.append(Problem(f"{len(traj)} steps, while most rows have {common_length} "
                                        "(inconsistent length across rows)", token=token, column="trajectory"))
            for k, step in enumerate(traj):
                if not isinstance(step, (list, tuple)) or len(step) not in (2, 3) or len(step) != common_width:
                    n = len(step) if isinstance(step, (list, tuple)) else type(step).__name__
                    expect = ("3 (x, y, yaw)" if common_width == 3 else "2 (x, y), as most rows")
                    problems.append(Problem(f"row {k} has {n} values, expected {expect}", token=token,
                                            column="trajectory"))
                    break
                bad = next((why for why in map(_check_number, step) if why), None)
                if bad:
                    problems.append(Problem(f"row {k}: {bad}", token=token, column="trajectory"))
                    break
        dt = r.get("dt_s")
        why = _check_number(dt)
        if why is None and dt <= 0:
            why = f"must be positive, got {dt}"
        if why:
            problems.append(Problem(why, token=token, column="dt_s"))
        video = r.get("video_path")
        if video is not None and not isinstance(video, str):
            problems.append(Problem(f"expected a string path, got {video!r}", token=token, column="video_path"))
        frames = r.get("video_frames")
        if frames is not None and not (isinstance(frames, list) and all(isinstance(f, str) for f in frames)):
            problems.append(Problem("expected a list of frame paths", token=token, column="video_frames"))
        mode = r.get("mode")
        if mode is not None and mode not in MODES:
            problems.append(Problem(f"unknown mode {mode!r}; expected one of {MODES}", token=token, column="mode"))
    return problems


def _read_navsim_submission(path: Path) -> tuple[list[str], list[dict], list[Problem]]:
    """A NAVSIM submission pickle as predictions rows (``vatools.loaders.navsim_submission``)."""
    from .errors import DatasetError
    from .loaders.navsim_submission import read_submission

    try:
        sub = read_submission(path)
    except DatasetError as exc:
        raise PredictionsFileError(exc.reason, path=str(path)) from None
    rows = [{"token": t, "trajectory": poses.tolist(), "dt_s": dt} for t, (poses, dt) in sub.trajectories.items()]
    problems = [Problem(message, token=token, column="trajectory") for token, message in sub.problems]
    return list(REQUIRED_COLUMNS), rows, problems


def validate_predictions(path: str | os.PathLike, expected_tokens: Iterable[str] | None = None, *,
                         video_roots: Sequence[str | os.PathLike] = (), videos: bool = True) -> ValidationReport:
    """Check a predictions file; every problem is reported (nothing raises for bad content).

    Video paths are resolved against the file's folder and must stay inside it or one of ``video_roots``
    (``..``, absolute paths and symlinks that lead elsewhere are refused). The report's ``predictions``
    holds the file's rows as :class:`~vatools.schema.Prediction` objects when the file has no problem.
    ``videos=False`` drops the video columns unread (a caller that needs trajectories only).
    """
    path = Path(path)
    report = ValidationReport(path=str(path))
    try:
        columns, rows, problems = _read_rows(path)
    except PredictionsFileError as exc:
        report.problems.append(Problem(exc.reason))
        return report
    report.num_rows = len(rows)
    expected = None if expected_tokens is None else set(expected_tokens)
    report.problems.extend(problems)
    if not videos:
        rows = [{k: v for k, v in r.items() if k not in ("video_path", "video_frames")} for r in rows]
    report.problems.extend(_check_rows(columns, rows, expected))
    report.problems.extend(_contained_paths(rows, path.parent, video_roots))
    if expected is not None:
        # a token whose row has a problem is reported there, not as missing
        present = {r.get("token") for r in rows} | {p.token for p in report.problems if p.token is not None}
        report.missing_tokens = sorted(expected - present)
    if not report.problems:
        report.predictions = _to_predictions(rows, path.parent)
    return report



def read_predictions(path: str | os.PathLike, expected_tokens: Iterable[str] | None = None, *,
                     video_roots: Sequence[str | os.PathLike] = (), videos: bool = True) -> dict[str, Prediction]:
    """Read a predictions file into ``{token: Prediction}``.

    Raises:
        PredictionsFileError: the file is unreadable or a row is invalid (the first problem is named, with the
            count of the others); with ``expected_tokens``, also for unknown tokens (missing ones are the
            caller's policy).
    """
    report = validate_predictions(path, expected_tokens, video_roots=video_roots, videos=videos)
    report.raise_on_problems()
    return report.predictions


def _inside(path: str, roots: Sequence[str]) -> bool:
    real = os.path.realpath(path)
    return any(real == r or real.startswith(r.rstrip(os.sep) + os.sep) for r in roots)


def _contained_paths(rows: list[dict], base: Path, video_roots) -> list[Problem]:
    """Video paths that resolve (symlinks followed) outside the file's folder and the allowed roots."""
    roots = [os.path.realpath(r) for r in (base, *video_roots)]
    problems = []
    for r in rows:
        token = r.get("token")
        for column in ("video_path", "video_frames"):
            value = r.get(column)
            refs = [value] if isinstance(value, str) else (value if isinstance(value, list) else [])
            bad = next((f for f in refs if isinstance(f, str) and not _inside(str(base / f), roots)), None)
            if bad is not None:
                problems.append(Problem(f"path {bad!r} leads outside the predictions file's folder (pass --video-root "
                                        "DIR to allow a folder of videos elsewhere)", token=token, column=column))
    return problems


def _to_predictions(rows: list[dict], base: Path) -> dict[str, Prediction]:
    out = {}
    for r in rows:
        video = r.get("video_path")
        video = None if video is None else str(base / video)
        if r.get("video_frames") is not None:
            video = tuple(str(base / f) for f in r["video_frames"])
        meta = {k: v for k, v in r.items() if k not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS and v is not None}
        out[r["token"]] = Prediction(
            token=r["token"],
            trajectory=None if r["trajectory"] is None else np.asarray(r["trajectory"], dtype=np.float64),
            dt_s=float(r["dt_s"]),
            video=video, mode=r.get("mode"), meta=meta)
    return out


def _rows_for(predictions, base: Path) -> list[dict]:
    rows = []
    for p in predictions:
        traj = None if p.trajectory is None else np.asarray(p.trajectory, dtype=np.float64).tolist()
        row = {"token": p.token, "trajectory": traj, "dt_s": float(p.dt_s)}
        if isinstance(p.video, np.ndarray):
            raise PredictionsFileError("a video array cannot go into a predictions file; save it and pass "
                                       "its path", token=p.token, column="video_path")
        rel = lambda f: os.path.relpath(os.path.abspath(f), os.path.abspath(base))  # noqa: E731
        if isinstance(p.video, tuple):
            if any(isinstance(f, np.ndarray) for f in p.video):
                raise PredictionsFileError("video frames given as arrays cannot go into a predictions file; "
                                           "save them and pass their paths", token=p.token, column="video_frames")
            row["video_frames"] = [rel(f) for f in p.video]
        elif p.video is not None:
            row["video_path"] = rel(p.video)
        if p.mode is not None:
            row["mode"] = p.mode
        for k, v in p.meta.items():
            if k in row or k in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
                raise PredictionsFileError(f"meta key {k!r} clashes with a reserved column", token=p.token,
                                           column=k)
            row[k] = v
        rows.append(row)
    return rows


def write_predictions(path: str | os.PathLike, predictions: Iterable[Prediction] | Mapping[str, Prediction]) -> Path:
    """Write predictions atomically; the suffix picks the format (``.parquet`` or ``.jsonl``)."""
    path = Path(path)
    if isinstance(predictions, Mapping):
        predictions = predictions.values()
    rows = _rows_for(list(predictions), path.parent)
    if _is_jsonl(path):
        data = "".join(json.dumps(r, allow_nan=False) + "\n" for r in rows).encode()
        atomic_write(path, data)
        return path
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns: dict[str, list] = {c: [] for c in REQUIRED_COLUMNS}
    for r in rows:
        for c in r:
            columns.setdefault(c, [])
    for r in rows:
        for c, values in columns.items():
            values.append(r.get(c))
    schema_fields = [pa.field("token", pa.string()), pa.field("trajectory", pa.list_(pa.list_(pa.float64()))),
                     pa.field("dt_s", pa.float64())]
    arrays = [pa.array(columns["token"], pa.string()),
              pa.array(columns["trajectory"], pa.list_(pa.list_(pa.float64()))),
              pa.array(columns["dt_s"], pa.float64())]
    for c, values in columns.items():
        if c in REQUIRED_COLUMNS:
            continue
        arr = pa.array(values)
        schema_fields.append(pa.field(c, arr.type))
        arrays.append(arr)
    table = pa.Table.from_arrays(arrays, schema=pa.schema(schema_fields))
    atomic_write(path, lambda f: pq.write_table(table, f))
    return path


def read_token_list(path: str | os.PathLike) -> list[str]:
    """Tokens from a text file, one per line (blank lines and ``#`` comments ignored)."""
    path = Path(path)
    if not path.exists():
        raise PredictionsFileError("token list not found", path=str(path))
    tokens = []
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            tokens.append(line)
    return tokens
