"""The synthetic world's maps as nuPlan GeoPackages: one location per scene, same tables, columns and relations.

Each scene becomes ``maps_root/synthetic-<scene>/1.0/map.gpkg``; the world's metres are UTM zone 31 metres
(EPSG:32631): the world's origin then lies near longitude 0 on the equator, where geometries stored as WGS84
degrees (as nuPlan stores them) come back to within 5e-10 m. The layout follows nuPlan's:

* each direction of a road is a roadblock (``lane_groups_polygons``) holding its lanes (``lanes_polygons``,
  ``lane_index`` 0 = leftmost); the ego's first roadblock carries the scene's whole drivable area (so that the
  drivable map NAVSIM builds covers what the scene's own map record covers), the others their lanes' union;
* a junction turn is a lane connector (``lane_connectors`` with its polygon in
  ``gen_lane_connectors_scaled_width_polygons``) inside a roadblock connector (``lane_group_connectors``) from
  the approach road's roadblock to the crossing road's, in the junction's ``intersections`` feature;
* baseline paths (``baseline_paths``) give each lane's and connector's centerline and speed limit.

The baselines of the lanes the ego drives follow its route (the approach lane up to the turn, the turn, then
the exit lane; on a lane-change road, the starting lane's baseline is the lane-change path), so the centerline
NAVSIM's starting-lane choice and Dijkstra search build from this map is the scene's route: PDMS scored from
logs + GPKG then equals PDMS scored from the scene's direct record. Lanes off the route are centred in their
polygons and point in their own direction of travel.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import unary_union

from ..frames import wrap_angle
from ..loaders.nuplan_map import write_gpkg
from ..loaders.nuplan_scene import baseline_headings
from .world import Scene

MAP_VERSION = "1.0"
CRS = "EPSG:32631"


def location(scene: Scene) -> str:
    """The map location name of ``scene`` (its frames' ``map_location``)."""
    return f"synthetic-{scene.name}"


def _polygon(ring) -> Polygon:
    p = Polygon(ring)
    return p if p.is_valid else p.buffer(0)


def _centre(ring: np.ndarray) -> np.ndarray:
    """The centre line of a strip ring written as left edge + reversed right edge (``Route.strip``)."""
    half = len(ring) // 2
    return 0.5 * (ring[:half] + ring[half:][::-1])


def route_baselines(scene: Scene) -> dict[str, np.ndarray]:
    """Baseline ``(P, 2)`` of every lane and lane connector of ``scene``'s map (see the module docstring)."""
    route_xy = scene.route.xy
    turn = next((lane.lane_id for lane in scene.lanes if lane.layer == "lane_connector"), None)
    if turn is not None:      # the route split where its curvature starts and ends
        bend = np.flatnonzero(scene.route.curvature[:-1] != 0)
        first, last = int(bend[0]), int(bend[-1]) + 1
    out = {}
    for lane in scene.lanes:
        if lane.lane_id == turn:
            out[lane.lane_id] = route_xy[first:last + 1]
        elif turn is not None and lane.on_route:        # the approach lane, then the exit lane
            out[lane.lane_id] = route_xy[:first + 1] if lane.lane_id.startswith("main") else route_xy[last:]
        elif lane.on_route and lane.lane_id.endswith("fwd0"):
            out[lane.lane_id] = route_xy
        else:
            centre = _centre(lane.ring)
            out[lane.lane_id] = centre[::-1] if "-back" in lane.lane_id else centre
    return out


def route_successors(scene: Scene) -> dict[str, list[str]]:
    """On-route lane id -> the route lanes driven from it to the route's end (itself first)."""
    route = [lane.lane_id for lane in scene.lanes if lane.on_route]
    if "turn" not in route:
        return {lane: [lane] for lane in route}
    chain = [next(i for i in route if i.startswith("main")), "turn", next(i for i in route if i.startswith("cross"))]
    return {lane: chain[k:] for k, lane in enumerate(chain)}


def navsim_centerline(scene: Scene, pose) -> np.ndarray:
    """The route centerline NAVSIM's PDM-Closed builds on this map for the rear-axle ``pose`` (x, y, yaw).

    Written from the map's construction rather than by searching it: the starting lane is the on-route lane
    under the rear axle whose nearest baseline point has the smallest heading error (lanes before the lane
    connector, the first on ties); the centerline is its baseline followed by those of the lanes after it.
    """
    baselines, successors = route_baselines(scene), route_successors(scene)
    x, y, yaw = (float(v) for v in pose[:3])
    under = [lane for kind in ("lane", "lane_connector") for lane in scene.lanes
             if lane.layer == kind and lane.on_route and _polygon(lane.ring).intersects(Point(x, y))]
    if not under:
        return np.concatenate([baselines[i] for i in successors[next(iter(successors))]])
    errors = []
    for lane in under:
        base = baselines[lane.lane_id]
        k = int(np.argmin(np.sqrt(((base - (x, y)) ** 2).sum(-1))))
        errors.append(abs(float(wrap_angle(baseline_headings(base)[k] - yaw))))
    start = under[int(np.argmin(errors))].lane_id
    return np.concatenate([baselines[i] for i in successors[start]])


def scene_layers(scene: Scene) -> tuple[dict[str, list[dict]], list[str]]:
    """``(layers for write_gpkg, route roadblock ids)`` of ``scene``."""
    area = _polygon(scene.drivable_area[0])
    limit = float(scene.speed_limit_mps)
    baselines = route_baselines(scene)
    turn = next((lane for lane in scene.lanes if lane.layer == "lane_connector"), None)
    layers: dict[str, list[dict]] = {k: [] for k in ("roadblock", "lane", "baseline_path", "roadblock_connector",
                                                     "lane_connector", "lane_connector_polygon", "intersection")}
    fids: dict[str, int] = {}

    def fid(name: str) -> int:
        return fids.setdefault(name, len(fids) + 1)

    def add_baseline(lane=None, connector=None):
        layers["baseline_path"].append({"fid": fid(f"path:{lane or connector}"),
                                        "geometry": LineString(baselines[lane or connector]),
                                        "lane_fid": fids.get(lane), "lane_connector_fid": fids.get(connector),
                                        "speed_limit_mps": limit})

    groups: dict[str, list[str]] = {}
    for lane in scene.lanes:
        if lane.layer == "lane":
            road, direction = lane.lane_id.rsplit("-", 1)
            groups.setdefault(f"{road}-{direction.rstrip('0123456789')}", []).append(lane.lane_id)
    rings = {lane.lane_id: lane.ring for lane in scene.lanes}
    for k, (group, members) in enumerate(groups.items()):
        # the first roadblock (the ego's road) carries the whole drivable area, the others their lanes' union
        polygon = area if k == 0 else unary_union([_polygon(rings[i]) for i in members])
        layers["roadblock"].append({"fid": fid(group), "geometry": polygon})
        for lane_id in members:
            # lane i of a direction is the i-th from the right: nuPlan indexes from the left
            layers["lane"].append({"fid": fid(lane_id), "lane_group_fid": fids[group],
                                   "lane_index": len(members) - 1 - int(lane_id[-1]),
                                   "speed_limit_mps": limit, "geometry": _polygon(rings[lane_id])})
            add_baseline(lane=lane_id)
    if turn is not None:
        layers["roadblock_connector"].append({"fid": fid("junction"), "from_lane_group_fid": fids["main-fwd"],
                                              "to_lane_group_fid": fids["cross-fwd"],
                                              "intersection_fid": fid("intersection0"),
                                              "geometry": _polygon(turn.ring)})
        layers["lane_connector"].append({"fid": fid(turn.lane_id), "exit_lane_fid": fids[groups["main-fwd"][0]],
                                         "entry_lane_fid": fids[groups["cross-fwd"][0]],
                                         "lane_group_connector_fid": fids["junction"], "speed_limit_mps": limit,
                                         "traffic_light_stop_line_fids": "",
                                         "geometry": LineString(baselines[turn.lane_id])})
        layers["lane_connector_polygon"].append({"fid": fid(f"polygon:{turn.lane_id}"),
                                                 "lane_connector_fid": fids[turn.lane_id],
                                                 "geometry": _polygon(turn.ring)})
        add_baseline(connector=turn.lane_id)
        route = [fids["main-fwd"], fids["junction"], fids["cross-fwd"]]
    else:
        route = [fids[next(g for g in groups if g.endswith("-fwd"))]]
    for i, ring in enumerate(scene.intersections):
        layers["intersection"].append({"fid": fid(f"intersection{i}"), "geometry": _polygon(ring)})
    return layers, [str(r) for r in route]


def write_scene_map(scene: Scene, maps_root) -> tuple[str, list[str]]:
    """Write ``scene``'s map under ``maps_root``; returns its location and route roadblock ids."""
    layers, route = scene_layers(scene)
    write_gpkg(Path(maps_root) / location(scene) / MAP_VERSION / "map.gpkg", layers, crs=CRS)
    return location(scene), route
