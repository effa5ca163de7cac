"""Tables of run summaries: plain Markdown, and the paper layouts (Markdown, LaTeX, CSV) of ``vatools table``."""

from __future__ import annotations

from dataclasses import dataclass, field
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


# ------------------------------------------------------------------------------------------ paper layouts
LAYOUTS = ("planning", "navsim", "video", "consistency", "efficiency")
FORMATS = ("md", "latex", "csv")

# (metric key, column title, scale, digits)
_COLUMNS = {
    "planning": [("L2@1s", "L2 1s", 1, 2), ("L2@2s", "L2 2s", 1, 2), ("L2@3s", "L2 3s", 1, 2),
                 ("L2@avg", "L2 Avg.", 1, 2), ("Col@1s", "Col. 1s", 100, 2), ("Col@2s", "Col. 2s", 100, 2),
                 ("Col@3s", "Col. 3s", 100, 2), ("Col@avg", "Col. Avg.", 100, 2)],
    "navsim": [("pdms/no_at_fault_collisions", "NC", 100, 1), ("pdms/drivable_area_compliance", "DAC", 100, 1),
               ("pdms/time_to_collision_within_bound", "TTC", 100, 1), ("pdms/comfort", "C", 100, 1),
               ("pdms/ego_progress", "EP", 100, 1), ("pdms", "PDMS", 100, 1)],
    "video": [("fid", "FID", 1, 1), ("fvd", "FVD", 1, 1)],
}
_CAPTIONS = {
    "planning": "Open-loop planning: L2 (m) and collision rate (%)",
    "navsim": "NAVSIM PDM Score and its sub-scores (x100)",
    "video": "Future-video quality",
    "consistency": "Video-action consistency: Sim(2)-aligned Avg. L2 (m) of VO on the generated video vs the "
                   "predicted trajectory",
    "efficiency": "Inference efficiency",
}


@dataclass
class PaperTable:
    """A table ready to render: ``rows`` of (label, values...), ``best`` (row, column) cells, a caption."""

    header: list[str]
    rows: list[list]
    digits: list[int]
    best: set = field(default_factory=set)
    caption: str = ""


def run_label(summary: dict) -> str:
    label = summary["model"].get("label") or summary["model"]["name"]
    mode = summary.get("config", {}).get("mode")
    return label if mode in (None, "trajectory") else f"{label} ({mode})"


def _protocol_of(runs, key: str, title: str) -> str | None:
    protocols = {summary["metrics"][key].get("protocol") for _, summary in runs if key in summary["metrics"]}
    if len(protocols) > 1:
        raise ValueError(f"column {title!r} mixes protocols {sorted(map(str, protocols))}; tabulate runs of one "
                         "protocol per column")
    return next(iter(protocols), None)


def _mark_best(rows, columns_hib) -> set:
    best = set()
    for j, hib in enumerate(columns_hib, start=1):
        values = [r[j] for r in rows if r[j] is not None and r[j] == r[j]]
        if len(values) < 2:
            continue
        target = max(values) if hib else min(values)
        best |= {(i, j) for i, r in enumerate(rows) if r[j] == target}
    return best


def build_table(runs: Sequence[tuple[str, dict]], layout: str) -> PaperTable:
    """The paper layout ``layout`` of ``(label, summary)`` runs (rows in the given order)."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; expected one of {LAYOUTS}")
    if layout == "consistency":
        return _consistency_table(runs)
    if layout == "efficiency":
        return _efficiency_table(runs)
    cols = _COLUMNS[layout]
    protocols, rows, hib = [], [], []
    for key, title, _, _ in cols:
        protocols.append(_protocol_of(runs, key, title))
    for label, summary in runs:
        m = summary["metrics"]
        rows.append([label, *[m[k]["value"] * scale if k in m and m[k]["value"] is not None else None
                              for k, _, scale, _ in cols]])
    for key, _, _, _ in cols:
        hib.append(next((s["metrics"][key]["higher_is_better"] for _, s in runs if key in s["metrics"]), False))
    datasets = sorted({f"{s['dataset']['name']}" + (f" {s['dataset']['split']}" if s["dataset"].get("split") else "")
                       for _, s in runs})
    used = sorted({p for p in protocols if p})
    caption = f"{_CAPTIONS[layout]} on {', '.join(datasets)}; protocol {', '.join(used) or 'n/a'}."
    return PaperTable(["Method", *[c[1] for c in cols]], rows, [c[3] for c in cols], _mark_best(rows, hib), caption)


def _consistency_table(runs) -> PaperTable:
    datasets, by_label = [], {}
    for label, s in runs:
        name = s["dataset"]["name"]
        if name not in datasets:
            datasets.append(name)
        by_label.setdefault(label, {})[name] = s["metrics"].get("consistency_sim2", {}).get("value")
    _protocol_of(runs, "consistency_sim2", "consistency")
    rows = []
    for label, values in by_label.items():
        vals = [values.get(d) for d in datasets]
        known = [v for v in vals if v is not None]
        rows.append([label, *vals, sum(known) / len(known) if len(known) == len(vals) and known else None])
    header = ["Method", *datasets, "Avg."]
    return PaperTable(header, rows, [3] * (len(header) - 1), _mark_best(rows, [False] * (len(header) - 1)),
                      f"{_CAPTIONS['consistency']}; protocol consistency_sim2.")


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
                      f"{_CAPTIONS['efficiency']}: model inference time per sample (batched as run) and the "
                      "process's peak resident memory; speed-up relative to the first row.")


def render_table(table: PaperTable, fmt: str = "md") -> str:
    """``table`` as Markdown (best in bold, caption below), LaTeX (booktabs, ``\\textbf``) or CSV."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; expected one of {FORMATS}")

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
