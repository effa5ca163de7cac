"""Export the 3-D scene of samples of a run directory (``vatools inspect``)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..results import PREDICTIONS, check_token, read_run
from ..run_dir import safe_name


def open_run_dataset(summary: dict):
    """The loader a run was scored on: its folder dataset if the root still holds one, else by name."""
    from ..loaders.folder import MANIFEST, FolderLoader
    from ..runner import resolve_dataset

    ds = summary["dataset"]
    if ds.get("root") and (Path(ds["root"]) / MANIFEST).exists():
        return FolderLoader(ds["root"], split=ds.get("split"))
    options = summary.get("config", {}).get("dataset_options") or {}
    return resolve_dataset(ds["name"], split=ds.get("split"), root=ds.get("root"), **options)


def _tokens_to_export(run, token, all_collisions) -> list[str]:
    if all_collisions:
        return [r["token"] for r in run.per_sample if r.get("collision_any")]
    if token is None:
        raise ConfigError("name a --token, or pass --all-collisions")
    check_token(run, token)
    return [token]


def inspect_run(run_dir, *, token: str | None = None, out=None, all_collisions: bool = False) -> list[Path]:
    """Write ``.glb`` scenes for ``token`` (to ``out``) or for every colliding sample (into folder ``out``)."""
    from ..io import read_predictions
    from .scene import build_scene, export_glb

    run = read_run(run_dir)
    tokens = _tokens_to_export(run, token, all_collisions)
    loader = open_run_dataset(run.summary)
    path = Path(run_dir) / PREDICTIONS
    preds = read_predictions(path, videos=False) if path.exists() else {}   # trajectories only: no video is opened
    records = {r["token"]: r for r in run.per_sample}
    conv = run.summary.get("protocols", {}).get("planning", {}).get("conventions", {})
    ego = {k: conv[k] for k in ("ego_length_m", "ego_width_m", "ego_offset_m") if k in conv}
    if all_collisions or out is None:
        folder = Path(out or Path(run_dir) / "scenes")
        targets = [folder / f"{safe_name(t)}.glb" for t in tokens]   # a token never names a path
    else:
        targets = [Path(out)]
    written = []
    for t, target in zip(tokens, targets, strict=True):
        rec = records[t]
        vo = {"sim2": rec["vo_track_sim2"]} if rec.get("vo_track_sim2") else None
        scene = build_scene(loader.get(t), preds.get(t), rec, vo_tracks=vo, **ego)
        target.parent.mkdir(parents=True, exist_ok=True)
        export_glb(scene, target)
        written.append(target)
    return written


def view(path) -> None:
    """Open a ``.glb`` in an open3d window; raises RuntimeError saying exactly what is missing."""
    missing = []
    try:
        import open3d  # noqa: F401
    except ImportError:
        missing.append('open3d (pip install "vatools[viz3d]" or pip install open3d-cpu)')
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY") and shutil.which("xset") is None:
        missing.append("a display (DISPLAY is not set)")
    if missing:
        raise RuntimeError(f"--view needs {' and '.join(missing)}; the scene was written to {path}, open it in any "
                           "glTF viewer instead")
    import open3d as o3d

    mesh = o3d.io.read_triangle_model(str(path))
    o3d.visualization.draw([mesh])


def render_png(glb_path, png_path, *, elev: float = 35.0, azim: float = -120.0) -> None:
    """A quick matplotlib rendering of an exported scene (reloaded from the file) for docs and reports."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import trimesh
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from .scene import node_transform_in_ego

    scene = trimesh.load(str(glb_path), file_type="glb")
    fig = plt.figure(figsize=(9, 6))
    ax = fig.add_subplot(projection="3d")
    polys, colors = [], []
    for node in scene.graph.nodes_geometry:
        if node == "ground":
            continue
        geom = scene.geometry[scene.graph[node][1]]
        T = node_transform_in_ego(scene, node)
        v = geom.vertices @ T[:3, :3].T + T[:3, 3]
        fc = np.asarray(geom.visual.face_colors, float) / 255.0
        for f, c in zip(geom.faces, fc, strict=True):
            polys.append(v[f])
            colors.append(c)
    depth = np.array([p[:, 2].mean() for p in polys])
    order = np.argsort(depth)
    ax.add_collection3d(Poly3DCollection([polys[i] for i in order], facecolors=[colors[i] for i in order],
                                         edgecolors="none"))
    ax.set_xlim(-5, 35)
    ax.set_ylim(-15, 15)
    ax.set_zlim(0, 6)
    ax.set_box_aspect((40, 30, 6))
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("y left (m)")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    from ..atomic import atomic_write

    atomic_write(png_path, buf.getvalue())
