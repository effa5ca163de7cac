"""PDMS / EPDMS throughput at real scene density: scenes scored per second at 5, 50 and 200 agents per scene.

    python benchmarks/pdms_bench.py [--scenes 64] [--repeats 3] [--agents 0 45 195] [--memory 4096]
                                    [--protocols navsim_v1.1 navsim_v2_one_stage]

Scenes are the synthetic benchmark's PDMS scenes (8 per world scene, ~5 tracks each) scored with the logged
ego plan; ``--agents`` adds that many extra tracks per scene (cars and pedestrians 5-70 m around the ego,
moving at 0-12 m/s, some leaving view mid-scene), so the rows are at ~5, ~50 and ~200 objects per scene.
As NAVSIM caches PDM-Closed, references are computed first and not timed (once, under v1.1, and reused by
the v2 rows). The v2 rows (EPDMS) also simulate the logged human plan for the human filter, pad the history
for HC and inject EC between consecutive anchors. Interleaved runs, one warm-up,
medians of ``--repeats`` with min-max and CPU time. ``--memory N`` scores N scenes (copies of the 50-agent
set) and N/8 with ``score_scenes`` and prints the peak memory numpy and Python allocate during each call
(``tracemalloc``): batching keeps it flat in N.
NAVSIM's own scorer needs nuplan-devkit, its maps and a metric cache, none of which exist here, so no
side-by-side peer run is possible: the ratio is against the 200 scenes/s target.
"""

import argparse
import copy
import tracemalloc

import numpy as np
from _compare import compare, describe, threads_note

from vatools.metrics import pdms
from vatools.metrics.pdms.reference import pdm_closed_reference
from vatools.metrics.pdms.scene import AgentFrame, PDMScene
from vatools.synthetic.pdms_scenes import pdm_scenes
from vatools.synthetic.samples import scene_samples
from vatools.synthetic.world import make_scene

TARGET = 200.0


def base_scenes(n_world):
    scenes, plans = [], []
    for index in range(n_world):
        world = make_scene(0, index)
        samples = {s.token: s for s in scene_samples(world)}
        for token, scene in pdm_scenes(world).items():
            scenes.append(PDMScene.coerce(scene))
            plans.append(samples[token].trajectory)
    return scenes, plans


def densify(scene: PDMScene, extra: int, rng) -> PDMScene:
    """``scene`` with ``extra`` more tracks around the ego (same token, map and reference)."""
    if extra == 0:
        return scene
    x0, y0 = float(scene.initial_state[0]), float(scene.initial_state[1])
    r, phi = rng.uniform(5, 70, extra), rng.uniform(-np.pi, np.pi, extra)
    px, py = x0 + r * np.cos(phi), y0 + r * np.sin(phi)
    heading, speed = rng.uniform(-np.pi, np.pi, extra), rng.uniform(0, 12, extra)
    vehicle = rng.random(extra) < 0.8
    speed = np.where(vehicle, speed, speed / 8)
    vx, vy = speed * np.cos(heading), speed * np.sin(heading)
    length = np.where(vehicle, rng.uniform(3.8, 5.5, extra), 0.6)
    width = np.where(vehicle, rng.uniform(1.7, 2.2, extra), 0.6)
    leaves = rng.integers(6, 40, extra)          # frames in view; most stay for all 11
    frames = []
    for i, f in enumerate(scene.agents):
        f = AgentFrame.coerce(f, scene.token, i)
        here = leaves > i
        t = i * 0.5
        frames.append(AgentFrame(
            track_ids=np.concatenate([np.asarray(f.track_ids, object),
                                      np.array([f"extra{j}" for j in np.flatnonzero(here)], object)]),
            types=np.concatenate([np.asarray(f.types, object),
                                  np.where(vehicle, "vehicle", "pedestrian").astype(object)[here]]),
            x=np.concatenate([f.x, (px + vx * t)[here]]), y=np.concatenate([f.y, (py + vy * t)[here]]),
            yaw=np.concatenate([f.yaw, heading[here]]), length=np.concatenate([f.length, length[here]]),
            width=np.concatenate([f.width, width[here]]), vx=np.concatenate([f.vx, vx[here]]),
            vy=np.concatenate([f.vy, vy[here]])))
    out = copy.copy(scene)
    out.agents = frames
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=64, help="world scenes (8 PDMS scenes each)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--agents", type=int, nargs="+", default=[0, 45, 195])
    ap.add_argument("--memory", type=int, default=4096)
    ap.add_argument("--protocols", nargs="+", default=["navsim_v1.1", "navsim_v2_one_stage"])
    args = ap.parse_args()
    scenes, plans = base_scenes(args.scenes)
    proto = pdms.load_pdms_protocol()
    for scene in scenes:
        scene.reference = pdm_closed_reference(scene, protocol=proto)
    rng = np.random.default_rng(0)
    sets = {extra: [densify(s, extra, rng) for s in scenes] for extra in args.agents}
    n = len(scenes)
    cases = {(name, extra): (lambda s=s, name=name: pdms.score_scenes(s, plans, protocol=name))
             for name in args.protocols for extra, s in sets.items()}
    res = compare(cases, repeats=args.repeats, pause=0.0)
    print(f"{n} PDMS scenes, PDM-Closed references precomputed; 1 process; {threads_note()}")
    for (name, extra), r in res.items():
        tracks = np.mean([len(AgentFrame.coerce(s.agents[0], s.token, 0).track_ids) for s in sets[extra]])
        rate = n / r["median"]
        print(f"  {name:20s} ~{tracks:4.0f} objects/scene: {describe(r)}  {rate:6.0f} scenes/s "
              f"({rate / TARGET:.1f}x the {TARGET:.0f}/s target); mean score "
              f"{np.mean([x.score for x in r['value']]):.4f}")
    if args.memory:
        mid = sets[sorted(sets)[len(sets) // 2]]
        many = [mid[i % n] for i in range(args.memory)]
        many_plans = [plans[i % n] for i in range(args.memory)]
        for count in (args.memory // 8, args.memory):
            tracemalloc.start()
            results = pdms.score_scenes(many[:count], many_plans[:count])
            peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
            tracemalloc.stop()
            print(f"  {len(results)} scenes in one score_scenes call: peak traced (Python + numpy) memory "
                  f"{peak:.0f} MB")


if __name__ == "__main__":
    main()
