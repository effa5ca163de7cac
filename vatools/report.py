"""A run's static report: ``report.html`` beside ``summary.json``, with its tables and plots (no server).

``write_report`` writes ``tables/summary.md`` and the paper layouts that apply (``tables/<layout>.md``), the
horizon curves, bird's-eye plots of a few samples (the first two and the two with the largest L2 at the
longest horizon) and, when the model returned video, a strip and an H.264 clip of GT beside generated
frames (``videos/``, played by every browser; needs the ``video`` extra), then the HTML page: the same
tables as HTML, the headline numbers, every metric once with its unit (fractions shown in %) and protocol.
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
        table = build_table([(label, summary)], layout)
        atomic_write(out / "tables" / f"{layout}.md", render_table(table, "md"))
        tables[layout] = render_table(table, "html")
    images: list = []
    videos: list = []
    if "L2@1s" in summary["metrics"]:
        images.append(("L2 and collision against the horizon",
                       plots.horizon_curves([(label, summary)], out / "plots" / "horizon.png")))
    by_row = {r["token"]: r for r in rows}
    conventions = (summary.get("protocols", {}).get("planning") or {}).get("conventions")
    if samples:
        for token in _pick_tokens(rows):
            if token in samples:
                p = (predictions or {}).get(token)
                images.append((f"sample {token}", plots.bev_plot(samples[token], p, by_row.get(token),
                                                                  out / "plots" / plot_name(token),
                                                                  conventions=conventions)))
        with_video = [t for t in _pick_tokens(rows) if predictions and t in predictions and
                      predictions[t].video is not None and samples[t].future_frames]
        if with_video:
            t = with_video[0]
            images.append((f"GT vs generated future of {t}",
                           plots.video_strip(samples[t], predictions[t], out / "plots" / plot_name(t, "video"))))
            videos.append(_side_by_side_video(samples[t], predictions[t], out / "videos" / f"{safe_name(t)}.mp4"))
    page = _html(summary, metric_rows, tables, images, out, videos)
    return atomic_write(out / "report.html", page)


def _side_by_side_video(sample, prediction, path: Path):
    """``(caption, path or None, note)``: GT (left) beside generated (right) future frames as H.264."""
    import numpy as np

    from .errors import MissingExtraError
    from .schema import load_frame
    from .video import load_clip, write_h264

    caption = f"GT (left) and generated (right) future of {sample.token}"
    gt = [load_frame(f) for f in sample.future_frames]
    gen = load_clip(prediction.video, len(gt))
    n = min(len(gt), len(gen))
    if n == 0:
        return caption, None, "no frames to show"
    h = min(gt[0].shape[0], gen[0].shape[0])
    frames = [np.concatenate([gt[k][:h], gen[k][:h]], axis=1) for k in range(n)]
    try:
        return caption, write_h264(path, frames, fps=1.0 / sample.frame_dt_s), ""
    except MissingExtraError as exc:
        return caption, None, str(exc)


def _headline_keys(metrics: dict) -> list[str]:
    """The keys that repeat another key's value under a paper's name (``L2@1s`` …): the headline table."""
    return [k for k in metrics if k.startswith(("L2@", "Col@"))]


def _shown(value, unit):
    """The value as displayed, with its display unit: fractions become %."""
    if value is None:
        return "–", unit or ""
    if unit == "fraction":
        return f"{100 * value:.2f}", "%"
    return f"{value:.4f}", unit or ""


def _html(summary, metric_rows, tables, images, out: Path, videos=()) -> str:
    e = html.escape
    ds = summary["dataset"]
    model = summary["model"]
    mode = (summary.get("config") or {}).get("mode")
    checkpoint = model.get("checkpoint")
    title = (f"{model.get('label') or model['name']}" + (f" ({mode})" if mode else "")
             + f" on {ds['name']}" + (f" / {ds['split']}" if ds.get("split") else ""))
    parts = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
             f"<title>vatools run: {e(title)}</title>",
             "<style>body{font-family:sans-serif;max-width:980px;margin:2em auto}table{border-collapse:collapse;"
             "margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}"
             "th[scope=row],td:first-child,thead th:first-child{text-align:left}"
             "caption{caption-side:bottom;text-align:left;"
             "font-size:0.85em;color:#444;padding-top:4px}img,video{max-width:100%}</style></head><body>",
             f"<h1>{e(title)}</h1>",
             f"<p>{ds['num_samples']} samples; model {e(model['name'])} {e(str(model.get('version') or ''))}"
             + (f", checkpoint {e(str(checkpoint))} (sha256 {e(str(model.get('checkpoint_sha256'))[:12])}…)"
                if checkpoint else "")
             + (", privileged (saw the ground truth)" if model.get("privileged") else "")
             + f"; vatools {e(str(summary.get('vatools_version')))}; created {e(str(summary.get('created_utc')))}.</p>"]
    metrics = summary["metrics"]
    headline = _headline_keys(metrics)
    if headline or "pdms" in metrics:
        parts += ["<h2>Headline numbers</h2>", "<table><thead><tr><th>metric</th><th>value</th><th>unit</th>"
                  "<th>n</th><th>protocol</th></tr></thead><tbody>"]
        for k in headline + (["pdms"] if "pdms" in metrics else []):
            v = metrics[k]
            shown, unit = _shown(v.get("value"), v.get("unit"))
            parts.append(f"<tr><th scope=\"row\">{e(k)}</th><td>{shown}</td><td>{e(unit)}</td>"
                         f"<td>{v.get('n')}</td><td>{e(str(protocol_name(v)))}</td></tr>")
        parts.append("</tbody></table>")
    if tables:
        parts.append("<h2>Tables</h2>")
        for layout, table_html in tables.items():
            parts.append(f"<h3>{e(layout)} <small>(<a href=\"tables/{layout}.md\">Markdown</a>)</small></h3>")
            parts.append(table_html)
    if videos:
        parts.append("<h2>Videos</h2>")
        for caption, path, note in videos:
            if path is None:
                parts.append(f"<p>{e(caption)}: {e(note)}</p>")
                continue
            rel = Path(path).relative_to(out).as_posix()
            parts.append(f"<figure><video controls loop muted src=\"{e(rel)}\"></video>"
                         f"<figcaption>{e(caption)} (<a href=\"{e(rel)}\">{e(rel)}</a>)</figcaption></figure>")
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
    parts += ["<h2>All metrics</h2>", "<p>Each metric once (the headline names above repeat some of these "
              "values); fractions in %.</p>", "<table><thead><tr><th>metric</th><th>value</th><th>unit</th><th>n</th>"
              "<th>protocol</th></tr></thead><tbody>"]
    for name, value, unit, n, protocol in metric_rows:
        if name in headline:
            continue
        shown, unit = _shown(value, unit)
        parts.append(f"<tr><th scope=\"row\">{e(name)}</th><td>{shown}</td><td>{e(unit)}</td><td>{n}</td>"
                     f"<td>{e(str(protocol))}</td></tr>")
    parts.append("</tbody></table>")
    parts.append("<h2>Files</h2><ul>")
    files = ["tables/summary.md", "summary.json", "config.json", "per_sample.parquet", "predictions.parquet"]
    if (out / "tables" / "pdms_navsim.csv").exists():
        files.insert(1, "tables/pdms_navsim.csv")
    files += sorted(p.relative_to(out).as_posix() for p in (out / "scenes").glob("*.glb"))   # `vatools inspect`
    parts += [f"<li><a href=\"{e(f)}\">{e(f)}</a></li>" for f in files]
    parts.append("</ul></body></html>")
    return "\n".join(parts) + "\n"


def write_index(out, runs, *, title: str = "vatools runs") -> Path:
    """``index.html`` of a folder of runs: one comparison table per layout and group of comparable runs.

    ``runs`` are ``(label, summary, folder)`` with ``folder`` relative to ``out``. Runs compare only on the same
    dataset, split and token list (as every table requires), so each such group gets its own tables; every
    run links to its report.
    """
    from .tables import _describe, _token_set

    out = Path(out)
    e = html.escape
    groups: dict = {}
    for label, summary, folder in runs:
        groups.setdefault(_token_set(summary), []).append((label, summary, folder))
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">', f"<title>{e(title)}</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse;"
             "margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}"
             "th[scope=row],thead th:first-child{text-align:left}"
             "caption{caption-side:bottom;text-align:left;font-size:0.85em;"
             "color:#444;padding-top:4px}</style></head><body>", f"<h1>{e(title)}</h1>"]
    for members in groups.values():
        parts.append(f"<h2>{e(_describe(members[0][1]))}</h2>")
        parts.append("<p>Reports: " + ", ".join(f'<a href="{e(folder)}/report.html">{e(label)}</a>'
                                                for label, _, folder in members) + "</p>")
        pairs = [(label, summary) for label, summary, _ in members]
        for layout, spec in layouts().items():
            if spec is None or layout == "conventions":
                continue
            with_values = [(label, s) for label, s in pairs if any(c.key in s["metrics"] for c in spec.columns)]
            if not with_values:
                continue
            try:
                table = build_table(with_values, layout)
            except ValueError as exc:     # e.g. runs under different protocols: say so instead of mixing them
                parts.append(f"<p>{e(layout)}: not tabulated ({e(str(exc))})</p>")
                continue
            parts += [f"<h3>{e(layout)}</h3>", render_table(table, "html")]
    parts.append("</body></html>")
    return atomic_write(out / "index.html", "\n".join(parts) + "\n")
