"""Plain-text tables of run summaries (Markdown)."""

from __future__ import annotations

from typing import Sequence


def _fmt(value, digits: int) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence], digits: int = 3) -> str:
    """A Markdown table; numbers are formatted with ``digits`` decimals, None as an en dash."""
    cells = [[c if isinstance(c, str) else _fmt(c, digits) for c in row] for row in rows]
    widths = [max(len(str(h)), *(len(r[i]) for r in cells)) if cells else len(str(h)) for i, h in enumerate(header)]
    line = lambda items: "| " + " | ".join(str(x).ljust(w) for x, w in zip(items, widths)) + " |"  # noqa: E731
    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), sep, *(line(r) for r in cells)])


def metrics_table(runs: Sequence[tuple[str, dict]], metric_names: Sequence[str], digits: int = 3) -> str:
    """One row per ``(label, summary)``, one column per metric name."""
    rows = [[label, *[summary["metrics"].get(m, {}).get("value") for m in metric_names]] for label, summary in runs]
    return markdown_table(["model", *metric_names], rows, digits)
