"""Tables of run summaries: plain Markdown, and the paper layouts (Markdown, LaTeX, CSV) of ``vatools table``.

The layouts come from the metric families (:attr:`vatools.families.MetricFamily.layouts`: planning, navsim,
consistency, video, and any third party's), plus ``efficiency`` (the runner's timing). A column never mixes
protocols (name and version).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from .errors import ConfigError

FORMATS = ("md", "latex", "csv", "html")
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
    higher_is_better: list = field(default_factory=list)


#: the mark of a privileged row (an oracle that saw the ground truth), explained in the caption
PRIVILEGED_MARK = "†"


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


def _token_set(summary: dict) -> tuple:
    d = summary["dataset"]
    return d["name"], d.get("split"), d["token_list_sha256"]


def _describe(summary: dict) -> str:
    d = summary["dataset"]
    split = f" {d['split']}" if d.get("split") else ""
    return f"{d['name']}{split} (n = {d['num_samples']}, tokens {d['token_list_sha256'][:8]})"


def check_comparable(runs, *, allow_different_tokens: bool = False, per_dataset: bool = False) -> None:
    """Refuse runs that do not compare, and duplicate row labels.

    Runs compare when they share the dataset, split and token list (within each dataset column for
    ``per_dataset`` tables).
    """
    labels = [(label, s["dataset"]["name"]) if per_dataset else label for label, s in runs]
    duplicates = sorted({str(x) for x in labels if labels.count(x) > 1})
    if duplicates:
        raise ConfigError(f"duplicate row labels {duplicates}: give each run its own label (RUN_DIR=label)")
    if allow_different_tokens:
        return
    groups: dict = {}
    for label, s in runs:
        groups.setdefault(s["dataset"]["name"] if per_dataset else None, []).append((label, s))
    for members in groups.values():
        if len({_token_set(s) for _, s in members}) > 1:
            detail = "; ".join(f"{label}: {_describe(s)}" for label, s in members)
            raise ConfigError(f"the runs were scored on different samples ({detail}); tabulate runs of one token "
                              "list, or pass --allow-different-tokens to show n per row")


def _is_privileged(summary: dict) -> bool:
    return bool(summary["model"].get("privileged"))


def _mark_best(rows, columns_hib, skip_rows=()) -> set:
    best = set()
    for j, hib in enumerate(columns_hib, start=1):
        if hib is None:
            continue
        values = [r[j] for i, r in enumerate(rows) if i not in skip_rows and r[j] is not None and r[j] == r[j]]
        if len(values) < 2:
            continue
        target = max(values) if hib else min(values)
        best |= {(i, j) for i, r in enumerate(rows) if i not in skip_rows and r[j] == target}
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


def _planning_key(summary: dict, key: str, protocol: str | None) -> str:
    """The metric key of ``key`` under planning ``protocol`` in this run (headline keys are unprefixed)."""
    record = summary["protocols"].get("planning") or {}
    if protocol is None or record.get("name") == protocol:
        return key
    if protocol in [p["name"] for p in record.get("also", [])]:
        return f"{protocol}/{key}"
    raise ConfigError(f"run {run_label(summary)!r} was not scored under planning protocol {protocol!r} (it has "
                      f"{[record.get('name'), *[p['name'] for p in record.get('also', [])]]}; evaluate with "
                      f"--planning {record.get('name')},{protocol} or --planning all)")


def _expand_conventions(runs) -> list:
    """``(label [preset], summary, preset)`` for every planning preset each run was scored under."""
    out = []
    for label, s in runs:
        record = s["protocols"].get("planning") or {}
        for name in [record.get("name"), *[p["name"] for p in record.get("also", [])]]:
            if name:
                out.append((f"{label} [{name}]", s, name))
    return out


def build_table(runs: Sequence[tuple[str, dict]], layout: str, *, allow_different_tokens: bool = False,
                protocol: str | None = None) -> PaperTable:
    """The paper layout ``layout`` of ``(label, summary)`` runs (rows in the given order).

    Runs must share the dataset, split and token list (``allow_different_tokens`` shows n per row instead)
    and have distinct labels. ``protocol`` picks a secondary planning preset of the runs for the planning
    columns; layout ``conventions`` shows every preset a run was scored under, one row each. Privileged runs
    (oracles) are marked and never marked best. A layout none of whose cells has a value is an error.
    """
    known = layouts()
    if layout not in known:
        raise ConfigError(f"unknown layout {layout!r}; expected one of {tuple(known)}")
    if not runs:
        raise ConfigError("no runs to tabulate")
    spec = known[layout]
    per_dataset = spec is not None and spec.style == "per_dataset"
    check_comparable(runs, allow_different_tokens=allow_different_tokens, per_dataset=per_dataset)
    if layout == "efficiency":
        table, row_runs = _efficiency_table(runs), [[s] for _, s in runs]
    elif per_dataset:
        table = _per_dataset_table(runs, spec)
        row_runs = [[s for label, s in runs if label == row[0]] for row in table.rows]
    else:
        rows_spec = (_expand_conventions(runs) if spec.style == "conventions"
                     else [(label, s, protocol) for label, s in runs])
        table, row_runs = _columns_table(rows_spec, spec, allow_different_tokens), [[s] for _, s, _ in rows_spec]
    if all(v is None for r in table.rows for v in r[1:]):
        raise ConfigError(f"layout {layout!r} has no value for these runs (they were not scored for it)")
    privileged = {i for i, summaries in enumerate(row_runs) if any(_is_privileged(s) for s in summaries)}
    if privileged:
        for i in privileged:
            table.rows[i][0] = f"{table.rows[i][0]} {PRIVILEGED_MARK}"
        table.best = _mark_best(table.rows, table.higher_is_better, skip_rows=privileged)
        table.caption += f" {PRIVILEGED_MARK} privileged: the model saw the ground truth (an oracle, not ranked)."
    return table


def _columns_table(rows_spec, spec, allow_different_tokens: bool) -> PaperTable:
    keyed = [(label, s, [_planning_key(s, c.key, proto) if spec.name in ("planning", "conventions") else c.key
                         for c in spec.columns]) for label, s, proto in rows_spec]
    # optional columns no run has are left out
    shown = [j for j, c in enumerate(spec.columns)
             if not c.optional or any(keys[j] in s["metrics"] for _, s, keys in keyed)]
    cols = [spec.columns[j] for j in shown]
    keyed = [(label, s, [keys[j] for j in shown]) for label, s, keys in keyed]
    protocols = set()
    for j, c in enumerate(cols):
        found = {_protocol_key(s["metrics"][keys[j]]) for _, s, keys in keyed if keys[j] in s["metrics"]}
        if len(found) > 1 and spec.style != "conventions":
            shown = sorted(f"{n} v{v}" if v is not None else str(n) for n, v in found)
            raise ConfigError(f"column {c.title!r} mixes protocols {shown}; tabulate runs of one protocol per column")
        protocols |= {n for n, _ in found if n}
    rows = []
    for label, s, keys in keyed:
        m = s["metrics"]
        rows.append([label, *[m[k]["value"] * c.scale if k in m and m[k]["value"] is not None else None
                              for k, c in zip(keys, cols, strict=True)]])
    hib = [next((s["metrics"][keys[j]]["higher_is_better"] for _, s, keys in keyed if keys[j] in s["metrics"]),
                False) for j in range(len(cols))]
    header, digits = ["Method", *[c.title for c in cols]], [c.digits for c in cols]
    if allow_different_tokens:
        header.append("n")
        digits.append(0)
        for row, (_, s, _) in zip(rows, keyed, strict=True):
            row.append(s["dataset"]["num_samples"])
    summaries = [s for _, s, _ in keyed]
    where = ", ".join(sorted({_describe(s) for s in summaries})) if not allow_different_tokens else (
        ", ".join(sorted({s["dataset"]["name"] for s in summaries})) + " (n per row)")
    hib = hib + ([None] if allow_different_tokens else [])   # the n column is never ranked
    protocol_text = ", ".join(sorted(protocols)) or "n/a"
    return PaperTable(header, rows, digits, _mark_best(rows, hib), f"{spec.caption} on {where}; protocol "
                      f"{protocol_text}.", hib)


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
    hib = [False] * (len(header) - 1)
    ns = {}
    for _, s in runs:
        ns.setdefault(s["dataset"]["name"], s["metrics"].get(key, {}).get("n"))
    where = ", ".join(f"{d} n = {ns[d]}" for d in datasets)
    return PaperTable(header, rows, [digits] * (len(header) - 1), _mark_best(rows, hib),
                      f"{spec.caption} ({where}); protocol {protocol or 'n/a'}.", hib)


def _efficiency_table(runs) -> PaperTable:
    rows = []
    base = None
    for label, s in runs:
        t = s.get("timing", {})
        ms = t.get("predict_ms_per_sample")
        base = base if base is not None else ms
        rows.append([label, ms, (base / ms) if ms and base else None, t.get("peak_rss_mb")])
    n = runs[0][1]["dataset"]["num_samples"]
    hib = [False, True, False]
    caption = (f"{EFFICIENCY_CAPTION} (n = {n}): model inference time per sample (batched as run) and the "
               "process's peak resident memory; speed-up relative to the first row.")
    return PaperTable(["Method", "Latency (ms/sample)", "Speed-up", "Peak RSS (MB)"], rows, [3, 2, 0],
                      _mark_best(rows, hib), caption, hib)


def latex_escape(text) -> str:
    r"""``text`` with every LaTeX special character escaped (``# $ % & ~ _ ^ \ { }``)."""
    import re

    table = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
             "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}
    return re.sub(r"[\\&%$#_{}~^]", lambda m: table[m.group(0)], str(text))


def csv_safe(text) -> str:
    """A CSV cell that a spreadsheet will not run as a formula (leading ``= + - @`` quoted with ``'``)."""
    text = str(text)
    return "'" + text if text[:1] in ("=", "+", "-", "@", "\t", "\r") else text


def render_table(table: PaperTable, fmt: str = "md") -> str:
    r"""``table`` as Markdown, LaTeX, CSV or HTML.

    Markdown: best in bold, caption below; LaTeX: booktabs, ``\textbf``; HTML: a ``<table>`` with its
    caption, a header row, best cells in ``<strong>`` and one row per run.
    """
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
        w.writerow([csv_safe(h) for h in table.header])
        for r in table.rows:
            w.writerow([csv_safe(r[0]), *["" if v is None else repr(float(v)) for v in r[1:]]])
        return buf.getvalue()
    if fmt == "html":
        import html

        e = html.escape
        lines = ['<table class="paper">', f"<caption>{e(table.caption)}</caption>",
                 "<thead><tr>" + "".join(f"<th>{e(str(h))}</th>" for h in table.header) + "</tr></thead>", "<tbody>"]
        for i, r in enumerate(table.rows):
            cells = [f"<th scope=\"row\">{e(str(r[0]))}</th>"]
            cells += [f"<td>{cell(i, j, v, '<strong>', '</strong>')}</td>" for j, v in enumerate(r) if j]
            lines.append("<tr>" + "".join(cells) + "</tr>")
        lines += ["</tbody>", "</table>"]
        return "\n".join(lines) + "\n"
    if fmt == "md":
        rows = [[cell(i, j, v, "**", "**").replace("|", "\\|") for j, v in enumerate(r)]
                for i, r in enumerate(table.rows)]
        return markdown_table(table.header, rows) + f"\n\n{table.caption}\n"
    lines = [r"\begin{table}[t]", r"\centering", rf"\caption{{{latex_escape(table.caption)}}}",
             r"\begin{tabular}{l" + "r" * (len(table.header) - 1) + "}", r"\toprule",
             " & ".join(latex_escape(h) for h in table.header) + r" \\", r"\midrule"]
    for i, r in enumerate(table.rows):
        lines.append(" & ".join(latex_escape(r[0]) if j == 0 else cell(i, j, v, r"\textbf{", "}")
                                for j, v in enumerate(r)) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"
