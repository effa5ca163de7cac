"""PDMS map inputs of a NAVSIM scene from a nuPlan map, derived as NAVSIM's metric caching derives them.

NAVSIM's ``MetricCacheProcessor`` runs PDM-Closed once on the current frame, and the cache keeps what that
planner built from the map. This module rebuilds the same four things from a :class:`~.nuplan_map.NuPlanMap`
(ids are the GPKG ``fid`` strings; global UTM frame, metres, radians):

* **Route correction** (``route_utils.route_roadblock_correction``): the current roadblock is the on-route
  roadblock (or roadblock connector) within 1 m of the rear axle whose interior lane passes nearest with a
  heading error below pi/4 and a displacement below 3 m (else the nearest such off-route one, else the nearest
  one). An off-route start is joined to the route by a backward BFS (15 roadblocks) or else a forward BFS (30)
  to one of the first three route roadblocks; consecutive route roadblocks that are not linked get the
  roadblocks of a forward BFS between them; the route is cut where a roadblock connector overlaps an earlier
  one by more than 1 m^2 (a loop).
* **Route lanes**: the interior lanes and lane connectors of the corrected route, in route order.
* **Drivable map** (``PDMDrivableMap.from_simulation``): within a 100 m square patch around the ego's centre,
  the roadblocks' polygons (layer ``roadblock``), their lanes (``lane``), the lane connectors of the roadblock
  connectors (``lane_connector``; the connectors' own polygons are not used), intersections and car parks.
* **Centerline** (``_get_starting_lane``, ``_get_discrete_centerline``): the starting lane is the on-route lane
  of the drivable map under the rear axle whose nearest baseline point has the smallest heading error (else the
  route lane containing the ego's centre, else the one nearest the ego's footprint); a Dijkstra search over the
  route's lane graph (edge cost = baseline length) runs from it to the last roadblock of the 30 route
  roadblocks starting at its own, and the centerline is the concatenation of the found lanes' baseline paths,
  joints repeated as NAVSIM keeps them. The speed limit is the starting lane's (None when the map has none).

NAVSIM's tie-breaks are kept: the first minimum wins, lists keep GPKG row order, the Dijkstra queue breaks
equal costs by insertion order, and the BFS tracks parents per depth. One order differs: the lanes under the
rear axle are taken in layer and row order, where NAVSIM takes its STR-tree's order, which decides only
between two lanes with exactly equal heading errors. Where NAVSIM's code would fail on a
roadblock id the map lacks, a :class:`DatasetError` names the id.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely

from vatools.errors import DatasetError

from .nuplan_map import NuPlanMap

#: NAVSIM's metric-caching constants
MAP_RADIUS_M = 100.0
CANDIDATE_RADIUS_M = 1.0
HEADING_ERROR_MAX = np.pi / 4
DISPLACEMENT_MAX_M = 3.0
BFS_BACKWARD_DEPTH = 15
BFS_FORWARD_DEPTH = 30
DIJKSTRA_ROADBLOCKS = 30
LOOP_AREA_M2 = 1.0
#: nuPlan's ego (Chrysler Pacifica): rear axle to the box centre, box length and width
REAR_AXLE_TO_CENTER_M = 1.461
EGO_LENGTH_M, EGO_WIDTH_M = 5.176, 2.297


def normalize_angle(angle):
    """Angle in (-pi, pi] as NAVSIM computes it (atan2 of sine and cosine)."""
    return np.arctan2(np.sin(angle), np.cos(angle))


def baseline_headings(points: np.ndarray) -> np.ndarray:
    """NuPlan's discrete-path headings: each point's heading to its successor, the last repeating the one before."""
    d = np.diff(points, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.append(h, h[-1:])


@dataclass(frozen=True)
class LaneEdge:
    """A lane or lane connector of the lane graph (``layer`` ``"lane"`` or ``"lane_connector"``)."""

    id: str
    layer: str
    roadblock: str
    outgoing: tuple[str, ...]
    polygon: object
    baseline: np.ndarray
    speed_limit_mps: float | None

    @cached_property
    def headings(self) -> np.ndarray:
        """Headings of the baseline points (:func:`baseline_headings`)."""
        return baseline_headings(self.baseline)

    @cached_property
    def length(self) -> float:
        """Baseline length, the Dijkstra edge cost."""
        return float(shapely.length(shapely.LineString(self.baseline)))

    def nearest(self, xy) -> tuple[float, float]:
        """(distance, heading) of the baseline point nearest ``xy`` (the first of equals)."""
        dist = np.sqrt(((self.baseline - np.asarray(xy, float)[None]) ** 2).sum(-1))
        k = int(np.argmin(dist))
        return float(dist[k]), float(self.headings[k])


@dataclass(frozen=True)
class Block:
    """A roadblock or roadblock connector (``layer``), its interior lane ids and roadblock neighbours."""

    id: str
    layer: str
    polygon: object
    interior: tuple[str, ...]
    incoming: tuple[str, ...]
    outgoing: tuple[str, ...]


class RoadGraph:
    """The roadblock and lane graphs of a :class:`NuPlanMap`, built object by object on demand."""

    def __init__(self, nuplan_map: NuPlanMap):
        self.map = nuplan_map
        self._blocks: dict[str, Block | None] = {}
        self._edges: dict[str, LaneEdge] = {}

    def block(self, fid) -> Block | None:
        """The roadblock ``fid``, else the roadblock connector ``fid``, else None (as the devkit's lookups)."""
        fid = str(fid)
        if fid not in self._blocks:
            m = self.map
            if fid in m.layer("roadblock"):
                rb = m.roadblock(fid)
                self._blocks[fid] = Block(fid, "roadblock", rb["polygon"], tuple(rb["lanes"]),
                                          tuple(rb["incoming"]), tuple(rb["outgoing"]))
            elif fid in m.layer("roadblock_connector"):
                rc = m.roadblock_connector(fid)
                self._blocks[fid] = Block(fid, "roadblock_connector", rc["polygon"], tuple(rc["lane_connectors"]),
                                          (rc["from"],), (rc["to"],))
            else:
                self._blocks[fid] = None
        return self._blocks[fid]

    def existing_block(self, fid, named_by: str = "the map") -> Block:
        """:meth:`block` of an id the map itself names; a :class:`DatasetError` when it does not exist."""
        block = self.block(fid)
        if block is None:
            raise DatasetError(f"{named_by} names roadblock {fid}, which the map lacks", path=str(self.map.path),
                               field="roadblock")
        return block

    def edge(self, fid) -> LaneEdge:
        """The lane or lane connector ``fid``."""
        fid = str(fid)
        if fid not in self._edges:
            try:
                self._edges[fid] = self._read_edge(fid)
            except KeyError as exc:          # a relation the map names but does not hold
                raise DatasetError(f"lane graph edge {fid}: {exc.args[0]}", path=str(self.map.path),
                                   field="lane") from None
        return self._edges[fid]

    def _read_edge(self, fid: str) -> LaneEdge:
        m = self.map
        if fid in m.layer("lane"):
            lane = m.lane(fid)
            return LaneEdge(fid, "lane", lane["roadblock"], tuple(lane["outgoing"]), lane["polygon"],
                            m.baseline_path(fid), lane["speed_limit_mps"])
        conn = m.lane_connector(fid)
        return LaneEdge(fid, "lane_connector", conn["roadblock_connector"], (conn["entry_lane"],), conn["polygon"],
                        m.baseline_path(fid), conn["speed_limit_mps"])

    def proximal(self, layer: str, x: float, y: float, radius: float) -> list[str]:
        """Ids of ``layer`` intersecting the square patch of half-side ``radius`` (GPKG row order); [] if absent."""
        lay = self.map.layer_or_none(layer)
        return [] if lay is None else lay.within(x, y, radius)

    def nearest(self, layer: str, x: float, y: float) -> str | None:
        """The id of the ``layer`` feature nearest (x, y) (the devkit's ``get_distance_to_nearest_map_object``)."""
        lay = self.map.layer_or_none(layer)
        if lay is None or not len(lay):
            return None
        return str(lay.ids[int(np.argmin(shapely.distance(lay.geometries, shapely.Point(x, y))))])


# ------------------------------------------------------------------------------------------------ route
def current_roadblock_candidates(graph: RoadGraph, pose, route_ids) -> tuple[Block, list[Block]]:
    """The roadblock the ego is on and the candidates it was chosen from (``get_current_roadblock_candidates``)."""
    x, y, heading = (float(v) for v in pose[:3])
    candidates = [graph.existing_block(i) for layer in ("roadblock", "roadblock_connector")
                  for i in graph.proximal(layer, x, y, CANDIDATE_RADIUS_M)]
    if not candidates:
        for layer in ("roadblock", "roadblock_connector"):
            fid = graph.nearest(layer, x, y)
            if fid is not None:
                candidates.append(graph.existing_block(fid))
    if not candidates:
        raise DatasetError("the map has no roadblocks", path=str(graph.map.path))
    route = set(route_ids)
    on_route: list[Block] = []
    off_route: list[Block] = []
    on_route_err: list[float] = []
    off_route_err: list[float] = []
    block_err: list[float] = []
    for block in candidates:
        best_disp = np.inf        # (NAVSIM also keeps this lane's heading error, and never reads it)
        for lane_id in block.interior:
            disp, lane_heading = graph.edge(lane_id).nearest((x, y))
            head = abs(float(normalize_angle(lane_heading - heading)))
            best_disp = min(best_disp, disp)
            if head < HEADING_ERROR_MAX and disp < DISPLACEMENT_MAX_M:
                (on_route if block.id in route else off_route).append(block)
                (on_route_err if block.id in route else off_route_err).append(disp)
        block_err.append(best_disp)
    if on_route:
        return on_route[int(np.argmin(on_route_err))], on_route
    if off_route:
        return off_route[int(np.argmin(off_route_err))], off_route
    return candidates[int(np.argmin(block_err))], candidates


def roadblock_bfs(graph: RoadGraph, start: str, targets, max_depth: int, forward: bool):
    """``BreadthFirstSearchRoadBlock.search``: ``(path blocks, path ids), found``; parents are kept per depth."""
    targets = [targets] if isinstance(targets, str) else list(targets)
    start_block = graph.existing_block(start, "the route")
    queue: deque[Block | None] = deque([start_block, None])
    parent: dict[str, Block | None] = {f"{start_block.id}_1": None}
    end, end_depth, depth, found = start_block, 1, 1, False
    while queue:
        current = queue.popleft()
        if depth > max_depth:
            break
        if current is None:
            depth += 1
            queue.append(None)
            if queue[0] is None:
                break
            continue
        if current.id in targets and depth <= max_depth:
            end, end_depth, found = current, depth, True
            break
        for nxt_id in (current.outgoing if forward else current.incoming):
            nxt = graph.existing_block(nxt_id, f"roadblock {current.id}")
            queue.append(nxt)
            parent[f"{nxt.id}_{depth + 1}"] = current
            end, end_depth = nxt, depth + 1
    path = [end]
    while (up := parent[f"{end.id}_{end_depth}"]) is not None:
        end = up
        path.append(end)
        end_depth -= 1
    if forward:
        path.reverse()
    return (path, [b.id for b in path]), found


def remove_route_loops(blocks: list[Block]) -> list[Block]:
    """The route cut before the first roadblock connector overlapping an earlier one by more than 1 m^2."""
    seen: list = []
    for idx, block in enumerate(blocks):
        if block.layer != "roadblock_connector":
            continue
        if not seen:
            seen.append(block.polygon)
            continue
        # NAVSIM's ``if loop_idx:`` cannot fire at index 0, and index 0 is never a second connector
        if any(shapely.intersection(p, block.polygon).area > LOOP_AREA_M2
               for p in seen if shapely.intersects(p, block.polygon)):
            return blocks[:idx]
        seen.append(block.polygon)
    return blocks


def load_route(graph: RoadGraph, roadblock_ids, token: str = "?") -> list[Block]:
    """The route's blocks, duplicates removed in order (``_load_route_dicts``)."""
    blocks = []
    for fid in dict.fromkeys(str(i) for i in roadblock_ids):
        block = graph.block(fid)
        if block is None:
            raise DatasetError(f"route roadblock {fid} is neither a roadblock nor a roadblock connector of the map",
                               path=str(graph.map.path), token=token, field="roadblock_ids")
        blocks.append(block)
    if not blocks:
        raise DatasetError("the scene has no route", token=token, field="roadblock_ids")
    return blocks


def route_roadblock_correction(graph: RoadGraph, pose, route: list[Block]) -> list[Block]:
    """NAVSIM's ``route_roadblock_correction`` of the route blocks for the rear-axle ``pose`` (x, y, yaw)."""
    start, start_candidates = current_roadblock_candidates(graph, pose, [b.id for b in route])
    start_ids = [b.id for b in start_candidates]
    blocks, ids = list(route), [b.id for b in route]
    if start.id not in ids:       # fix 1: the ego starts off the route
        (path, path_ids), found = roadblock_bfs(graph, ids[0], start_ids, BFS_BACKWARD_DEPTH, forward=False)
        if found:
            blocks[:0], ids[:0] = path[:-1], path_ids[:-1]
        else:
            (path, path_ids), found = roadblock_bfs(graph, start.id, ids[:3], BFS_FORWARD_DEPTH, forward=True)
            if found:
                end = int(np.argmax(np.array(ids) == path_ids[-1]))
                blocks, ids = path + blocks[end + 1:], path_ids + ids[end + 1:]
    inserts = {}                   # fix 2: link consecutive route blocks that are not neighbours
    for i in range(len(blocks) - 1):
        if ids[i] in blocks[i + 1].incoming:
            continue
        (path, path_ids), found = roadblock_bfs(graph, ids[i], ids[i + 1], BFS_FORWARD_DEPTH, forward=True)
        if found and len(path) >= 3:
            inserts[i] = path[1:-1]
    offset = 1
    for i, path in inserts.items():
        blocks[i + offset:i + offset] = path
        offset += len(path)
    return remove_route_loops(blocks)      # fix 3


# ------------------------------------------------------------------------------------------------ lanes
def drivable_map(graph: RoadGraph, center_xy, radius: float = MAP_RADIUS_M) -> dict[str, dict[str, object]]:
    """``{layer: {id: polygon}}`` of ``PDMDrivableMap.from_simulation`` around the ego's centre."""
    x, y = (float(v) for v in center_xy)
    out: dict[str, dict[str, object]] = {"roadblock": {}, "lane": {}, "lane_connector": {}}
    roadblocks = [graph.existing_block(i) for i in graph.proximal("roadblock", x, y, radius)]
    connectors = [graph.existing_block(i) for i in graph.proximal("roadblock_connector", x, y, radius)]
    for block in roadblocks:
        out["roadblock"][block.id] = block.polygon
    for layer, blocks in (("lane", roadblocks), ("lane_connector", connectors)):
        for block in blocks:
            for fid in block.interior:
                out[layer][fid] = graph.edge(fid).polygon
    for layer in ("intersection", "carpark_area"):
        found = graph.proximal(layer, x, y, radius)
        if found:
            out[layer] = {fid: graph.map.layer(layer).geometry(fid) for fid in found}
    return {k: v for k, v in out.items() if v}


def ego_footprint(pose):
    """The ego box polygon of a rear-axle pose."""
    x, y, h = (float(v) for v in pose[:3])
    c, s = np.cos(h), np.sin(h)
    cx, cy = x + REAR_AXLE_TO_CENTER_M * c, y + REAR_AXLE_TO_CENTER_M * s
    hl, hw = EGO_LENGTH_M / 2, EGO_WIDTH_M / 2
    corners = [(cx + a * hl * c - b * hw * s, cy + a * hl * s + b * hw * c) for a, b in ((1, 1), (-1, 1), (-1, -1),
                                                                                           (1, -1))]
    return shapely.Polygon(corners)


def starting_lane(graph: RoadGraph, pose, route_lanes: list[str], drivable: dict) -> LaneEdge:
    """PDM-Closed's starting lane (``_get_starting_lane``)."""
    x, y, heading = (float(v) for v in pose[:3])
    route = set(route_lanes)
    point = shapely.Point(x, y)
    under = [fid for layer in drivable.values() for fid, poly in layer.items()
             if fid in route and shapely.intersects(poly, point)]
    if under:
        errors = [abs(float(normalize_angle(graph.edge(fid).nearest((x, y))[1] - heading))) for fid in under]
        return graph.edge(under[int(np.argmin(errors))])
    center = shapely.Point(x + REAR_AXLE_TO_CENTER_M * np.cos(heading), y + REAR_AXLE_TO_CENTER_M * np.sin(heading))
    footprint, best, best_dist = ego_footprint(pose), graph.edge(route_lanes[0]), np.inf
    for fid in route_lanes:
        edge = graph.edge(fid)
        if shapely.contains(edge.polygon, center):
            return edge
        dist = float(shapely.distance(edge.polygon, footprint))
        if dist < best_dist:
            best, best_dist = edge, dist
    return best


def dijkstra(graph: RoadGraph, start: LaneEdge, candidates, target_block: str) -> tuple[list[LaneEdge], bool]:
    """NAVSIM's lane-level ``Dijkstra.search``: the path to a lane of ``target_block`` (else the cheapest deepest)."""
    allowed = set(candidates)
    queue, frontier, dist, depth = [start], [start.id], [1.0], [1]
    parent: dict[str, LaneEdge | None] = {start.id: None}
    expanded, expanded_ids, expanded_dist, expanded_depth = [], set(), [], []
    end, found = start, False
    while queue:
        d, idx = min((val, k) for k, val in enumerate(dist))
        current, current_depth = queue[idx], depth[idx]
        del dist[idx], queue[idx], frontier[idx], depth[idx]
        if current.roadblock == target_block:
            end, found = current, True
            break
        expanded.append(current)
        expanded_ids.add(current.id)
        expanded_dist.append(d)
        expanded_depth.append(current_depth)
        for nxt_id in current.outgoing:
            if nxt_id not in allowed:
                continue
            nxt = graph.edge(nxt_id)
            alt = d + nxt.length
            if nxt_id not in expanded_ids and nxt_id not in frontier:
                parent[nxt_id] = current
                queue.append(nxt)
                frontier.append(nxt_id)
                dist.append(alt)
                depth.append(current_depth + 1)
            elif nxt_id in frontier:
                k = frontier.index(nxt_id)
                if alt < dist[k]:
                    parent[nxt_id], dist[k], depth[k] = current, alt, current_depth + 1
    if not found:
        deepest = max(expanded_depth)
        at_depth = [k for k, dep in enumerate(expanded_depth) if dep == deepest]
        end = expanded[at_depth[min((expanded_dist[k], n) for n, k in enumerate(at_depth))[1]]]
    path = [end]
    while (up := parent[path[-1].id]) is not None:
        path.append(up)
    return path[::-1], found


def discrete_centerline(graph: RoadGraph, start: LaneEdge, route: list[Block], route_lanes) -> np.ndarray:
    """``_get_discrete_centerline``: the baselines of the Dijkstra path from ``start``, concatenated ``(P, 2)``."""
    ids = np.array([b.id for b in route])
    first = int(np.argmax(ids == start.roadblock))
    window = route[first:first + DIJKSTRA_ROADBLOCKS]
    path, _ = dijkstra(graph, start, route_lanes, window[-1].id)
    return np.concatenate([edge.baseline for edge in path])


def scene_map_record(nuplan_map: NuPlanMap, rear_axle_pose, roadblock_ids, token: str = "?",
                     graph: RoadGraph | None = None) -> dict:
    """The PDMS map record of a scene: ``map_polygons``, ``route_lane_ids``, ``centerline``, ``speed_limit_mps``.

    ``rear_axle_pose`` is the current frame's (x, y, yaw) in the map's frame, ``roadblock_ids`` its route.
    """
    graph = graph or RoadGraph(nuplan_map)
    pose = np.asarray(rear_axle_pose, float)
    corrected = route_roadblock_correction(graph, pose, load_route(graph, roadblock_ids, token))
    route = list({b.id: b for b in corrected}.values())        # reloaded without repeats, as NAVSIM does
    route_lanes = list(dict.fromkeys(fid for block in route for fid in block.interior))
    center = pose[:2] + REAR_AXLE_TO_CENTER_M * np.array([np.cos(pose[2]), np.sin(pose[2])])
    drivable = drivable_map(graph, center)
    if not route_lanes:
        raise DatasetError("the corrected route has no lanes", path=str(nuplan_map.path), token=token,
                           field="roadblock_ids")
    start = starting_lane(graph, pose, route_lanes, drivable)
    return {"map_polygons": drivable, "route_lane_ids": route_lanes,
            "centerline": discrete_centerline(graph, start, route, route_lanes),
            "speed_limit_mps": start.speed_limit_mps, "route_roadblock_ids": [b.id for b in route],
            "starting_lane": start.id}
