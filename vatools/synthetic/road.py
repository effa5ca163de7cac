"""Road geometry of the synthetic world: routes built from curvature profiles, lanes and drivable area.

Global (world) frame: x east, y north, metres; heading counter-clockwise from +x. Traffic drives on the
right. A :class:`Route` is the centre line of the ego's lane, sampled every ``ds`` metres; other lanes are
lateral offsets of it (positive = left of the direction of travel). The road's drivable area is the union
of strips around routes, each strip given by how far it reaches left and right of its route.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely.geometry import MultiPolygon, Polygon
from shapely.ops import unary_union

LANE_WIDTH_M = 3.5


@dataclass(frozen=True)
class Route:
    """A densely sampled path: ``xy (P, 2)``, ``heading (P,)``, arc length ``s (P,)``, curvature ``(P,)``."""

    xy: np.ndarray
    heading: np.ndarray
    s: np.ndarray
    curvature: np.ndarray

    @staticmethod
    def from_curvature(start_xy, start_heading, segments, ds: float = 0.25) -> Route:
        """Integrate a piecewise-constant curvature profile ``[(length_m, curvature_1/m), ...]``."""
        kappa = np.concatenate([np.full(max(1, int(round(length / ds))), k) for length, k in segments])
        heading = start_heading + np.concatenate([[0.0], np.cumsum(kappa * ds)])
        # midpoint rule: the chord of each step points along the mean heading of the step
        mid = 0.5 * (heading[1:] + heading[:-1])
        steps = ds * np.stack([np.cos(mid), np.sin(mid)], -1)
        xy = np.asarray(start_xy, float) + np.concatenate([np.zeros((1, 2)), np.cumsum(steps, 0)])
        s = ds * np.arange(len(xy))
        return Route(xy, heading, s, np.concatenate([kappa, kappa[-1:]]))

    @property
    def length(self) -> float:
        """The route's arc length in metres."""
        return float(self.s[-1])

    def normal(self) -> np.ndarray:
        """Unit left normals ``(P, 2)``."""
        return np.stack([-np.sin(self.heading), np.cos(self.heading)], -1)

    def offset(self, lateral) -> Route:
        """The path ``lateral`` metres to the left (scalar or per-point array), re-parametrised by arc length."""
        lateral = np.broadcast_to(np.asarray(lateral, float), self.s.shape)
        xy = self.xy + self.normal() * lateral[:, None]
        d = np.diff(xy, axis=0)
        seg = np.hypot(d[:, 0], d[:, 1])
        s = np.concatenate([[0.0], np.cumsum(seg)])
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        heading = np.concatenate([heading, heading[-1:]])
        dh = np.gradient(heading, s, edge_order=1) if len(s) > 2 else np.zeros_like(s)
        return Route(xy, heading, s, dh)

    def at(self, s_query) -> np.ndarray:
        """Poses ``(..., 3)`` = (x, y, heading) at arc lengths ``s_query`` (clamped to the route)."""
        s_query = np.clip(np.asarray(s_query, float), 0.0, self.length)
        x = np.interp(s_query, self.s, self.xy[:, 0])
        y = np.interp(s_query, self.s, self.xy[:, 1])
        h = np.interp(s_query, self.s, self.heading)
        return np.stack([x, y, h], -1)

    def project(self, xy, hint: int | None = None, window: int = 200) -> tuple[float, float, int]:
        """Arc length, signed lateral offset (left positive) and index of the closest route point to ``xy``."""
        if hint is None:
            lo, hi = 0, len(self.s)
        else:
            lo, hi = max(0, hint - window), min(len(self.s), hint + window)
        d = self.xy[lo:hi] - np.asarray(xy, float)
        i = lo + int(np.argmin(np.einsum("ij,ij->i", d, d)))
        t = np.array([np.cos(self.heading[i]), np.sin(self.heading[i])])
        r = np.asarray(xy, float) - self.xy[i]
        return float(self.s[i] + r @ t), float(t[0] * r[1] - t[1] * r[0]), i

    def strip(self, left_m: float, right_m: float) -> Polygon:
        """The polygon reaching ``left_m`` to the left and ``right_m`` to the right of the route."""
        n = self.normal()
        left = self.xy + n * left_m
        right = self.xy - n * right_m
        poly = Polygon(np.concatenate([left, right[::-1]]))
        return poly if poly.is_valid else poly.buffer(0)


def drivable_polygons(strips: list[Polygon]) -> list[np.ndarray]:
    """Exterior rings ``(P, 2)`` of the union of road strips (closing vertex dropped), largest first."""
    union = unary_union(strips)
    parts = list(union.geoms) if isinstance(union, MultiPolygon) else [union]
    parts.sort(key=lambda p: -p.area)
    return [np.asarray(p.exterior.coords)[:-1] for p in parts if not p.is_empty]


def smooth_step(u):
    """0 -> 1 with zero slope at both ends (cosine blend), for lane changes."""
    u = np.clip(u, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * u)
