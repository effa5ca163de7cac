"""A run's static report: ``report.html`` beside ``summary.json``, with its tables and plots (no server).

``write_report`` writes ``tables/summary.md`` and the paper layouts that apply (``tables/<layout>.md``), the
horizon curves, bird's-eye plots of a few samples (the first two and the two with the largest L2 at the
longest horizon) and a video strip when the model returned video, then the HTML page linking them all.
"""

from __future__ import annotations

import html
from pathlib import Path

from .atomic import atomic_write
from .results import protocol_name
from .run_dir import safe_name
from .tables import build_table, layouts, markdown_table, render_table, run_label

MAX_BEV = 4


def plot_name(token: str, kind: str = "bev") -> str:
    """A file name for the ``kind`` plot of ``token`` (unsafe characters replaced: it never names a path)."""
    return f"{kind}_{safe_name(token)}.png"


def applicable_layouts(summary: dict) -> list[str]:
    """The metric families' table layouts that have at least one value in ``summary``."""
    m = summary["metrics"]
    return [name for name, spec in layouts().items() if spec is not None and any(c.key in m for c in spec.columns)]


def _pick_tokens(rows: list[dict]) -> list[str]:
    if not rows:
        return []
    l2_keys = sorted((k for k in rows[0] if k.startswith("l2_") and k.endswith("s")), key=lambda k: float(k[3:-1]))
    picks = [r["token"] for r in rows[:2]]
    if l2_keys:
        worst = sorted((r for r in rows if r.get(l2_keys[-1]) == r.get(l2_keys[-1]) and r.get("valid_steps")),
                       key=lambda r: -r[l2_keys[-1]])
        picks += [r["token"] for r in worst[:MAX_BEV] if r["token"] not in picks]
    return picks[:MAX_BEV]


def write_report(out, result, samples=None, predictions=None) -> Path:
    """Tables, plots and ``report.html`` of a run directory (``samples``/``predictions`` by token)."""
    from . import plots

    out = Path(out)
    summary, rows = result.summary, result.per_sample
    label = run_label(summary)
    metric_rows = [[k, v.get("value"), v.get("unit") or "", v.get("n"), protocol_name(v)]
                   for k, v in summary["metrics"].items()]
    atomic_write(out / "tables" / "summary.md", markdown_table(["metric", "value", "unit", "n", "protocol"],
                                                              metric_rows, digits=4) + "\n")
    tables = {}
    for layout in applicable_layouts(summary):
        text = render_table(build_table([(label, summary)], layout), "md")
        atomic_write(out / "tables" / f"{layout}.md", text)
        tables[layout] = text
    images = []
    if "L2@1s" in summary["metrics"]:
        images.append(("L2 and collision against the horizon",
                       plots.horizon_curves([(label, summary)], out / "plots" / "horizon.png")))
    by_row = {r["token"]: r for r in rows}
    if samples:
        for token in _pick_tokens(rows):
            if token in samples:
                p = (predictions or {}).get(token)
                images.append((f"sample {token}", plots.bev_plot(samples[token], p, by_row.get(token),
                                                                  out / "plots" / plot_name(token))))
        with_video = [t for t in _pick_tokens(rows) if predictions and t in predictions and
                      predictions[t].video is not None and samples[t].future_frames]
        if with_video:
            t = with_video[0]
            images.append((f"GT vs generated future of {t}",
                           plots.video_strip(samples[t], predictions[t], out / "plots" / plot_name(t, "video"))))
    page = _html(summary, metric_rows, tables, images, out)
    return atomic_write(out / "report.html", page)


def _html(summary, metric_rows, tables, images, out: Path) -> str:
    e = html.escape
    ds = summary["dataset"]
    parts = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
             f"<title>vatools run: {e(summary['model']['name'])} on {e(str(ds['name']))}</title>",
             "<style>body{font-family:sans-serif;max-width:980px;margin:2em auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}td:first-child{text-align:left}"
             "img{max-width:100%}</style></head><body>",
             f"<h1>{e(summary['model']['name'])} on {e(str(ds['name']))}"
             f"{' / ' + e(str(ds['split'])) if ds.get('split') else ''}</h1>",
             f"<p>{ds['num_samples']} samples; vatools {e(str(summary.get('vatools_version')))}; "
             f"created {e(str(summary.get('created_utc')))}.</p>"]
    if tables:
        parts.append("<h2>Tables</h2>")
        for layout, text in tables.items():
            parts.append(f"<h3><a href=\"tables/{layout}.md\">{e(layout)}</a></h3><pre>{e(text)}</pre>")
    if images:
        parts.append("<h2>Plots</h2>")
        for caption, path in images:
            rel = Path(path).relative_to(out).as_posix()
            parts.append(f"<figure><img src=\"{e(rel)}\" alt=\"{e(caption)}\"><figcaption>{e(caption)}</figcaption>"
                         "</figure>")
    for key, title in (("load_failures", "Samples that could not be loaded (not scored)"),
                       ("missing_predictions", "Dataset tokens without a prediction (not scored)")):
        record = summary.get(key)
        if record:
            parts.append(f"<h2>{e(title)}: {record['count']}</h2><ul>")
            for item in (record.get("items") or record.get("tokens") or [])[:50]:
                text = f"{item['token']}: {item['reason']}" if isinstance(item, dict) else str(item)
                parts.append(f"<li>{e(text)}</li>")
            parts.append("</ul>")
    if summary.get("skipped"):
        parts.append("<h2>Skipped</h2><ul>")
        parts += [f"<li>{e(k)}: {e(str(v))}</li>" for k, v in summary["skipped"].items()]
        parts.append("</ul>")
    parts += ["<h2>All metrics</h2>", "<table>",
              "<tr><th>metric</th><th>value</th><th>unit</th><th>n</th><th>protocol</th></tr>"]
    for name, value, unit, n, protocol in metric_rows:
        shown = "–" if value is None else f"{value:.4f}"
        parts.append(f"<tr><td>{e(name)}</td><td>{shown}</td><td>{e(unit)}</td><td>{n}</td>"
                     f"<td>{e(str(protocol))}</td></tr>")
    parts.append("</table>")
    parts.append("<h2>Files</h2><ul>")
    files = ["tables/summary.md", "summary.json", "config.json", "per_sample.parquet", "predictions.parquet"]
    if (out / "tables" / "pdms_navsim.csv").exists():
        files.insert(1, "tables/pdms_navsim.csv")
    parts += [f"<li><a href=\"{f}\">{f}</a></li>" for f in files]
    parts.append("</ul></body></html>")
    return "\n".join(parts) + "\n"
