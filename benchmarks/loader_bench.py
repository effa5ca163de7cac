"""Dataset-loader metadata throughput: 1,000+ samples from a generated nuScenes-format table set, no pixels.

    python benchmarks/loader_bench.py [--scenes 48]

Writes the synthetic world's scenes as nuScenes tables (21 keyframes each, no images), then times opening the
tables (JSON parsing + reverse index) and building every Sample (trajectory, history, velocity, agents,
camera) with ``verify="none"``; target: under 2 s for 1,000 samples. The same for the NAVSIM pickles. The
nuScenes devkit is not a dependency, so it is not run side by side.
"""

import argparse
import tempfile
import time

from vatools.loaders.navsim import NavsimLoader
from vatools.loaders.nuscenes import NuScenesLoader
from vatools.synthetic.export import write_navsim, write_nuscenes
from vatools.synthetic.world import make_scene


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=48)
    args = ap.parse_args()
    worlds = [make_scene(0, i) for i in range(args.scenes)]
    with tempfile.TemporaryDirectory() as tmp:
        write_nuscenes(worlds, f"{tmp}/nus", render=False)
        write_navsim(worlds, f"{tmp}/navsim", render=False, maps=False)
        for label, make in (("nuScenes tables", lambda: NuScenesLoader(f"{tmp}/nus", verify="none")),
                            ("NAVSIM pickles", lambda: NavsimLoader(f"{tmp}/navsim", "mini", verify="none"))):
            t0 = time.perf_counter()
            loader = make()
            tokens = loader.tokens()
            t1 = time.perf_counter()
            samples = [loader.get(t) for t in tokens]
            t2 = time.perf_counter()
            print(f"{label}: {len(samples)} samples, open {t1 - t0:.2f} s + samples {t2 - t1:.2f} s = "
                  f"{t2 - t0:.2f} s ({(t2 - t0) * 1000 / len(samples):.2f} s per 1,000 samples)")


if __name__ == "__main__":
    main()
