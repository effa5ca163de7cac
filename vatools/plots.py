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
    ax.fill(-pts[:, 1], pts[:, 0], **kw) if kw.pop("filled", False) else ax.plot(-pts[:, 1], pts[:, 0], **kw)


def bev_plot(sample: Sample, prediction: Prediction | None = None, row: dict | None = None, path=None,
             extent_m: float = 40.0):
    """Bird's-eye view of ``sample`` (and ``prediction``); returns the figure, or writes ``path``."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 6))
    for poly in sample.drivable_area or []:
        ax.fill(-poly[:, 1], poly[:, 0], color="#e8e8e8", zorder=0)
    if sample.agents is not None:
        a = sample.agents
        for j in range(a.centers.shape[1]):
            for k in range(a.num_steps):
                if a.valid[k, j]:
                    style = dict(color="#4a6fa5", filled=True, alpha=0.8, zorder=2) if k == 0 else \
                        dict(color="#4a6fa5", alpha=0.15, lw=0.8, zorder=1)
                    _box(ax, *a.centers[k, j], a.yaw[k, j], *a.size[k, j], **style)
    _box(ax, 1.3, 0.0, 0.0, 4.6, 1.9, color="black", filled=True, zorder=3)
    if sample.history_poses is not None:
        h = sample.history_poses
        ax.plot(-h[:, 1], h[:, 0], "o-", color="gray", ms=3, label="history", zorder=4)
    gt = np.concatenate([np.zeros((1, 3)), sample.trajectory[sample.trajectory_valid]])
    ax.plot(-gt[:, 1], gt[:, 0], "o-", color="#2a9d4b", ms=4, label="GT future", zorder=5)
    if prediction is not None and prediction.trajectory is not None:
        p = np.concatenate([np.zeros((1, 3)), prediction.trajectory])
        ax.plot(-p[:, 1], p[:, 0], "s--", color="#d1495b", ms=4, label="prediction", zorder=6)
    if row and row.get("vo_track_sim2") is not None:
        vo = np.asarray(row["vo_track_sim2"], float)
        ax.plot(-vo[:, 1], vo[:, 0], "^:", color="#edae49", ms=4, label="VO of the video (Sim(2))", zorder=6)
    ax.set_xlim(-extent_m / 2, extent_m / 2)
    ax.set_ylim(-10, extent_m + 10)
    ax.set_aspect("equal")
    ax.set_xlabel("left  <-  y (m)  ->  right")
    ax.set_ylabel("x forward (m)")
    title = sample.token
    if row and row.get("l2_3s") is not None:
        title += f"\nL2@3s {row['l2_3s']:.2f} m" + (", collision" if row.get("collision_any") else "")
    ax.set_title(title, fontsize=8)
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def video_strip(sample: Sample, prediction: Prediction, path=None, max_frames: int = 8):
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
    return _save(fig, path)


#: what the reported collision number counts, by PlanningConventions.collision_counting
COLLISION_LABEL = {"per_step": "collision at t (%)", "average_to_t": "collision, mean of steps to t (%)",
                   "any_to_t": "collision, any step to t (%)"}


def horizon_curves(runs: Sequence[tuple[str, dict]], path=None):
    """L2 (m) and collision rate (%) at each horizon of the headline planning protocol, one line per run.

    Ticks at the scored horizons, both axes from 0, the collision definition of the protocol in its label.
    """
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 3))
    ticks: set = set()
    for label, summary in runs:
        m = summary["metrics"]
        hs = sorted(float(k[3:-1]) for k in m if k.startswith("L2@") and k.endswith("s"))
        ticks.update(hs)
        a1.plot(hs, [m[f"L2@{h:g}s"]["value"] for h in hs], "o-", label=label)
        a2.plot(hs, [100 * m[f"Col@{h:g}s"]["value"] for h in hs], "o-", label=label)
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
    return _save(fig, path)


def _save(fig, path):
    if path is None:
        return fig
    import io

    import matplotlib.pyplot as plt

    from .atomic import atomic_write
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format="png")
    plt.close(fig)
    return atomic_write(Path(path), buf.getvalue())
