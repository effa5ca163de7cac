"""NAVSIM ``run_pdm_score`` CSV files: read, re-aggregate, check, and produce (v1); read and check (v2).

v2 (NAVSIM main): ``run_pdm_score_one_stage`` writes the :data:`V2_COLUMNS` and ``score`` with a final
``average_all_frames`` row; ``run_pdm_score`` (two-stage) writes each column twice, ``*_stage_one`` for the
original frames and ``*_stage_two`` for the synthetic follow-ups, and three summary rows (see
:func:`reaggregate_v2`). :func:`csv_layout` tells the three layouts apart by their header.

v1 layout (pandas ``to_csv`` defaults): an unnamed integer index column, then ``token, valid`` and the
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

from .. import protocols
from ..errors import MetricError
from .aggregate import column_means
from .scene import RESULT_COLUMNS, V2_RESULT_COLUMNS, PDMSResult, epdms

AVERAGE_TOKEN = "average"


class NavsimCsvError(MetricError):
    """A NAVSIM CSV that cannot be read or whose average row disagrees with its rows."""


def _bool(text: str, path, line: int) -> bool:
    if text in ("True", "true", "1"):
        return True
    if text in ("False", "false", "0"):
        return False
    raise NavsimCsvError(f"{path}: line {line}: column 'valid' must be True or False, got {text!r}")


def _metric_cells(cells: Sequence[str], names: Sequence[str], path, line: int, token: str) -> dict:
    """``{name: float}`` of a row's metric cells (NaN when empty), naming the file, line, token and column."""
    out = {}
    for name, cell in zip(names, cells, strict=True):
        try:
            out[name] = float(cell) if cell != "" else math.nan
        except ValueError:
            raise NavsimCsvError(f"{path}: line {line} (token {token!r}): column {name!r} is not a number: "
                                 f"{cell!r}") from None
    return out


def _check_unique(rows: Sequence[dict], path) -> None:
    tokens = [str(r["token"]) for r in rows]
    if len(set(tokens)) != len(tokens):
        dup = sorted({t for t in tokens if tokens.count(t) > 1})
        raise NavsimCsvError(f"{path}: duplicate tokens {dup[:5]}")


def _disagreements(means: dict, summary: dict, names: Sequence[str], tolerance: float) -> dict:
    """``{name: (recomputed, written)}`` where a summary row's value differs from the recomputed mean."""
    out = {}
    for name in names:
        a, b = means[name], summary[name]
        if not (abs(a - b) <= tolerance or (math.isnan(a) and math.isnan(b))):
            out[name] = (a, b)
    return out


def _failed(rows: Sequence[dict], path, allow_missing: bool) -> list[str]:
    """Tokens of the failed rows; an error unless ``allow_missing`` (NAVSIM excludes them from the means)."""
    failed = [r["token"] for r in rows if not r["valid"]]
    if failed and not allow_missing:
        raise NavsimCsvError(f"{path}: {len(failed)} failed scenes (valid=False), e.g. {failed[:3]}; pass "
                             "allow_missing to exclude them as NAVSIM does")
    return failed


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
        row = {"token": cells[1], "valid": _bool(cells[2], path, line),
               **_metric_cells(cells[3:], RESULT_COLUMNS, path, line, cells[1])}
        if row["token"] == AVERAGE_TOKEN:
            average = row
        else:
            rows.append(row)
    _check_unique(rows, path)
    return rows, average


def reaggregate(path, *, allow_missing: bool = False, tolerance: float = 1e-12) -> dict:
    """Re-aggregate a NAVSIM v1 CSV and check it against the file's own ``average`` row.

    Failed rows (``valid=False``) are an error unless ``allow_missing`` (then excluded from the means, as
    NAVSIM does). Each row is checked against ``score == NC * DAC * (5 EP + 5 TTC + 2 C) / 12``.
    """
    rows, average = read_navsim_csv(path)
    failed = _failed(rows, path, allow_missing)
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
        mismatch = _disagreements(means, average, RESULT_COLUMNS, tolerance)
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


def navsim_csv(results: Sequence[PDMSResult], layout: str = "v1") -> str:
    """Per-scene results as the text of NAVSIM's CSV (same columns and summary row).

    ``layout`` ``"v1"`` (``run_pdm_score`` v1.1, ``average`` row) or ``"v2_one_stage"``
    (``run_pdm_score_one_stage``, ``average_all_frames`` row); both rows are column means with NaN skipped.
    """
    if layout not in ("v1", "v2_one_stage"):
        raise NavsimCsvError(f"navsim_csv writes the v1 or v2_one_stage layout, not {layout!r}")
    columns = LAYOUTS[layout][2:]
    rows = [r.row(columns) for r in results]
    for r in rows:
        if not r["valid"]:
            r.update({c: math.nan for c in columns})
    summary = AVERAGE_TOKEN if layout == "v1" else V2_AVERAGE_TOKEN
    avg = {"token": summary, "valid": all(r["valid"] for r in rows), **column_means(rows, columns)}
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["", "token", "valid", *columns])
    for i, r in enumerate(rows + [avg]):
        writer.writerow([i, r["token"], _cell(r["valid"]), *(_cell(r[c]) for c in columns)])
    return buf.getvalue()


# ------------------------------------------------------------------------------------------ NAVSIM v2
#: EPDMS columns of NAVSIM v2 (main), in its CSV order: multipliers, then weighted metrics
V2_COLUMNS = V2_RESULT_COLUMNS[:-1]
#: NAVSIM main's weights (``PDMScorerConfig``)
V2_WEIGHTS = protocols.load("pdms", "navsim_v2_one_stage")["weights"]
V2_AVERAGE_TOKEN = "average_all_frames"
V2_STAGE_TOKENS = ("extended_pdm_score_stage_one", "extended_pdm_score_stage_two", "extended_pdm_score_combined")
#: the layouts a NAVSIM PDMS CSV can have, by header
LAYOUTS = {"v1": ("token", "valid", *RESULT_COLUMNS),
           "v2_one_stage": ("token", "valid", *V2_COLUMNS, "score"),
           "v2_two_stage": ("token", "valid", *(f"{c}_stage_one" for c in V2_COLUMNS),
                            *(f"{c}_stage_two" for c in V2_COLUMNS), "score")}


def csv_layout(path) -> str:
    """``v1``, ``v2_one_stage`` or ``v2_two_stage``: the layout of a NAVSIM CSV, from its header."""
    try:
        with open(path, newline="") as f:
            header = next(csv.reader(f), None)
    except OSError as exc:
        raise NavsimCsvError(f"{path}: cannot read: {exc}") from exc
    for name, columns in LAYOUTS.items():
        if header is not None and tuple(header[1:]) == columns and header[0] in ("", "Unnamed: 0"):
            return name
    raise NavsimCsvError(f"{path}: not a NAVSIM PDMS CSV (v1, v2 one-stage or v2 two-stage): header {header}")


def read_navsim_v2_csv(path) -> tuple[str, list[dict], dict]:
    """``(layout, rows, summary_rows)`` of a NAVSIM v2 CSV (``run_pdm_score_one_stage`` or ``run_pdm_score``).

    Metric cells are floats (NaN when empty). Summary rows are keyed by token: ``average_all_frames``
    (one-stage) or the three ``extended_pdm_score_*`` rows (two-stage). A v1 ``average`` row, or a summary
    row of the other v2 layout, is refused: the file mixes layouts.
    """
    layout = csv_layout(path)
    if layout == "v1":
        raise NavsimCsvError(f"{path}: a NAVSIM v1 CSV; read it with read_navsim_csv")
    columns = LAYOUTS[layout]
    summary_tokens = (V2_AVERAGE_TOKEN,) if layout == "v2_one_stage" else V2_STAGE_TOKENS
    foreign = {AVERAGE_TOKEN, V2_AVERAGE_TOKEN, *V2_STAGE_TOKENS} - set(summary_tokens)
    rows: list[dict] = []
    summaries: dict[str, dict] = {}
    with open(path, newline="") as f:
        reader = csv.reader(f)
        next(reader)
        for line, cells in enumerate(reader, start=2):
            if not cells:
                continue
            if len(cells) != len(columns) + 1:
                raise NavsimCsvError(f"{path}: line {line}: {len(cells)} cells, expected {len(columns) + 1} "
                                     f"({layout})")
            token = cells[1]
            if token in foreign:
                raise NavsimCsvError(f"{path}: line {line}: summary row {token!r} does not belong in a {layout} "
                                     "file (v1 and v2 rows or layouts mixed)")
            row = {"token": token, "valid": _bool(cells[2], path, line),
                   **_metric_cells(cells[3:], columns[2:], path, line, token)}
            if token in summary_tokens:
                summaries[token] = row
            else:
                rows.append(row)
    _check_unique(rows, path)
    return layout, rows, summaries


def reaggregate_v2(path, *, allow_missing: bool = False, tolerance: float = 1e-12) -> dict:
    """Re-aggregate a NAVSIM v2 CSV and check it against its own summary rows.

    One-stage: every row's ``score`` against :func:`~.scene.epdms`, and each column's mean (NaN skipped, as
    pandas) against the ``average_all_frames`` row: exactly what NAVSIM computes, so any difference is a
    finding. Two-stage: each row's score against its stage's columns, and the stage-one column means against
    the ``extended_pdm_score_stage_one`` row (equal when every original frame is one member of one group, as
    in the released splits). The stage-two and combined rows weight the synthetic follow-up scenes by their
    distance to the stage-one endpoint and group them by the split's ``reactive_all_mapping``, neither of
    which the CSV holds: they are reported as read, not recomputed.
    """
    layout, rows, summaries = read_navsim_v2_csv(path)
    failed = _failed(rows, path, allow_missing)
    bad_rows = []
    for r in rows:
        if not r["valid"]:
            continue
        for suffix in (("",) if layout == "v2_one_stage" else ("_stage_one", "_stage_two")):
            metrics = {c: r[f"{c}{suffix}"] for c in V2_COLUMNS}
            if all(math.isnan(metrics[c]) for c in V2_COLUMNS[:4]):
                continue                     # this stage's columns are empty on this row
            if abs(epdms(metrics, V2_WEIGHTS) - r["score"]) > 1e-9:
                bad_rows.append(r["token"])
    names = LAYOUTS[layout][2:]
    means = column_means(rows, names)
    check = summaries.get(V2_AVERAGE_TOKEN if layout == "v2_one_stage" else "extended_pdm_score_stage_one")
    checked = names if layout == "v2_one_stage" else [n for n in names if n.endswith("_stage_one")]
    mismatch = _disagreements(means, check, checked, tolerance) if check is not None else {}
    reported = {token: row["score"] for token, row in summaries.items()}
    return {"layout": layout, "metrics": means, "n_rows": len(rows), "n_scored": len(rows) - len(failed),
            "n_failed": len(failed), "failed_tokens": failed, "summary_rows": sorted(summaries),
            "summary_scores": reported, "average_mismatch": mismatch, "score_formula_violations": bad_rows,
            "has_average_row": check is not None}
