"""nuPlan GPKG map queries: first load of a layer, then "lanes within 50 m" on a map of ~100 km of road.

    python benchmarks/nuplan_map_bench.py [--km 100] [--queries 200]

Writes a nuPlan-schema ``map.gpkg`` (UTM zone 11, stored in WGS84 degrees as nuPlan does) holding a grid of
two-lane roads in 50 m roadblocks, then times, in a fresh ``NuPlanMap``: reading the lane layer (with its
reprojection) and building its STR-tree, and ``within(x, y, 50)`` queries at random road points (warm-up, then
median and spread over 3 repeats of ``--queries`` queries). Target: < 10 ms per query after the first load.
"""

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, Polygon

from vatools.loaders.nuplan_map import NuPlanMap, write_gpkg

BLOCK_M, LANE_M, SPACING_M = 50.0, 3.5, 200.0
E0, N0 = 660_000.0, 4_000_000.0


def grid_map(km: float) -> dict:
    """Horizontal roads ``SPACING_M`` apart, each cut into ``BLOCK_M`` roadblocks of two lanes."""
    blocks = int(km * 1000 / BLOCK_M)
    per_road = int(np.ceil(np.sqrt(blocks)))
    roadblocks, lanes, paths = [], [], []
    for b in range(blocks):
        x0, y0 = E0 + (b % per_road) * BLOCK_M, N0 + (b // per_road) * SPACING_M
        roadblocks.append({"fid": b + 1, "geometry": Polygon([(x0, y0), (x0 + BLOCK_M, y0),
                                                              (x0 + BLOCK_M, y0 + 2 * LANE_M),
                                                              (x0, y0 + 2 * LANE_M)])})
        for i in range(2):
            fid = 2 * b + i + 1
            ya = y0 + (1 - i) * LANE_M
            lanes.append({"fid": fid, "lane_fid": fid, "lane_group_fid": b + 1, "lane_index": i,
                          "speed_limit_mps": 13.4, "geometry": Polygon([(x0, ya), (x0 + BLOCK_M, ya),
                                                                        (x0 + BLOCK_M, ya + LANE_M),
                                                                        (x0, ya + LANE_M)])})
            paths.append({"fid": fid, "lane_fid": fid, "lane_connector_fid": None,
                          "geometry": LineString([(x0 + t, ya + LANE_M / 2) for t in np.linspace(0, BLOCK_M, 26)])})
    return {"roadblock": roadblocks, "lane": lanes, "baseline_path": paths}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--km", type=float, default=100.0)
    ap.add_argument("--queries", type=int, default=200)
    args = ap.parse_args()
    layers = grid_map(args.km)
    with tempfile.TemporaryDirectory() as tmp:
        path = write_gpkg(Path(tmp) / "map.gpkg", layers, crs="EPSG:32611")
        size_mb = path.stat().st_size / 1e6
        loads = []
        for _ in range(3):
            m = NuPlanMap(path)
            t0 = time.perf_counter()
            lane_layer = m.layer("lane")
            _ = lane_layer.tree
            loads.append(time.perf_counter() - t0)
        rng = np.random.default_rng(0)
        centres = np.array([g.centroid.coords[0] for g in lane_layer.geometries])
        points = centres[rng.integers(0, len(centres), args.queries)]
        for x, y in points[:20]:                                    # warm-up
            lane_layer.within(x, y, 50.0)
        per_query, hits = [], 0
        for _ in range(3):
            t0 = time.perf_counter()
            hits = sum(len(lane_layer.within(x, y, 50.0)) for x, y in points)
            per_query.append((time.perf_counter() - t0) / len(points))
    print(f"map: {args.km:g} km of road, {len(layers['roadblock'])} roadblocks, {len(layers['lane'])} lanes, "
          f"{size_mb:.1f} MB")
    print(f"first load of the lane layer + STR-tree: median {statistics.median(loads):.3f} s "
          f"(min {min(loads):.3f}, max {max(loads):.3f})")
    print(f"lanes within 50 m: median {1e3 * statistics.median(per_query):.3f} ms per query "
          f"(min {1e3 * min(per_query):.3f}, max {1e3 * max(per_query):.3f}; {hits / len(points):.1f} lanes "
          f"per answer; target < 10 ms)")


if __name__ == "__main__":
    main()
