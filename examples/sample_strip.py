"""Write a picture of one synthetic sample: 4 history + 8 future frames, the GT trajectory drawn on "now".

    python examples/sample_strip.py --out sample_strip.png [--scenario curve] [--seed 0]
"""

import argparse

import cv2
import numpy as np

from vatools.schema import load_frame
from vatools.synthetic.loader import SyntheticLoader


def draw_trajectory(img, sample):
    """Project the GT future (ego frame, on the ground) into the current frame with the sample's camera."""
    cam = sample.camera
    pts = np.c_[sample.trajectory[sample.trajectory_valid, :2], np.zeros(int(sample.trajectory_valid.sum()))]
    uv, depth = cam.ego_to_pixels(pts)
    uv = uv[depth > 0.5]
    cv2.polylines(img, [np.round(uv).astype(np.int32)], False, (255, 40, 40), 2, cv2.LINE_AA)
    for u, v in uv:
        cv2.circle(img, (int(round(u)), int(round(v))), 4, (255, 255, 0), -1, cv2.LINE_AA)
    return img


def strip(sample, scale=0.5):
    frames = [load_frame(r) for r in (*sample.history_frames, *sample.future_frames)]
    frames[len(sample.history_frames) - 1] = draw_trajectory(frames[len(sample.history_frames) - 1].copy(), sample)
    n_hist = len(sample.history_frames)
    tiles = []
    for i, f in enumerate(frames):
        t = (i - n_hist + 1) * sample.frame_dt_s
        f = cv2.resize(f, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        label = "now" if i == n_hist - 1 else f"{t:+.1f} s"
        cv2.putText(f, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(f, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(f)
    while len(tiles) % 6:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i:i + 6], 1) for i in range(0, len(tiles), 6)]
    return np.concatenate(rows, 0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="sample_strip.png")
    ap.add_argument("--scenario", default="curve")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenes", type=int, default=16)
    args = ap.parse_args()
    loader = SyntheticLoader(scenes=args.scenes, seed=args.seed)
    sample = next(s for s in loader if s.meta["scenario"] == args.scenario and s.trajectory_valid.all())
    cv2.imwrite(args.out, strip(sample)[..., ::-1])
    print(f"{args.out}: sample {sample.token} ({sample.meta['scenario']}, command {sample.command})")


if __name__ == "__main__":
    main()
