"""``vatools navsim cache`` and PDMS scoring at navtest size (12,146 tokens), on the synthetic world.

    python benchmarks/navsim_cache_bench.py [--scenes 1519] [--workers 2] [--root DIR] [--from-maps]

Writes ``--scenes`` synthetic scenes as OpenScene logs with map records and nuPlan GPKG maps (no pixels; 8
PDMS tokens each, so 1,519 scenes give 12,152 tokens, navtest's 12,146), then times, once each (the cache is
a one-off job):

* building the PDMS scene cache (PDM-Closed references included) with the local executor on ``--workers``
  processes, as ``vatools navsim cache --executor local`` runs it; with ``--from-maps`` the scenes are built
  from the logs + GPKG maps (``--maps-root``: route search, drivable map, centerline) instead of the records;
* scoring every cached token's logged plan: reading the scene files and ``score_scenes`` in one process
  (``--score-only`` with ``--root`` repeats just this on a kept export).

Targets (issue): the cache in < 10 min on 2 cores, the scoring in < 60 s. Wall and CPU time are printed;
the export is not timed. NAVSIM's own caching needs nuplan-devkit and the nuPlan maps, so there is no peer run.
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from vatools.loaders.navsim import NavsimLoader
from vatools.metrics import pdms
from vatools.metrics.pdms.batch import BATCH
from vatools.navsim_cache import build_scene_cache
from vatools.synthetic.export import write_navsim
from vatools.synthetic.samples import default_camera
from vatools.synthetic.world import make_scene


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=1519)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--root", default=None, help="reuse or keep the export here (default: a temporary folder)")
    ap.add_argument("--score-only", action="store_true", help="with --root: time only the scoring of its cache")
    ap.add_argument("--from-maps", action="store_true", help="build the scenes from the GPKG maps, not the records")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.root or tmp)
        if not (root / "navsim_logs").is_dir():
            t = time.perf_counter()
            for start in range(0, args.scenes, 64):
                worlds = [make_scene(0, i) for i in range(start, min(start + 64, args.scenes))]
                write_navsim(worlds, root, split="test", camera=default_camera(160, 96), render=False)
            print(f"exported {args.scenes} scenes in {time.perf_counter() - t:.0f} s (not timed below)")
        records = NavsimLoader(root, "test", verify="none")
        tokens = [t for t in records.tokens() if (records.maps_dir / f"{t}.json").exists()]
        loader = NavsimLoader(root, "test", verify="none", maps_root=root / "maps") if args.from_maps else records
        out = root / "pdms_scenes" / "test"
        if not args.score_only:
            wall, cpu = time.perf_counter(), time.process_time()
            report = build_scene_cache(loader, out, tokens=tokens, executor="local", workers=args.workers)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            print(f"navsim cache: {report.written} scene files (+{report.reused} kept, {len(report.not_eligible)} "
                  f"without a scene) in {wall:.0f} s wall on {args.workers} workers (parent CPU {cpu:.0f} s), scenes "
                  f"from {'the GPKG maps' if args.from_maps else 'the map records'}; target 600 s")
        cached = NavsimLoader(root, "test", verify="none", scene_cache=out)
        scored = [t for t in tokens if (out / f"{t}.npz").exists()]
        plans = [cached.targets(t).trajectory for t in scored]       # the plans to score (not timed)
        wall, cpu = time.perf_counter(), time.process_time()
        results, read_s = [], 0.0
        for start in range(0, len(scored), BATCH):       # as the pdms family streams them: one batch in memory
            t = time.perf_counter()
            scenes = [pdms.PDMScene.coerce(cached.pdm_scene(tok)) for tok in scored[start:start + BATCH]]
            read_s += time.perf_counter() - t
            results += pdms.score_scenes(scenes, plans[start:start + BATCH])
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        print(f"scoring the cached set: {len(results)} tokens in {wall:.1f} s wall, CPU {cpu:.1f} s (reading the "
              f"scene files {read_s:.1f} s, PDMS {wall - read_s:.1f} s); target 60 s; mean PDMS "
              f"{np.mean([r.score for r in results]):.4f}")


if __name__ == "__main__":
    main()
