"""The UNIVERSE release's Bench2Drive planning metric (``universe_b2d_legacy``), rule by rule.

The reference below follows the release's ``B2DPlanningMetricLite`` literally, on full 200 x 200 grids (one PIL
polygon per agent box and step, the PIL-filled ego footprint probed at each waypoint with VAD's row flip and
border clamping), so the tiled implementation in ``bev_raster`` is checked against it on random scenes.
Frames: vatools' ego frame (x forward, y left); the release's LiDAR frame is x_l = -y, y_l = x.
"""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image, ImageDraw

from vatools.metrics import bev_raster
from vatools.metrics.geometry import box_corners
from vatools.metrics.planning import open_loop_metrics, per_sample_metrics

T = 6
PRESET = "universe_b2d_legacy"


def _fill(mask, poly):
    image = Image.fromarray(mask, mode="L")
    ImageDraw.Draw(image).polygon([(float(x), float(y)) for x, y in poly], fill=1)
    mask[...] = np.asarray(image, dtype=np.uint8)


def reference_footprint():
    # the ego rectangle (4.084 x 1.85 m, centre 0.5 m ahead) -> cells ((p + 49.75) / 0.5, rounded), filled
    pts = np.array([[-2.042 + 0.5, 0.925], [2.042 + 0.5, 0.925], [2.042 + 0.5, -0.925], [-2.042 + 0.5, -0.925]],
                   np.float32)
    pts = (pts - np.float32(-49.75)) / np.float32(0.5)
    mask = np.zeros((200, 200), np.uint8)
    _fill(mask, np.round(pts[:, ::-1]).astype(np.int32))
    return np.stack(np.nonzero(mask), -1)


def reference_collisions(xy, boxes, active):
    """(T,) box collisions of one sample: ``boxes (A, T, 5)`` ego-frame (x, y, yaw, l, w) drawn where active."""
    rc = reference_footprint()
    out = np.zeros(T, bool)
    for t in range(T):
        occ = np.zeros((200, 200), np.uint8)
        for a in np.flatnonzero(active[:, t]):
            corners = box_corners(*boxes[a, t])                      # ego frame
            x_l, y_l = -corners[:, 1], corners[:, 0]
            vertex = np.stack([np.rint((x_l + 50) / 0.5), np.rint((-y_l + 50) / 0.5)], -1)
            _fill(occ, vertex.astype(np.int32))
        x_l, y_l = -xy[t, 1], xy[t, 0]
        rows = np.clip(np.trunc(200 - (y_l / 0.5 + rc[:, 0])), 0, 199).astype(int)
        cols = np.clip(np.trunc(x_l / 0.5 + rc[:, 1]), 0, 199).astype(int)
        out[t] = occ[rows, cols].any()
    return out


def test_the_footprint_is_the_releases_40_cells():
    rc = bev_raster.footprint_cells("universe", 4.084, 1.85, 0.5)
    np.testing.assert_array_equal(np.unique(rc, axis=0), np.unique(reference_footprint(), axis=0))
    # corners rounded to cells 96..105 forward and 97..100 lateral, PIL fills edges too: 10 x 4 = 40 cells
    assert len(rc) == 40 and rc[:, 0].min() == 96 and rc[:, 0].max() == 105


def test_tiled_raster_equals_the_full_grid_reference_on_random_scenes():
    rng = np.random.default_rng(7)
    N, A = 40, 12
    pred = np.cumsum(rng.uniform(0.5, 5.0, (N, T, 1)) * np.stack([np.ones((N, T)), rng.normal(0, 0.15, (N, T))],
                                                                 -1), axis=1)
    xy = rng.uniform(-15, 40, (N, A, T + 1, 2))
    yaw = rng.uniform(-np.pi, np.pi, (N, A, T + 1))
    size = np.stack([rng.uniform(0.6, 6.0, (N, A)), rng.uniform(0.6, 2.5, (N, A))], -1)
    valid = rng.random((N, A, T + 1)) < 0.85
    category = np.where(rng.random((N, A)) < 0.8, "vehicle.car", "human.pedestrian.adult").astype(object)
    agents = {"xy": xy, "yaw": yaw, "size": size, "category": category, "valid": valid}
    per, _ = per_sample_metrics(pred, np.zeros_like(pred), np.ones((N, T), bool), agents, conventions=PRESET)
    hits = 0
    for n in range(N):
        boxes = np.concatenate([xy[n, :, 1:], yaw[n, :, 1:, None], np.broadcast_to(size[n, :, None], (A, T, 2))], -1)
        active = valid[n, :, 1:] & valid[n, :, :1]                   # annotated now, present at the step
        want = reference_collisions(pred[n], boxes, active)
        # the GT (all at the origin) is masked where it collides itself
        gt_hit = reference_collisions(np.zeros((T, 2)), boxes, active)
        np.testing.assert_array_equal(per["box_collision"][n], want & ~gt_hit, err_msg=f"sample {n}")
        hits += int(want.sum())
    assert hits > 10        # the random scenes do collide


def test_horizons_clip_to_the_steps_a_sample_has():
    # a sample with 3 valid steps of 1 m error each and no agents: at 1 s (2 steps) the mean error over 2 steps;
    # at 2 and 3 s the mean over its 3 steps, and it still counts there (n = 1 at every horizon)
    gt = np.zeros((1, T, 2))
    pred = gt + np.array([1.0, 0.0])
    pred[0, :3, 0] = [1.0, 2.0, 3.0]
    valid = np.zeros((1, T), bool)
    valid[0, :3] = True
    agents = {"xy": np.zeros((1, 0, T + 1, 2)), "yaw": np.zeros((1, 0, T + 1)), "size": np.ones((1, 0, 2)),
              "category": np.zeros((1, 0), object), "valid": np.zeros((1, 0, T + 1), bool)}
    s = open_loop_metrics(pred, gt, valid, agents, conventions=PRESET).summary
    assert s["reported"]["L2@1s"] == pytest.approx(1.5) and s["reported"]["L2@2s"] == pytest.approx(2.0)
    assert s["reported"]["L2@3s"] == pytest.approx(2.0) and s["n"]["l2_avg_to_3s"] == 1
    assert s["reported"]["L2@avg"] == pytest.approx((1.5 + 2.0 + 2.0) / 3)
    # vad_legacy (mask_and_exclude) leaves it out of the 2 and 3 s means instead
    v = open_loop_metrics(pred, gt, valid, agents, conventions="vad_legacy").summary
    assert v["n"]["l2_avg_to_3s"] == 0


def test_l2_is_single_precision():
    # 0.1 is not a float32: the float32 norm of a 0.1 m error differs from the float64 one in the 9th digit
    gt = np.zeros((1, T, 2))
    pred = gt + np.array([0.1, 0.0])
    agents = {"xy": np.zeros((1, 0, T + 1, 2)), "yaw": np.zeros((1, 0, T + 1)), "size": np.ones((1, 0, 2)),
              "category": np.zeros((1, 0), object), "valid": np.zeros((1, 0, T + 1), bool)}
    s = open_loop_metrics(pred, gt, None, agents, conventions=PRESET).summary
    assert s["reported"]["L2@1s"] == float(np.float32(0.1)) != 0.1
