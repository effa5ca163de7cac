"""The runs whose full results are pinned in ``tests/golden/synthetic-w<WORLD_VERSION>/``.

Each run is a function returning ``{"metrics": {name: {"value", "n"}}, "protocols": {...}, "dataset": ...}``
on the small seeded world the test suite uses (6 scenes, seed 3). ``python tests/golden/runs.py`` writes the
files (bumping ``revision`` when any value changes); a changed value needs a ``CHANGELOG.md`` entry naming
the new revision (``golden revision N``) and saying why.

Tolerances (relative): 1e-9 for planning, PDMS and consistency (float64 arithmetic, deterministic on one
machine type), 1e-6 for the tiny test extractor's FID/FVD/KID (float32 preprocessing), 1e-4 for the real
Inception / I3D networks (float32 convolutions, whose summation order depends on the CPU's kernels).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
WORLD = {"scenes": 6, "seed": 3}


def folder() -> Path:
    from vatools.synthetic.world import WORLD_VERSION

    return HERE / f"synthetic-w{WORLD_VERSION}"


def _record(result) -> dict:
    s = result.summary
    return {"dataset": {k: s["dataset"][k] for k in ("name", "split", "num_samples", "token_list_sha256")},
            "protocols": {k: {"name": v["name"], "version": v["version"]} for k, v in sorted(s["protocols"].items())},
            "metrics": {k: {"value": m["value"], "n": m["n"]} for k, m in sorted(s["metrics"].items())},
            "skipped": dict(sorted(s["skipped"].items()))}


def constant_velocity() -> dict:
    """Constant velocity: planning under every preset and PDMS."""
    from vatools import evaluate

    return _record(evaluate("constant_velocity", "synthetic", dataset_options=WORLD, planning="all"))


def ground_truth_joint() -> dict:
    """The oracle with its GT video: planning, PDMS, consistency (OpenCV VO) and FID/FVD/KID (tiny extractor)."""
    import tiny_features
    from vatools import evaluate

    tiny_features.register()
    return _record(evaluate("ground_truth", "synthetic", mode="joint", dataset_options=WORLD, planning="all",
                            consistency_max_samples=8, video_max_samples=6,
                            family_options={"video": tiny_features.TINY_VIDEO_OPTIONS}))


def video_check() -> dict:
    """The demo's FID/FVD check with the real networks, 2 clips per set: GT vs GT and GT vs degraded."""
    from vatools.demo import video_quality_check
    from vatools.synthetic.loader import SyntheticLoader

    vq = video_quality_check(list(SyntheticLoader(**WORLD)), clips_per_set=2)
    return {"metrics": {f"{name}/{which}": {"value": vq[name][i], "n": 16 if name == "fid" else 2}
                        for name in ("fid", "fvd") for i, which in enumerate(("gt_vs_gt", "gt_vs_degraded"))}}


def planning_probe() -> dict:
    """Open-loop metrics under every preset on 512 seeded near-contact cases (random plans among static boxes).

    Dense marginal contacts make the collision rates move with any footprint or raster constant, which the
    world's few, deep collisions do not.
    """
    import numpy as np

    from vatools.metrics import protocols
    from vatools.metrics.planning import open_loop_metrics

    rng = np.random.default_rng(2026)
    N, T, A = 512, 6, 8
    t = np.arange(1, T + 1) * 0.5
    gt = np.stack([rng.uniform(2, 12, N)[:, None] * t, rng.normal(0, 0.4, N)[:, None] * t], -1)
    pred = gt + np.cumsum(rng.normal(0, 0.3, (N, T, 2)), axis=1)
    kinds = np.array(["vehicle.car", "human.pedestrian.adult", "movable_object.barrier"], dtype=object)
    category = kinds[rng.integers(0, 3, (N, A))]
    size = np.where((category == "vehicle.car")[..., None], [4.5, 1.9], [0.7, 0.7])
    xy = np.stack([rng.uniform(0, 40, (N, A)), rng.uniform(-4, 4, (N, A))], -1)
    agents = {"xy": np.repeat(xy[:, :, None], T + 1, axis=2), "yaw": np.repeat(rng.normal(0, 0.3, (N, A))[..., None],
                                                                             T + 1, axis=2),
              "size": size, "category": category, "valid": np.ones((N, A, T + 1), bool)}
    metrics = {}
    for preset in protocols.names("planning"):
        summary = open_loop_metrics(pred, gt, None, agents, conventions=preset).summary
        for key, value in summary.items():
            if isinstance(value, float):
                metrics[f"{preset}/{key}"] = {"value": value, "n": summary["n"].get(key, summary["num_used"])}
    return {"metrics": metrics}


RUNS = {"constant_velocity": constant_velocity, "ground_truth_joint": ground_truth_joint,
        "planning_probe": planning_probe, "video_check": video_check}
TOLERANCE = {"video_check": 1e-4, "ground_truth_joint/video": 1e-6, "default": 1e-9}


def tolerance(run: str, metric: str) -> float:
    if run == "video_check":
        return TOLERANCE["video_check"]
    if metric in ("fid", "fvd", "kid"):
        return TOLERANCE["ground_truth_joint/video"]
    return TOLERANCE["default"]


def differences(run: str, golden: dict, fresh: dict) -> list[tuple[str, object, object]]:
    """``(what, golden, fresh)`` for every metric value, count or record that differs."""
    out = []
    for key in ("dataset", "protocols", "skipped"):
        if golden.get(key) != fresh.get(key):
            out.append((key, golden.get(key), fresh.get(key)))
    gm, fm = golden["metrics"], fresh["metrics"]
    for name in sorted(set(gm) | set(fm)):
        if name not in gm or name not in fm:
            out.append((name, gm.get(name), fm.get(name)))
            continue
        a, b = gm[name]["value"], fm[name]["value"]
        if gm[name]["n"] != fm[name]["n"]:
            out.append((f"{name} (n)", gm[name]["n"], fm[name]["n"]))
        # distances of identical feature sets are 0 up to round-off noise of ~1e-11
        abs_tol = 1e-9 if name in ("fid", "fvd", "kid") else 1e-12
        if (a is None) != (b is None) or (a is not None and not math.isclose(a, b, rel_tol=tolerance(run, name),
                                                                               abs_tol=abs_tol)):
            out.append((name, a, b))
    return out


def readable(run: str, diffs) -> str:
    lines = [f"{len(diffs)} golden value(s) of run {run!r} changed (tests/golden/runs.py; a changed value needs a "
             "CHANGELOG.md entry and `python tests/golden/runs.py`):", f"  {'what':<44} {'golden':>22} {'fresh':>22}"]
    for what, a, b in diffs:
        fmt = lambda v: f"{v:.12g}" if isinstance(v, float) else str(v)  # noqa: E731
        lines.append(f"  {what:<44} {fmt(a):>22} {fmt(b):>22}")
    return "\n".join(lines)


def main() -> None:
    """Recompute every run and write the golden files, bumping ``revision`` where a value changed."""
    sys.path.insert(0, str(HERE.parent))
    out = folder()
    out.mkdir(exist_ok=True)
    for name, run in RUNS.items():
        path = out / f"{name}.json"
        old = json.loads(path.read_text()) if path.exists() else None
        fresh = run()
        revision = 1 if old is None else old["revision"] + (1 if differences(name, old, fresh) else 0)
        from vatools.synthetic.world import WORLD_VERSION

        record = {"run": name, "world": {**WORLD, "world_version": WORLD_VERSION}, "revision": revision, **fresh}
        path.write_text(json.dumps(record, indent=1, sort_keys=False) + "\n")
        print(f"{path}: revision {revision}")


if __name__ == "__main__":
    main()
