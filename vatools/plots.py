"""Figures of a run (extra ``vatools[plot]``, matplotlib's Agg backend; files, never windows).

* :func:`bev_plot`: one sample from above in its ego frame (x forward = up, y left = left): drivable area,
  agents now (filled) and along the GT future (outlines), history, GT future, prediction, and the
  Sim(2)-aligned VO camera track when consistency was scored.
* :func:`video_strip`: GT future frames above the generated ones.
* :func:`horizon_curves`: L2 and collision rate against the horizon, one line per run.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .schema import Prediction, Sample, load_frame

#: Okabe & Ito's colour-blind-safe palette, without black (the ego's) and yellow (invisible on white)
PALETTE = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00")


def model_colours(labels: Sequence[str]) -> dict[str, str]:
    """A fixed colour per model, kept across plots.

    Each label takes the palette entry its name hashes to, or the next free one on a clash.
    """
    import hashlib

    out: dict[str, str] = {}
    for label in labels:
        start = int(hashlib.sha1(label.encode()).hexdigest(), 16) % len(PALETTE)
        taken = set(out.values())
        free = [PALETTE[(start + i) % len(PALETTE)] for i in range(len(PALETTE))]
        out[label] = next((c for c in free if c not in taken), free[0])
    return out


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _box(ax, cx, cy, yaw, length, width, **kw):
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([[length, width], [length, -width], [-length, -width], [-length, width], [length, width]]) / 2
    pts = corners @ np.array([[c, s], [-s, c]]) + (cx, cy)
    # ego frame drawn with x up and y to the left: plot (-y, x)
    return ax.fill(-pts[:, 1], pts[:, 0], **kw) if kw.pop("filled", False) else ax.plot(-pts[:, 1], pts[:, 0], **kw)


def _first_collision(row: dict | None, dt_s: float) -> int | None:
    """The first predicted step (1-based) that collides, from a per-sample row's ``collision_<t>s`` flags."""
    if not row:
        return None
    def horizon(key):
        t = key[len("collision_"):-1]
        return float(t) if key.startswith("collision_") and key.endswith("s") and t.replace(".", "").isdigit() else None
    steps = sorted((round(horizon(k) / dt_s), v) for k, v in row.items() if horizon(k) is not None)
    return next((k for k, hit in steps if hit), None)


def bev_plot(sample: Sample, prediction: Prediction | None = None, row: dict | None = None, path=None,
             extent_m: float | None = None, conventions: dict | None = None, dpi: int = 110):
    """Bird's-eye view of ``sample`` (and ``prediction``); returns the figure, or writes ``path``.

    The ego box is the one the planning conventions score (``conventions``: length, width and the offset of
    the box centre ahead of the trajectory point; default the ``vatools`` preset's 4.084 × 1.85 m, 1.486 m
    ahead). The horizontal axis is y (left positive, drawn to the left), the vertical axis x forward. When
    the row marks a collision, the predicted ego box at the first colliding step is drawn in red with the
    agents it overlaps. ``extent_m=None`` fits the view to the trajectories and the agents near them.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.ticker import FuncFormatter

    from vatools.metrics.geometry import boxes_overlap

    conv = {"ego_length_m": 4.084, "ego_width_m": 1.85, "ego_offset_m": 1.485793, **(conventions or {})}
    ego_l, ego_w, ego_off = conv["ego_length_m"], conv["ego_width_m"], conv["ego_offset_m"]
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 6))
    for poly in sample.drivable_area or []:
        ax.fill(-poly[:, 1], poly[:, 0], color="#e8e8e8", zorder=0)
    hit_step = _first_collision(row, sample.trajectory_dt_s) if prediction is not None else None
    hit_box = None
    if hit_step is not None and prediction.trajectory is not None and hit_step <= len(prediction.trajectory):
        x, y, yaw = prediction.trajectory[hit_step - 1][:3]
        hit_box = np.array([x + ego_off * np.cos(yaw), y + ego_off * np.sin(yaw), yaw, ego_l, ego_w])
    struck = set()
    if sample.agents is not None:
        a = sample.agents
        for j in range(a.centers.shape[1]):
            for k in range(a.num_steps):
                if a.valid[k, j]:
                    style = dict(color="#4a6fa5", filled=True, alpha=0.8, zorder=2) if k == 0 else \
                        dict(color="#4a6fa5", alpha=0.15, lw=0.8, zorder=1)
                    _box(ax, *a.centers[k, j], a.yaw[k, j], *a.size[k, j], **style)
            k = hit_step
            if hit_box is not None and k is not None and k < a.num_steps and a.valid[k, j] and bool(
                    boxes_overlap(hit_box, [*a.centers[k, j], a.yaw[k, j], *a.size[k, j]], touching=True)):
                struck.add(j)
                _box(ax, *a.centers[k, j], a.yaw[k, j], *a.size[k, j], color="#d1495b", lw=2, zorder=7)
    _box(ax, ego_off, 0.0, 0.0, ego_l, ego_w, color="black", filled=True, zorder=3)
    if sample.history_poses is not None:
        h = sample.history_poses
        ax.plot(-h[:, 1], h[:, 0], "o-", color="gray", ms=3, label="history", zorder=4)
    gt = np.concatenate([np.zeros((1, 3)), sample.trajectory[sample.trajectory_valid]])
    ax.plot(-gt[:, 1], gt[:, 0], "o-", color="#2a9d4b", ms=4, label="GT future", zorder=5)
    points = [gt[:, :2]]
    if prediction is not None and prediction.trajectory is not None:
        p = np.concatenate([np.zeros((1, 3)), prediction.trajectory])
        ax.plot(-p[:, 1], p[:, 0], "s--", color="#d1495b", ms=4, label="prediction", zorder=6)
        points.append(p[:, :2])
    if hit_box is not None:
        _box(ax, *hit_box, color="#d1495b", lw=2, zorder=8)
        ax.annotate(f"collision at +{hit_step * sample.trajectory_dt_s:g} s", (-hit_box[1], hit_box[0]),
                    xytext=(8, 8), textcoords="offset points", color="#d1495b", fontsize=7, zorder=9)
    if row and row.get("vo_track_sim2") is not None:
        vo = np.asarray(row["vo_track_sim2"], float)
        ax.plot(-vo[:, 1], vo[:, 0], "^:", color="#edae49", ms=4, label="VO of the video (Sim(2))", zorder=6)
    if extent_m is None:
        pts = np.concatenate(points)
        lo, hi = pts.min(0) - 12.0, pts.max(0) + 12.0         # x forward, y left, with room for the boxes
        lo[0], hi[0] = min(lo[0], -10.0), max(hi[0], 20.0)
        ax.set_xlim(-hi[1], -lo[1])
        ax.set_ylim(lo[0], hi[0])
    else:
        ax.set_xlim(-extent_m / 2, extent_m / 2)
        ax.set_ylim(-10, extent_m + 10)
    ax.set_aspect("equal")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{0.0 - v:g}"))   # ticks show y itself
    ax.set_xlabel("y (m), left positive")
    ax.set_ylabel("x (m), forward")
    title = sample.token
    if row and row.get("l2_3s") is not None:
        title += f"\nL2@3s {row['l2_3s']:.2f} m" + (", collision" if row.get("collision_any") else "")
    ax.set_title(title, fontsize=8)
    handles, _ = ax.get_legend_handles_labels()
    handles += [Patch(color="#e8e8e8", label="drivable area"), Patch(color="#4a6fa5", alpha=0.8, label="agents now"),
                Line2D([], [], color="#4a6fa5", alpha=0.3, label="agents, GT future"),
                Patch(color="black", label=f"ego box {ego_l:g} × {ego_w:g} m")]
    if struck:
        handles.append(Line2D([], [], color="#d1495b", lw=2, label="colliding ego box and agent"))
    ax.legend(handles=handles, loc="lower right", fontsize=6)
    fig.tight_layout()
    return _save(fig, path, dpi)


def video_strip(sample: Sample, prediction: Prediction, path=None, max_frames: int = 8, dpi: int = 110):
    """GT future frames (top) and generated frames (bottom)."""
    from .video import load_clip

    plt = _plt()
    gt = [load_frame(f) for f in sample.future_frames[:max_frames]]
    gen = load_clip(prediction.video, max_frames) if prediction.video is not None else []
    n = max(len(gt), len(gen), 1)
    fig, axes = plt.subplots(2, n, figsize=(1.6 * n, 2.4), squeeze=False)
    for k in range(n):
        for r, frames in enumerate((gt, gen)):
            ax = axes[r, k]
            ax.axis("off")
            if k < len(frames):
                ax.imshow(frames[k])
        axes[0, k].set_title(f"+{(k + 1) * sample.frame_dt_s:g}s", fontsize=7)
    axes[0, 0].text(-0.1, 0.5, "GT", transform=axes[0, 0].transAxes, ha="right", va="center", fontsize=8)
    axes[1, 0].text(-0.1, 0.5, "generated", transform=axes[1, 0].transAxes, ha="right", va="center", fontsize=8)
    fig.tight_layout()
    return _save(fig, path, dpi)


#: what the reported collision number counts, by PlanningConventions.collision_counting
COLLISION_LABEL = {"per_step": "collision at t (%)", "average_to_t": "collision, mean of steps to t (%)",
                   "any_to_t": "collision, any step to t (%)"}


def horizon_curves(runs: Sequence[tuple[str, dict]], path=None, dpi: int = 110):
    """L2 (m) and collision rate (%) at each horizon of the headline planning protocol, one line per run.

    Ticks at the scored horizons, both axes from 0, the collision definition of the protocol in its label.
    """
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 3))
    ticks: set = set()
    colours = model_colours([label for label, _ in runs])
    for label, summary in runs:
        m = summary["metrics"]
        hs = sorted(float(k[3:-1]) for k in m if k.startswith("L2@") and k.endswith("s"))
        ticks.update(hs)
        a1.plot(hs, [m[f"L2@{h:g}s"]["value"] for h in hs], "o-", label=label, color=colours[label])
        a2.plot(hs, [100 * m[f"Col@{h:g}s"]["value"] for h in hs], "o-", label=label, color=colours[label])
    planning = runs[0][1]["protocols"]["planning"] if runs else {}
    protocol = planning.get("name", "")
    counting = (planning.get("conventions") or {}).get("collision_counting", "any_to_t")
    a1.set(xlabel="horizon (s)", ylabel="L2 (m)", title=f"L2 ({protocol})")
    a2.set(xlabel="horizon (s)", ylabel=COLLISION_LABEL.get(counting, "collision (%)"),
           title=f"collision ({protocol})")
    for ax in (a1, a2):
        ax.set_xticks(sorted(ticks))
        ax.set_ylim(bottom=0)
        top = ax.get_ylim()[1]
        if top <= 0:
            ax.set_ylim(0, 1)
    a1.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path, dpi)


#: figure formats by file suffix
FIGURE_FORMATS = ("png", "pdf", "svg")


def _save(fig, path, dpi: int = 110):
    """Write ``fig`` to ``path`` (format from its suffix: png, pdf or svg), atomically; no path: return it."""
    if path is None:
        return fig
    import io

    import matplotlib.pyplot as plt

    from .atomic import atomic_write
    fmt = Path(path).suffix.lstrip(".").lower() or "png"
    if fmt not in FIGURE_FORMATS:
        raise ValueError(f"{path}: figures are written as {FIGURE_FORMATS}")
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format=fmt)
    plt.close(fig)
    return atomic_write(Path(path), buf.getvalue())
