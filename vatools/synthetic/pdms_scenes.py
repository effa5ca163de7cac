"""PDMS scenes of the synthetic world: what a NAVSIM metric cache holds, built from the simulated scene.

An anchor keyframe qualifies when 5 s of future exist (NAVSIM's 10 future frames), so that the GT objects
cover the whole observation window; later anchors have no PDMS scene (and are reported as such).
Map layers: ``roadblock`` = the drivable area (lanes plus parking strips), ``lane`` per direction,
``lane_connector`` for a junction turn, ``intersection`` = the junction disc. The route centerline is the one
NAVSIM's PDM-Closed builds on the scene's nuPlan-layout map (:func:`.nuplan_gpkg.navsim_centerline`: the
route from the start of the route lane the ego starts on); the speed limit is the ego's cruise speed. Initial
state: rear-axle pose, speed along the heading, longitudinal acceleration from the speed profile and lateral
acceleration ``v * yaw rate``.

NAVSIM v2 inputs: the logged ego future as the human plan, the logged ego at -1.5 ... 0 s as the past, the
previous anchor (0.5 s earlier) as ``previous_token``, and at a junction the turn connector's traffic light,
green at every frame (the logged ego drives through it).
"""

from __future__ import annotations

import numpy as np
from shapely.geometry import Polygon

from ..frames import global_to_ego_poses, wrap_angle
from ..metrics.pdms import AGENT_FRAME_DT_S, AGENT_FRAMES, AgentFrame, PDMScene
from ..metrics.pdms.scene import HUMAN_PAST_FRAMES, TRAFFIC_LIGHT_FRAMES
from .nuplan_gpkg import navsim_centerline
from .samples import FIRST_ANCHOR, LAST_ANCHOR
from .world import TICK_DT_S, TICKS_PER_KEYFRAME, Scene

FUTURE_TICKS = int(round((AGENT_FRAMES - 1) * AGENT_FRAME_DT_S / TICK_DT_S))


def navsim_type(category: str) -> str:
    """NAVSIM's object type for a nuScenes-style category name."""
    if category.startswith("vehicle.bicycle") or category.startswith("vehicle.motorcycle"):
        return "bicycle"
    if category.startswith("vehicle."):
        return "vehicle"
    if category.startswith("human."):
        return "pedestrian"
    if category == "movable_object.trafficcone":
        return "traffic_cone"
    if category == "movable_object.barrier":
        return "barrier"
    return "generic_object"


def agent_velocity(agent, tick: int) -> np.ndarray:
    """Global ``(vx, vy)`` of an agent at ``tick``: centred difference of its poses (one-sided at the ends)."""
    prev, nxt = max(tick - 1, 0), min(tick + 1, len(agent.poses) - 1)
    return (agent.poses[nxt, :2] - agent.poses[prev, :2]) / ((nxt - prev) * TICK_DT_S)


def _agent_frame(scene: Scene, tick: int) -> AgentFrame:
    agents = scene.agents
    pose = np.array([a.poses[tick] for a in agents]).reshape(-1, 3)
    vel = np.array([agent_velocity(a, tick) for a in agents]).reshape(-1, 2)
    return AgentFrame(
        track_ids=np.array([a.track_id for a in agents], dtype=object),
        types=np.array([navsim_type(a.category) for a in agents], dtype=object),
        x=pose[:, 0], y=pose[:, 1], yaw=pose[:, 2],
        length=np.array([a.length for a in agents], float), width=np.array([a.width for a in agents], float),
        vx=vel[:, 0], vy=vel[:, 1])


def ego_initial_state(scene: Scene, tick: int) -> np.ndarray:
    """NAVSIM's 7-vector of the ego at ``tick``: rear-axle x, y, yaw, then vx, vy, ax, ay (ego frame)."""
    prev, nxt = max(tick - 1, 0), min(tick + 1, len(scene.ego_poses) - 1)
    dt = (nxt - prev) * TICK_DT_S
    v = float(scene.ego_speed[tick])
    ax = float(scene.ego_speed[nxt] - scene.ego_speed[prev]) / dt
    yaw_rate = float(wrap_angle(scene.ego_poses[nxt, 2] - scene.ego_poses[prev, 2])) / dt
    x, y, yaw = scene.ego_poses[tick]
    return np.array([x, y, yaw, v, 0.0, ax, v * yaw_rate])


def scene_map(scene: Scene) -> tuple[dict, list[str]]:
    """``(map_polygons, route_lane_ids)`` of a synthetic scene, global frame."""
    polygons = {"roadblock": {f"{scene.name}-road{i}": _poly(r) for i, r in enumerate(scene.drivable_area)},
                "lane": {}, "lane_connector": {},
                "intersection": {f"{scene.name}-junction{i}": _poly(r) for i, r in enumerate(scene.intersections)}}
    route = []
    for lane in scene.lanes:
        polygons[lane.layer][lane.lane_id] = _poly(lane.ring)
        if lane.on_route:
            route.append(lane.lane_id)
    return {k: v for k, v in polygons.items() if v}, route


def _poly(ring):
    p = Polygon(ring)
    return p if p.is_valid else p.buffer(0)


def pdm_scenes(scene: Scene) -> dict[str, PDMScene]:
    """PDMS scenes of every qualifying anchor of ``scene``, keyed by sample token."""
    polygons, route = scene_map(scene)
    connectors = [i for i in polygons.get("lane_connector", {}) if i in route]
    lights = [{i: False for i in connectors}] * TRAFFIC_LIGHT_FRAMES if connectors else None
    last_tick = len(scene.ego_poses) - 1
    out = {}
    for k in range(FIRST_ANCHOR, LAST_ANCHOR + 1):
        tick = k * TICKS_PER_KEYFRAME
        if tick + FUTURE_TICKS > last_tick:
            break
        frames = [_agent_frame(scene, tick + j * TICKS_PER_KEYFRAME) for j in range(AGENT_FRAMES)]
        token = f"{scene.name}-k{k:02d}"
        future = scene.ego_poses[tick + TICKS_PER_KEYFRAME:tick + 9 * TICKS_PER_KEYFRAME:TICKS_PER_KEYFRAME]
        past = [ego_initial_state(scene, tick - j * TICKS_PER_KEYFRAME) for j in range(HUMAN_PAST_FRAMES - 1, -1, -1)]
        out[token] = PDMScene(token=token, initial_state=ego_initial_state(scene, tick), agents=frames,
                              map_polygons=polygons, route_lane_ids=route,
                              centerline=navsim_centerline(scene, scene.ego_poses[tick]),
                              speed_limit_mps=scene.speed_limit_mps, traffic_lights=lights,
                              human_trajectory=global_to_ego_poses(future, scene.ego_poses[tick]),
                              human_past=np.stack(past),
                              previous_token=f"{scene.name}-k{k - 1:02d}" if k > FIRST_ANCHOR else None)
    return out
