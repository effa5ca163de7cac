"""A seeded procedural driving world: roads, other agents and an ego driven by a kinematic bicycle model.

Global frame: x east, y north, metres, heading counter-clockwise from +x; right-hand traffic. The world
is simulated at 10 Hz (``TICK_DT_S``) for ``DURATION_S`` seconds; keyframes are every 5th tick (2 Hz).
The ego pose is its rear-axle centre (as nuScenes and NAVSIM), heading along the body axis.

Scenario mix (probabilities of :data:`SCENARIO_WEIGHTS`): straight road following a lead car, curve,
lane change past a slow car, stop behind a stopped car, junction turn left / right, oncoming traffic, and a
pedestrian crossing in front of the ego. Every scene also gets parked cars, sidewalk pedestrians and
roadside cones drawn at random. ``make_scene(seed, index)`` is a pure function of its arguments. (One
module of ~420 lines on purpose: a scene is one seeded sequence of random draws, read top to bottom here.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import LineString, Polygon
from shapely.ops import unary_union

from .road import LANE_WIDTH_M, Route, drivable_polygons, smooth_step

#: Bump when the world or its renderer changes, so cached benchmarks are regenerated.
WORLD_VERSION = 3
TICK_DT_S = 0.1
TICKS_PER_KEYFRAME = 5
DURATION_S = 10.0
NUM_TICKS = int(round(DURATION_S / TICK_DT_S)) + 1

WHEELBASE_M = 2.7
EGO_LENGTH_M = 4.084
EGO_WIDTH_M = 1.85
EGO_REAR_OVERHANG_M = 1.0   # rear-axle centre to the rear bumper
EGO_FRONT_M = EGO_LENGTH_M - EGO_REAR_OVERHANG_M  # rear-axle centre to the front bumper

SCENARIO_WEIGHTS = {
    "straight": 0.14,
    "curve": 0.14,
    "lane_change": 0.12,
    "stop": 0.12,
    "junction_left": 0.10,
    "junction_right": 0.10,
    "oncoming": 0.14,
    "pedestrian_crossing": 0.14,
}
#: Scene-level split by index: ``index % 10`` in 0-6 -> train, 7 -> val, 8-9 -> test.
SPLITS = ("train", "val", "test")

VEHICLE_SIZES = {  # category -> (length, width, height) ranges
    "vehicle.car": ((4.2, 4.9), (1.75, 1.95), (1.45, 1.7)),
    "vehicle.truck": ((6.5, 8.5), (2.3, 2.5), (2.6, 3.2)),
}
PEDESTRIAN_SIZE = (0.6, 0.6, 1.75)
CONE_SIZE = (0.4, 0.4, 0.7)


def split_of(index: int) -> str:
    """The split a scene index belongs to (train 70 %, val 10 %, test 20 %)."""
    r = index % 10
    return "train" if r < 7 else ("val" if r == 7 else "test")


@dataclass
class AgentTrack:
    """One other road user: global poses ``(NUM_TICKS, 3)`` (box centre, heading) and its box size."""

    track_id: str
    category: str
    length: float
    width: float
    height: float
    poses: np.ndarray
    color: tuple[int, int, int] = (150, 150, 150)


@dataclass
class LaneLine:
    """A painted line ``(P, 2)`` (global).

    ``kind`` is ``"edge"`` (solid white), ``"centre"`` (solid yellow) or ``"dashed"`` (white lane divider).
    """

    points: np.ndarray
    kind: str


@dataclass
class MapLane:
    """A lane polygon for map-based metrics (PDMS).

    ``ring (P, 2)`` global, ``layer`` ``"lane"`` or ``"lane_connector"``, ``on_route`` when it carries
    the ego's direction of travel on its route.
    """

    lane_id: str
    layer: str
    ring: np.ndarray
    on_route: bool


@dataclass
class Prop:
    """A static roadside object for the renderer: a building or a pole, as an upright box."""

    kind: str
    center: np.ndarray
    heading: float
    length: float
    width: float
    height: float
    color: tuple[int, int, int]


@dataclass
class Scene:
    """Everything the world knows about one scene; renderers and sample builders only read it."""

    name: str
    index: int
    seed: int
    scenario: str
    split: str
    route: Route                 # the ego's navigation route (centre of its target lane)
    ego_poses: np.ndarray        # (NUM_TICKS, 3) rear-axle poses
    ego_speed: np.ndarray        # (NUM_TICKS,) m/s along the heading
    agents: list[AgentTrack]
    drivable_area: list[np.ndarray]
    lane_lines: list[LaneLine]
    props: list[Prop] = field(default_factory=list)
    start_timestamp_us: int = 0
    lanes: list[MapLane] = field(default_factory=list)
    intersections: list[np.ndarray] = field(default_factory=list)
    speed_limit_mps: float = 15.0

    @property
    def num_keyframes(self) -> int:
        """Keyframes in the scene (2 Hz)."""
        return (len(self.ego_poses) - 1) // TICKS_PER_KEYFRAME + 1

    def tick_timestamp_us(self, tick: int) -> int:
        """The timestamp of ``tick`` in integer microseconds."""
        return self.start_timestamp_us + int(round(tick * TICK_DT_S * 1e6))


def _rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 0x5EED]))


def _vehicle(rng, track_id, category="vehicle.car"):
    (l0, l1), (w0, w1), (h0, h1) = VEHICLE_SIZES[category]
    palette = [(200, 40, 40), (40, 70, 180), (230, 230, 230), (30, 30, 30), (120, 120, 130), (200, 170, 40),
               (40, 140, 70), (160, 90, 40)]
    color = palette[int(rng.integers(len(palette)))]
    return dict(track_id=track_id, category=category, length=float(rng.uniform(l0, l1)),
                width=float(rng.uniform(w0, w1)), height=float(rng.uniform(h0, h1)), color=color)


def _along(route: Route, s_of_t: np.ndarray, lateral: float, reverse: bool = False) -> np.ndarray:
    """Poses of an agent at arc lengths ``s_of_t`` on ``route`` offset ``lateral`` to the left."""
    poses = route.at(s_of_t)
    n = np.stack([-np.sin(poses[:, 2]), np.cos(poses[:, 2])], -1)
    poses[:, :2] += n * lateral
    if reverse:
        poses[:, 2] += np.pi
    return poses


def _idm_accel(v, v_target, gap, v_lead, a_max=2.0, b=3.0, s0=2.5, headway=1.4):
    """Intelligent Driver Model acceleration (m/s²), bounded below by -8 m/s² (emergency braking)."""
    v_target = max(v_target, 0.1)
    free = 1.0 - (v / v_target) ** 4
    if gap is None:
        return float(np.clip(a_max * free, -8.0, a_max))
    s_star = s0 + max(0.0, v * headway + v * (v - v_lead) / (2.0 * np.sqrt(a_max * b)))
    return float(np.clip(a_max * (free - (s_star / max(gap, 0.1)) ** 2), -8.0, a_max))


def _simulate_ego(path: Route, s_start: float, v_start: float, v_desired: float, agents: list[AgentTrack],
                  yield_to: set[str]) -> tuple[np.ndarray, np.ndarray]:
    """Pure-pursuit steering + IDM speed on a kinematic bicycle (rear axle) along ``path``."""
    x, y, yaw = path.at(s_start)
    v = v_start
    poses = np.zeros((NUM_TICKS, 3))
    speeds = np.zeros(NUM_TICKS)
    hint = None
    ds = path.s[1] - path.s[0]
    for tick in range(NUM_TICKS):
        poses[tick] = (x, y, yaw)
        speeds[tick] = v
        s, _, hint = path.project((x, y), hint)
        # curve speed: lateral acceleration at most 2.5 m/s² over the next 4 s of path (at least 15 m)
        look = int(max(15.0, 4.0 * v) / ds)
        kappa = np.abs(path.curvature[hint:hint + look]).max(initial=0.0)
        v_target = min(v_desired, np.sqrt(2.5 / kappa) if kappa > 1e-6 else v_desired)
        gap, v_lead = None, 0.0
        for agent in agents:
            a_pose = agent.poses[tick]
            a_s, a_lat, _ = path.project(a_pose[:2])
            # pedestrians the ego yields to count from 1 m outside the ego's lane
            half = LANE_WIDTH_M / 2 + (1.0 if agent.track_id in yield_to else 0.0)
            if abs(a_lat) > half or a_s <= s:
                continue
            g = a_s - s - EGO_FRONT_M - agent.length / 2
            if gap is None or g < gap:
                prev = agent.poses[max(tick - 1, 0)]
                step = np.hypot(*(a_pose[:2] - prev[:2])) / TICK_DT_S
                heading_gap = np.cos(a_pose[2] - yaw)
                gap, v_lead = g, step * max(heading_gap, 0.0)
        accel = _idm_accel(v, v_target, gap, v_lead)
        look_ahead = float(np.clip(3.0 + 0.5 * v, 4.0, 15.0))
        tx, ty, _ = path.at(s + look_ahead)
        dx, dy = tx - x, ty - y
        alpha = np.arctan2(dy, dx) - yaw
        delta = float(np.clip(np.arctan2(2.0 * WHEELBASE_M * np.sin(alpha), look_ahead), -0.6, 0.6))
        x += v * np.cos(yaw) * TICK_DT_S
        y += v * np.sin(yaw) * TICK_DT_S
        yaw += v / WHEELBASE_M * np.tan(delta) * TICK_DT_S
        v = max(0.0, v + accel * TICK_DT_S)
    poses[:, 2] = np.angle(np.exp(1j * poses[:, 2]))
    return poses, speeds


def _lane_lines(route: Route, own_lanes: int, oncoming_lanes: int, right_edge: float, left_edge: float):
    """Painted lines for a road whose ego-direction lane 0 is centred on ``route``."""
    half = LANE_WIDTH_M / 2
    lines = [LaneLine(route.offset(-half).xy, "edge" if right_edge <= half + 0.01 else "dashed_edge")]
    for i in range(1, own_lanes):
        lines.append(LaneLine(route.offset(half + (i - 1) * LANE_WIDTH_M).xy, "dashed"))
    centre = half + (own_lanes - 1) * LANE_WIDTH_M
    lines.append(LaneLine(route.offset(centre).xy, "centre"))
    for i in range(1, oncoming_lanes):
        lines.append(LaneLine(route.offset(centre + i * LANE_WIDTH_M).xy, "dashed"))
    lines.append(LaneLine(route.offset(centre + oncoming_lanes * LANE_WIDTH_M).xy, "edge"))
    lines[0].kind = "edge"
    return lines


def _road_lanes(road: Route, name: str, own_lanes: int, oncoming_lanes: int) -> list[MapLane]:
    """Lane polygons of a road whose ego-direction lane 0 is centred on ``road`` (oncoming lanes to its left)."""
    half = LANE_WIDTH_M / 2
    out = []
    for i in range(own_lanes):
        strip = road.strip(half + i * LANE_WIDTH_M, half - i * LANE_WIDTH_M)
        out.append(MapLane(f"{name}-fwd{i}", "lane", np.asarray(strip.exterior.coords)[:-1], True))
    centre = half + (own_lanes - 1) * LANE_WIDTH_M
    for j in range(oncoming_lanes):
        strip = road.strip(centre + (j + 1) * LANE_WIDTH_M, -(centre + j * LANE_WIDTH_M))
        out.append(MapLane(f"{name}-back{j}", "lane", np.asarray(strip.exterior.coords)[:-1], False))
    return out


def _props(rng, route: Route, right: float, left: float) -> list[Prop]:
    """Buildings and poles beside the road (texture and parallax for visual odometry)."""
    props = []
    s = float(rng.uniform(0, 12))
    while s < route.length:
        side = 1 if rng.random() < 0.5 else -1
        pose = route.at(s)
        n = np.array([-np.sin(pose[2]), np.cos(pose[2])])
        if rng.random() < 0.6:
            depth, length = rng.uniform(6, 14), rng.uniform(8, 20)
            off = (left if side > 0 else right) + rng.uniform(4, 9) + depth / 2
            shade = int(rng.integers(110, 210))
            tint = rng.integers(-25, 25, size=3)
            color = tuple(int(np.clip(shade + t, 60, 240)) for t in tint)
            props.append(Prop("building", pose[:2] + side * off * n, float(pose[2]), float(length), float(depth),
                              float(rng.uniform(6, 18)), color))
            s += length + rng.uniform(2, 8)
        else:
            off = (left if side > 0 else right) + 1.0
            props.append(Prop("pole", pose[:2] + side * off * n, float(pose[2]), 0.3, 0.3, 6.0, (90, 90, 90)))
            s += rng.uniform(8, 15)
    return props


def make_scene(seed: int, index: int) -> Scene:
    """Build and simulate scene ``index`` of the world with ``seed`` (deterministic)."""
    rng = _rng(seed, index)
    names = list(SCENARIO_WEIGHTS)
    p = np.array([SCENARIO_WEIGHTS[n] for n in names])
    scenario = names[int(rng.choice(len(names), p=p / p.sum()))]
    v_desired = float(rng.uniform(7.0, 13.0))
    heading0 = float(rng.uniform(-np.pi, np.pi))
    start = rng.uniform(-500, 500, size=2)
    route_len = 40.0 + v_desired * DURATION_S * 1.6 + 60.0
    half = LANE_WIDTH_M / 2
    own_lanes, oncoming_lanes = 1, 1
    right_extent = half + 2.6   # lane edge + a parking strip
    segments = [(route_len, 0.0)]
    lateral = 0.0
    junction = None
    if scenario == "curve":
        radius = float(rng.uniform(35, 110)) * (1 if rng.random() < 0.5 else -1)
        straight = float(rng.uniform(10, 40))
        segments = [(straight, 0.0), (min(route_len - straight, abs(radius) * np.pi / 2), 1.0 / radius),
                    (route_len, 0.0)]
    elif scenario == "lane_change":
        own_lanes = 2
    elif scenario in ("junction_left", "junction_right"):
        sign = 1.0 if scenario == "junction_left" else -1.0
        radius = float(rng.uniform(10, 14)) if sign > 0 else float(rng.uniform(7, 9))
        approach = float(rng.uniform(28, 55))
        segments = [(approach, 0.0), (radius * np.pi / 2, sign / radius), (route_len, 0.0)]
        junction = (approach, radius, sign)
    route = Route.from_curvature(start, heading0, segments)
    base = route
    if scenario == "lane_change":
        s_lc = float(rng.uniform(15, 35)) + 20.0
        lateral = LANE_WIDTH_M * smooth_step((route.s - s_lc) / (v_desired * 4.0))
        route = base.offset(lateral)
    left_extent = half + (own_lanes - 1) * LANE_WIDTH_M + oncoming_lanes * LANE_WIDTH_M + 0.5
    strips = [base.strip(left_extent, right_extent)]
    lines = _lane_lines(base, own_lanes, oncoming_lanes, right_extent, left_extent)
    roads = [(base, left_extent, right_extent)]
    lanes = _road_lanes(base, "road", own_lanes, oncoming_lanes)
    intersections: list[np.ndarray] = []
    if junction is not None:
        approach, radius, sign = junction
        # the main road continues straight through the junction; the crossing road carries the exit lane
        straight = Route.from_curvature(start, heading0, [(route_len, 0.0)])
        end_pose = route.at(approach + radius * np.pi / 2 + 0.01)
        back = 30.0
        cross_start = end_pose[:2] - back * np.array([np.cos(end_pose[2]), np.sin(end_pose[2])])
        crossing = Route.from_curvature(cross_start, end_pose[2], [(route_len, 0.0)])
        ext = half + LANE_WIDTH_M + 0.5
        strips = [straight.strip(ext, half + 0.5), crossing.strip(ext, half + 0.5),
                  route.strip(half + 1.0, half + 1.0)]
        lines = (_lane_lines(straight, 1, 1, half + 0.5, ext) + _lane_lines(crossing, 1, 1, half + 0.5, ext))
        # painted lines stop at the junction box
        box_centre = straight.at(approach + radius)[:2]
        for line in lines:
            keep = np.linalg.norm(line.points - box_centre, axis=1) > radius + LANE_WIDTH_M
            line.points = line.points[keep]
        lines = [ln for ln in lines if len(ln.points) > 1]
        roads = [(straight, ext, half + 0.5), (crossing, ext, half + 0.5)]
        right_extent = half + 0.5
        lanes = _road_lanes(straight, "main", 1, 1) + _road_lanes(crossing, "cross", 1, 1)
        turn = route.strip(half, half)
        lanes.append(MapLane("turn", "lane_connector", np.asarray(turn.exterior.coords)[:-1], True))
        # the junction area: the disc the painted lines stop at, and a margin around the turn itself
        theta = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        disc = Polygon(box_centre + (radius + LANE_WIDTH_M) * np.stack([np.cos(theta), np.sin(theta)], -1))
        near = route.at(np.linspace(approach - 10.0, approach + radius * np.pi / 2 + 10.0, 80))
        junction_area = unary_union([disc, LineString(near[:, :2]).buffer(half + 2.0)])
        intersections.append(np.asarray(junction_area.convex_hull.exterior.coords)[:-1])

    s0 = 20.0
    agents: list[AgentTrack] = []
    yield_to: set[str] = set()
    t = np.arange(NUM_TICKS) * TICK_DT_S
    n_id = 0

    def new_id():
        nonlocal n_id
        n_id += 1
        return f"{index:04d}-{n_id:02d}"

    def add_vehicle(route_, s_of_t, lat, reverse=False, category="vehicle.car"):
        info = _vehicle(rng, new_id(), category)
        agents.append(AgentTrack(poses=_along(route_, s_of_t, lat, reverse), **info))
        return agents[-1]

    if scenario in ("straight", "curve") and rng.random() < 0.8:
        v_lead = v_desired * float(rng.uniform(0.6, 0.95))
        add_vehicle(base, s0 + float(rng.uniform(15, 30)) + v_lead * t, 0.0)
    if scenario == "lane_change":
        v_slow = v_desired * float(rng.uniform(0.3, 0.5))
        add_vehicle(base, s0 + float(rng.uniform(18, 28)) + v_slow * t, 0.0,
                    category="vehicle.truck" if rng.random() < 0.5 else "vehicle.car")
    if scenario == "stop":
        s_stop = s0 + float(rng.uniform(25, 45))
        add_vehicle(base, np.full(NUM_TICKS, s_stop), 0.0)
    if scenario in ("oncoming", "lane_change", "straight", "curve") or rng.random() < 0.3:
        if junction is None:
            lat_on = half + (own_lanes - 1) * LANE_WIDTH_M + half
            for _ in range(int(rng.integers(1, 4)) if scenario == "oncoming" else int(rng.integers(0, 2))):
                v_on = float(rng.uniform(6, 13))
                add_vehicle(base, s0 + float(rng.uniform(30, 140)) - v_on * t, lat_on, reverse=True)
    if scenario == "pedestrian_crossing":
        s_cross = s0 + float(rng.uniform(25, 40))
        walk = float(rng.uniform(1.1, 1.6))
        lat_start = -(right_extent + 1.0)
        # start so that the pedestrian reaches the ego lane when the ego is still 10-20 m short of it
        t_reach = max(0.5, (s_cross - s0 - float(rng.uniform(10, 20))) / v_desired)
        t_start = t_reach - (abs(lat_start) - half) / walk
        lat_t = lat_start + walk * np.clip(t - t_start, 0, None)
        lat_t = np.minimum(lat_t, left_extent + 1.0)
        poses = base.at(np.full(NUM_TICKS, s_cross))
        n = np.stack([-np.sin(poses[:, 2]), np.cos(poses[:, 2])], -1)
        poses[:, :2] += n * lat_t[:, None]
        poses[:, 2] += np.pi / 2
        length, width, height = PEDESTRIAN_SIZE
        tid = new_id()
        agents.append(AgentTrack(tid, "human.pedestrian.adult", length, width, height, poses, (60, 60, 160)))
        yield_to.add(tid)
    # parked cars on the right-hand parking strip (not in junction scenes, whose strip is narrow)
    if junction is None:
        for _ in range(int(rng.integers(0, 4))):
            s_p = s0 + float(rng.uniform(-15, 120))
            add_vehicle(base, np.full(NUM_TICKS, s_p), -(half + 1.45))
    # sidewalk pedestrians and cones
    for road, left, right in roads[:1]:
        for _ in range(int(rng.integers(0, 4))):
            side = -1 if rng.random() < 0.6 else 1
            lat = side * ((right if side < 0 else left) + float(rng.uniform(1.0, 2.5)))
            speed = float(rng.uniform(0.8, 1.5)) * (1 if rng.random() < 0.5 else -1)
            s_p = s0 + float(rng.uniform(0, 90)) + speed * t
            poses = _along(road, s_p, lat, reverse=speed < 0)
            length, width, height = PEDESTRIAN_SIZE
            agents.append(AgentTrack(new_id(), "human.pedestrian.adult", length, width, height, poses,
                                     tuple(int(c) for c in rng.integers(40, 200, 3))))
        for _ in range(int(rng.integers(0, 3))):
            lat = -(right + 0.3)
            s_c = float(s0 + rng.uniform(5, 80))
            length, width, height = CONE_SIZE
            agents.append(AgentTrack(new_id(), "movable_object.trafficcone", length, width, height,
                                     _along(road, np.full(NUM_TICKS, s_c), lat), (255, 120, 0)))

    v_start = min(v_desired, float(rng.uniform(0.7, 1.0)) * v_desired)
    ego_poses, ego_speed = _simulate_ego(route, s0, v_start, v_desired, agents, yield_to)
    props = _props(rng, base, right_extent, left_extent)
    return Scene(name=f"syn-{seed}-{index:04d}", index=index, seed=seed, scenario=scenario, split=split_of(index),
                 route=route, ego_poses=ego_poses, ego_speed=ego_speed, agents=agents,
                 drivable_area=drivable_polygons(strips), lane_lines=lines, props=props,
                 start_timestamp_us=1_700_000_000_000_000 + index * 60_000_000, lanes=lanes,
                 intersections=intersections, speed_limit_mps=v_desired)
