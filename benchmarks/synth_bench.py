"""Time `vatools synth` (render + write the synthetic benchmark) and check the output is deterministic.

    python benchmarks/synth_bench.py [--scenes 64] [--workers N]

Prints the wall time, the per-frame cost and whether two runs with the same seed are byte-identical.
"""

import argparse
import filecmp
import tempfile
import time
from pathlib import Path

from vatools.synthetic.benchmark import write_benchmark


def same_tree(a: Path, b: Path) -> bool:
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    return files_a == files_b and all(filecmp.cmp(a / f, b / f, shallow=False) for f in files_a)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        times = []
        for run in ("a", "b"):
            t0 = time.perf_counter()
            write_benchmark(Path(tmp) / run, scenes=args.scenes, seed=args.seed, workers=args.workers)
            times.append(time.perf_counter() - t0)
        frames = sum(1 for _ in (Path(tmp) / "a" / "frames").rglob("*.jpg"))
        identical = same_tree(Path(tmp) / "a", Path(tmp) / "b")
    print(f"synth --scenes {args.scenes}: {min(times):.1f} s (runs: {', '.join(f'{t:.1f}' for t in times)} s), "
          f"{frames} frames, {1000 * min(times) / frames:.1f} ms/frame incl. simulation and JPEG; "
          f"target < 60 s; byte-identical: {identical}")


if __name__ == "__main__":
    main()
