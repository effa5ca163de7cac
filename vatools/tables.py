"""Tables of run summaries: plain Markdown, and the paper layouts (Markdown, LaTeX, CSV) of ``vatools table``.

The layouts come from the metric families (:attr:`vatools.families.MetricFamily.layouts`: planning, navsim,
consistency, video, and any third party's), plus ``efficiency`` (the runner's timing). A column never mixes
protocols (name and version).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from .errors import ConfigError

FORMATS = ("md", "latex", "csv")
EFFICIENCY_CAPTION = "Inference efficiency"


def _fmt(value, digits: int) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence], digits: int = 3) -> str:
    """A Markdown table; numbers are formatted with ``digits`` decimals, None as an en dash."""
    cells = [[c if isinstance(c, str) else _fmt(c, digits) for c in row] for row in rows]
    widths = [max(len(str(h)), *(len(r[i]) for r in cells)) if cells else len(str(h)) for i, h in enumerate(header)]
    line = lambda items: "| " + " | ".join(str(x).ljust(w) for x, w in zip(items, widths, strict=True)) + " |"  # noqa: E731
    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), sep, *(line(r) for r in cells)])


@dataclass
class PaperTable:
    """A table ready to render: ``rows`` of (label, values...), ``best`` (row, column) cells, a caption."""

    header: list[str]
    rows: list[list]
    digits: list[int]
    best: set = field(default_factory=set)
    caption: str = ""


def run_label(summary: dict) -> str:
    """The row label of a run: the model's label or name, with the mode unless it is ``trajectory``."""
    label = summary["model"].get("label") or summary["model"]["name"]
    mode = summary.get("config", {}).get("mode")
    return label if mode in (None, "trajectory") else f"{label} ({mode})"


def _protocol_key(record) -> tuple | None:
    """``(name, version)`` of a metric record's protocol (``(name, None)`` for schema-1 strings)."""
    p = record.get("protocol")
    if p is None:
        return None
    return (p.get("name"), p.get("version")) if isinstance(p, dict) else (p, None)


def _protocol_of(runs, key: str, title: str) -> str | None:
    found = {_protocol_key(summary["metrics"][key]) for _, summary in runs if key in summary["metrics"]}
    if len(found) > 1:
        shown = sorted(f"{n} v{v}" if v is not None else str(n) for n, v in found)
        raise ConfigError(f"column {title!r} mixes protocols {shown}; tabulate runs of one protocol per column")
    return next(iter(found), (None, None))[0]


def _mark_best(rows, columns_hib) -> set:
    best = set()
    for j, hib in enumerate(columns_hib, start=1):
        values = [r[j] for r in rows if r[j] is not None and r[j] == r[j]]
        if len(values) < 2:
            continue
        target = max(values) if hib else min(values)
        best |= {(i, j) for i, r in enumerate(rows) if r[j] == target}
    return best


def layouts() -> dict:
    """Every table layout by name: the registered metric families' layouts, then ``efficiency``."""
    from .families import family_names
    from .registry import metric_families

    out = {}
    for name in family_names():
        for layout in metric_families.get(name).layouts:
            out[layout.name] = layout
    out["efficiency"] = None
    return out


def build_table(runs: Sequence[tuple[str, dict]], layout: str) -> PaperTable:
    """The paper layout ``layout`` of ``(label, summary)`` runs (rows in the given order)."""
    known = layouts()
    if layout not in known:
        raise ConfigError(f"unknown layout {layout!r}; expected one of {tuple(known)}")
    if layout == "efficiency":
        return _efficiency_table(runs)
    spec = known[layout]
    if spec.style == "per_dataset":
        return _per_dataset_table(runs, spec)
    cols = spec.columns
    protocols = [_protocol_of(runs, c.key, c.title) for c in cols]
    rows = []
    for label, summary in runs:
        m = summary["metrics"]
        rows.append([label, *[m[c.key]["value"] * c.scale if c.key in m and m[c.key]["value"] is not None else None
                              for c in cols]])
    hib = [next((s["metrics"][c.key]["higher_is_better"] for _, s in runs if c.key in s["metrics"]), False)
           for c in cols]
    datasets = sorted({f"{s['dataset']['name']}" + (f" {s['dataset']['split']}" if s["dataset"].get("split") else "")
                       for _, s in runs})
    used = sorted({p for p in protocols if p})
    caption = f"{spec.caption} on {', '.join(datasets)}; protocol {', '.join(used) or 'n/a'}."
    return PaperTable(["Method", *[c.title for c in cols]], rows, [c.digits for c in cols], _mark_best(rows, hib),
                      caption)


def _per_dataset_table(runs, spec) -> PaperTable:
    """One row per label, the layout's first metric in one column per dataset, and their average."""
    key, digits = spec.columns[0].key, spec.columns[0].digits
    datasets, by_label = [], {}
    for label, s in runs:
        name = s["dataset"]["name"]
        if name not in datasets:
            datasets.append(name)
        by_label.setdefault(label, {})[name] = s["metrics"].get(key, {}).get("value")
    protocol = _protocol_of(runs, key, spec.name)
    rows = []
    for label, values in by_label.items():
        vals = [values.get(d) for d in datasets]
        known = [v for v in vals if v is not None]
        rows.append([label, *vals, sum(known) / len(known) if len(known) == len(vals) and known else None])
    header = ["Method", *datasets, "Avg."]
    return PaperTable(header, rows, [digits] * (len(header) - 1), _mark_best(rows, [False] * (len(header) - 1)),
                      f"{spec.caption}; protocol {protocol or 'n/a'}.")


def _efficiency_table(runs) -> PaperTable:
    rows = []
    base = None
    for label, s in runs:
        t = s.get("timing", {})
        ms = t.get("predict_ms_per_sample")
        base = base if base is not None else ms
        rows.append([label, ms, (base / ms) if ms and base else None, t.get("peak_rss_mb")])
    return PaperTable(["Method", "Latency (ms/sample)", "Speed-up", "Peak RSS (MB)"], rows, [3, 2, 0],
                      _mark_best(rows, [False, True, False]),
                      f"{EFFICIENCY_CAPTION}: model inference time per sample (batched as run) and the "
                      "process's peak resident memory; speed-up relative to the first row.")


def render_table(table: PaperTable, fmt: str = "md") -> str:
    r"""``table`` as Markdown (best in bold, caption below), LaTeX (booktabs, ``\textbf``) or CSV."""
    if fmt not in FORMATS:
        raise ConfigError(f"unknown format {fmt!r}; expected one of {FORMATS}")

    def cell(i, j, v, bold_open, bold_close):
        if j == 0:
            return str(v)
        text = "–" if v is None else f"{v:.{table.digits[j - 1]}f}"
        return f"{bold_open}{text}{bold_close}" if (i, j) in table.best else text

    if fmt == "csv":
        import csv
        import io
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(table.header)
        for r in table.rows:
            w.writerow([r[0], *["" if v is None else repr(float(v)) for v in r[1:]]])
        return buf.getvalue()
    if fmt == "md":
        rows = [[cell(i, j, v, "**", "**") for j, v in enumerate(r)] for i, r in enumerate(table.rows)]
        return markdown_table(table.header, rows) + f"\n\n{table.caption}\n"
    esc = lambda t: str(t).replace("&", r"\&").replace("%", r"\%").replace("_", r"\_")  # noqa: E731
    lines = [r"\begin{table}[t]", r"\centering", rf"\caption{{{esc(table.caption)}}}",
             r"\begin{tabular}{l" + "r" * (len(table.header) - 1) + "}", r"\toprule",
             " & ".join(esc(h) for h in table.header) + r" \\", r"\midrule"]
    for i, r in enumerate(table.rows):
        lines.append(" & ".join(esc(r[0]) if j == 0 else cell(i, j, v, r"\textbf{", "}")
                                for j, v in enumerate(r)) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"
