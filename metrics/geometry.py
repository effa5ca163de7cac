"""Oriented-box geometry in the plane, vectorised over any leading axes.

A box is ``(cx, cy, yaw, length, width)``: centre in metres, yaw in radians counter-clockwise from +x,
length along the heading. Functions broadcast over leading axes, so ``(N, T, 1)`` ego boxes against
``(N, 1, A)`` agent boxes give ``(N, T, A)`` answers without Python loops.

Touching semantics: two boxes **overlap** only if their intersection has positive area; boxes that share
an edge or a corner do not. ``point_in_box`` is strict in the same way (a point on the boundary is outside).
"""

from __future__ import annotations

import numpy as np

from .errors import MetricError


def box_corners(cx, cy, yaw, length, width) -> np.ndarray:
    """``(..., 4, 2)`` corners, counter-clockwise from rear-right.

    (-l/2, -w/2), (l/2, -w/2), (l/2, w/2), (-l/2, w/2).
    """
    cx, cy, yaw, length, width = np.broadcast_arrays(*(np.asarray(v, np.float64) for v in (cx, cy, yaw, length, width)))
    c, s = np.cos(yaw), np.sin(yaw)
    dl = np.array([-0.5, 0.5, 0.5, -0.5])
    dw = np.array([-0.5, -0.5, 0.5, 0.5])
    lx = length[..., None] * dl
    wy = width[..., None] * dw
    x = cx[..., None] + c[..., None] * lx - s[..., None] * wy
    y = cy[..., None] + s[..., None] * lx + c[..., None] * wy
    return np.stack([x, y], -1)


def boxes_overlap(a, b, *, touching: bool = False) -> np.ndarray:
    """Separating-axis test for oriented boxes ``a``, ``b`` given as ``(..., 5)`` arrays; broadcasts.

    For each of the four candidate axes (the two edge normals of each box) the boxes' projections must
    overlap by a positive amount; the test is exact for rectangles. ``touching=True`` also counts boxes
    that only share boundary points (shapely's ``intersects``, which NAVSIM uses).

    Example:
        >>> car = [0.0, 0.0, 0.0, 4.0, 2.0]                    # (x, y, yaw, length, width)
        >>> bool(boxes_overlap(car, [4.0, 0.0, 0.0, 4.0, 2.0])), bool(boxes_overlap(car, [4.0, 0.0, 0.0, 4.0, 2.0],
        ...                                                                       touching=True))
        (False, True)
    """
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    dx = b[..., 0] - a[..., 0]
    dy = b[..., 1] - a[..., 1]
    ca, sa = np.cos(a[..., 2]), np.sin(a[..., 2])
    cb, sb = np.cos(b[..., 2]), np.sin(b[..., 2])
    ha_l, ha_w = a[..., 3] / 2, a[..., 4] / 2
    hb_l, hb_w = b[..., 3] / 2, b[..., 4] / 2
    # cosines between the boxes' axes: |u_a · u_b| etc.
    c_ll = np.abs(ca * cb + sa * sb)   # a-length axis vs b-length axis
    c_lw = np.abs(-ca * sb + sa * cb)  # a-length axis vs b-width axis
    apart = np.greater if touching else np.greater_equal
    separated = np.zeros(np.broadcast(dx, c_ll).shape, bool)
    # axes of a: (ca, sa) and (-sa, ca)
    separated |= apart(np.abs(dx * ca + dy * sa), ha_l + hb_l * c_ll + hb_w * c_lw)
    separated |= apart(np.abs(-dx * sa + dy * ca), ha_w + hb_l * c_lw + hb_w * c_ll)
    # axes of b: (cb, sb) and (-sb, cb)
    separated |= apart(np.abs(dx * cb + dy * sb), hb_l + ha_l * c_ll + ha_w * c_lw)
    separated |= apart(np.abs(-dx * sb + dy * cb), hb_w + ha_l * c_lw + ha_w * c_ll)
    return ~separated


def point_in_box(px, py, box) -> np.ndarray:
    """Whether points ``(px, py)`` lie strictly inside boxes ``(..., 5)``; broadcasts."""
    box = np.asarray(box, np.float64)
    dx = np.asarray(px, np.float64) - box[..., 0]
    dy = np.asarray(py, np.float64) - box[..., 1]
    c, s = np.cos(box[..., 2]), np.sin(box[..., 2])
    return (np.abs(dx * c + dy * s) < box[..., 3] / 2) & (np.abs(-dx * s + dy * c) < box[..., 4] / 2)


def headings_from_waypoints(xy, *, min_step_m: float = 1.0, short_step: str = "hold") -> np.ndarray:
    """Heading ``(N, T)`` of each waypoint from the step that reaches it (the origin is prepended).

    Args:
        xy: ``(N, T, 2)`` waypoints.
        min_step_m: steps shorter than this do not define a heading.
        short_step: ``"hold"`` keeps the previous heading (0 before the first defined one); ``"zero"`` resets
            it to 0 (straight ahead), as BEV-Planner does.
    """
    xy = np.asarray(xy, np.float64)
    prev = np.concatenate([np.zeros_like(xy[:, :1]), xy[:, :-1]], axis=1)
    d = xy - prev
    heading = np.arctan2(d[..., 1], d[..., 0])
    short = np.hypot(d[..., 0], d[..., 1]) < min_step_m
    if short_step == "zero":
        return np.where(short, 0.0, heading)
    if short_step != "hold":
        raise MetricError(f"short_step must be 'hold' or 'zero', got {short_step!r}")
    out = np.where(short, np.nan, heading)
    out[:, 0] = np.where(np.isnan(out[:, 0]), 0.0, out[:, 0])
    for k in range(1, out.shape[1]):  # T is small (<= tens of steps): a loop over steps, not samples
        out[:, k] = np.where(np.isnan(out[:, k]), out[:, k - 1], out[:, k])
    return out
