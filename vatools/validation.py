"""One validation behind ``vatools validate`` and ``vatools score``: a file one accepts, the other scores.

Three layers, every problem reported (one :class:`~vatools.io.Problem` each, naming token and column):

1. the file: readable, every JSON line, required columns (a misspelt one is named), per-row types and shapes,
   duplicates, unknown tokens (:func:`vatools.io.validate_predictions`);
2. the dataset: the expected tokens, with the missing ones listed;
3. every requested metric family's requirements on the samples it would score (:meth:`MetricFamily.check`):
   the step length and count the planning presets score, PDMS's 8 (x, y, yaw) poses at 0.5 s, video files.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

from .errors import PredictionsFileError
from .families import ScoringContext
from .io import Problem, ValidationReport, validate_predictions


def validate(predictions, *, loader=None, families: Sequence = (), expected_tokens=None,
             video_roots: Sequence = ()) -> ValidationReport:
    """Check a predictions file (or a ``{token: Prediction}`` mapping) against ``loader`` and ``families``.

    ``expected_tokens`` defaults to the loader's tokens. The report's ``predictions`` and ``samples`` (the
    loaded samples of the predicted tokens, in dataset order) are what scoring uses next.
    """
    if expected_tokens is None and loader is not None:
        expected_tokens = loader.tokens()
    if isinstance(predictions, (str, os.PathLike)):
        report = validate_predictions(predictions, expected_tokens, video_roots=video_roots)
    elif isinstance(predictions, Mapping):
        report = ValidationReport(path="(predictions)", num_rows=len(predictions), predictions=dict(predictions))
        if expected_tokens is not None:
            expected = set(expected_tokens)
            report.problems += [Problem("unknown token (not in the expected token list)", token=t, column="token")
                                for t in predictions if t not in expected]
            report.missing_tokens = sorted(expected - set(predictions))
    else:
        raise PredictionsFileError(f"predictions must be a file path or a {{token: Prediction}} mapping, got "
                                   f"{type(predictions).__name__}")
    if report.problems or loader is None:
        return report
    order = expected_tokens if expected_tokens is not None else loader.tokens()
    report.samples = list(loader.iter_samples([t for t in order if t in report.predictions]))
    context = ScoringContext(loader)
    for family in families:
        family.prepare(context)
        try:
            chosen = family.select(context, report.samples, report.predictions)
        except PredictionsFileError as exc:
            report.problems.append(Problem(exc.reason, token=exc.token, column=exc.field))
            continue
        if not isinstance(chosen, str):
            report.problems += family.check(context, chosen, report.predictions)
    return report
