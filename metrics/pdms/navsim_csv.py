"""NAVSIM v1 ``run_pdm_score`` CSV files: read, re-aggregate, check, and produce.

Layout (pandas ``to_csv`` defaults): an unnamed integer index column, then ``token, valid`` and the
:data:`~vatools.metrics.pdms.RESULT_COLUMNS`; failed scenes have ``valid=False`` and empty metric cells; the
last row has ``token="average"``, ``valid = all(valid)`` and each column's mean over the valid rows. Row order
is arbitrary (key by token). Values are written with full ``repr`` precision, so they round-trip exactly.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import MetricError
from .scene import RESULT_COLUMNS, PDMSResult

AVERAGE_TOKEN = "average"


class NavsimCsvError(MetricError):
    """A NAVSIM CSV that cannot be read or whose average row disagrees with its rows."""


def _bool(text: str, path, line: int) -> bool:
    if text in ("True", "true", "1"):
        return True
    if text in ("False", "false", "0"):
        return False
    raise NavsimCsvError(f"{path}: line {line}: column 'valid' must be True or False, got {text!r}")


def read_navsim_csv(path) -> tuple[list[dict], dict | None]:
    """``(rows, average_row)`` of a NAVSIM v1 CSV; metric cells are floats (NaN when empty)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise NavsimCsvError(f"{path}: cannot read: {exc}") from exc
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    expected = ["", "token", "valid", *RESULT_COLUMNS]
    if header is None or header[1:] != expected[1:] or header[0] not in ("", "Unnamed: 0"):
        raise NavsimCsvError(f"{path}: not a NAVSIM v1 PDMS CSV: header {header} (expected {expected})")
    rows, average = [], None
    for line, cells in enumerate(reader, start=2):
        if not cells:
            continue
        if len(cells) != len(expected):
            raise NavsimCsvError(f"{path}: line {line}: {len(cells)} cells, expected {len(expected)}")
        row = {"token": cells[1], "valid": _bool(cells[2], path, line)}
        for name, cell in zip(RESULT_COLUMNS, cells[3:], strict=True):
            try:
                row[name] = float(cell) if cell != "" else math.nan
            except ValueError:
                raise NavsimCsvError(f"{path}: line {line} (token {cells[1]!r}): column {name!r} is not a number: "
                                     f"{cell!r}") from None
        if row["token"] == AVERAGE_TOKEN:
            average = row
        else:
            rows.append(row)
    tokens = [str(r["token"]) for r in rows]
    if len(set(tokens)) != len(tokens):
        dup = sorted({t for t in tokens if tokens.count(t) > 1})
        raise NavsimCsvError(f"{path}: duplicate tokens {dup[:5]}")
    return rows, average


def column_means(rows: Sequence[dict]) -> dict:
    """NAVSIM's average row: per column, the mean of the non-NaN values in file order."""
    out = {}
    for name in RESULT_COLUMNS:
        values = np.array([r[name] for r in rows], np.float64)
        values = values[~np.isnan(values)]
        out[name] = float(values.mean()) if len(values) else math.nan
    return out


def reaggregate(path, *, allow_missing: bool = False, tolerance: float = 1e-12) -> dict:
    """Re-aggregate a NAVSIM v1 CSV and check it against the file's own ``average`` row.

    Failed rows (``valid=False``) are an error unless ``allow_missing`` (then excluded from the means, as
    NAVSIM does). Each row is checked against ``score == NC * DAC * (5 EP + 5 TTC + 2 C) / 12``.
    """
    rows, average = read_navsim_csv(path)
    failed = [r["token"] for r in rows if not r["valid"]]
    if failed and not allow_missing:
        raise NavsimCsvError(f"{path}: {len(failed)} failed scenes (valid=False), e.g. {failed[:3]}; pass "
                             "allow_missing to exclude them as NAVSIM does")
    bad_rows = []
    for r in rows:
        if not r["valid"]:
            continue
        expect = (r["no_at_fault_collisions"] * r["drivable_area_compliance"]
                  * (5 * r["ego_progress"] + 5 * r["time_to_collision_within_bound"] + 2 * r["comfort"]) / 12)
        if abs(expect - r["score"]) > 1e-9:
            bad_rows.append(r["token"])
    means = column_means(rows)
    mismatch = {}
    if average is not None:
        for name in RESULT_COLUMNS:
            a, b = means[name], average[name]
            if not (abs(a - b) <= tolerance or (math.isnan(a) and math.isnan(b))):
                mismatch[name] = (a, b)
        if average["valid"] != (not failed):
            mismatch["valid"] = (not failed, average["valid"])
    return {"metrics": means, "n_rows": len(rows), "n_scored": len(rows) - len(failed), "n_failed": len(failed),
            "failed_tokens": failed, "has_average_row": average is not None, "average_row": average,
            "average_mismatch": mismatch, "score_formula_violations": bad_rows}


def _cell(value) -> str:
    if isinstance(value, bool):
        return str(value)
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return repr(float(value))


def navsim_csv(results: Sequence[PDMSResult]) -> str:
    """Per-scene results as the text of NAVSIM's CSV (same columns and ``average`` row)."""
    rows = [r.row() for r in results]
    for r in rows:
        if not r["valid"]:
            r.update({c: math.nan for c in RESULT_COLUMNS})
    avg = {"token": AVERAGE_TOKEN, "valid": all(r["valid"] for r in rows), **column_means(rows)}
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["", "token", "valid", *RESULT_COLUMNS])
    for i, r in enumerate(rows + [avg]):
        writer.writerow([i, r["token"], _cell(r["valid"]), *(_cell(r[c]) for c in RESULT_COLUMNS)])
    return buf.getvalue()
