"""Turn a simulated :class:`~vatools.synthetic.world.Scene` into ego-frame :class:`~vatools.schema.Sample`s.

Anchors are keyframes (2 Hz) ``k = HISTORY_FRAMES - 1 .. LAST_ANCHOR``: each has ``HISTORY_FRAMES`` = 4
history keyframes (oldest first, the last is the anchor), T = 8 future steps at 0.5 s, and agent boxes at
the anchor and every future step. The last anchors of a scene run past its end: their missing steps have
``trajectory_valid = False`` (and repeat the last valid pose), as real datasets do at scene ends.

Sample token: ``<scene name>-k<keyframe, 2 digits>``. Command: route-based (the route's heading change over
the next ``COMMAND_LOOKAHEAD_M`` metres; beyond ±``COMMAND_TURN_RAD`` it is left/right), never derived
from the GT trajectory.
"""

from __future__ import annotations

import numpy as np
from shapely.geometry import Polygon, box

from ..errors import ConfigError
from ..frames import global_to_ego_points, global_to_ego_poses, wrap_angle
from ..schema import AgentBoxes, Camera, Sample
from .world import TICK_DT_S, TICKS_PER_KEYFRAME, Scene

DATASET_NAME = "synthetic"
HISTORY_FRAMES = 4
FUTURE_STEPS = 8
STEP_DT_S = TICKS_PER_KEYFRAME * TICK_DT_S
#: Keyframes used as anchors: full history; the last two have 7 and 6 valid future steps.
FIRST_ANCHOR, LAST_ANCHOR = HISTORY_FRAMES - 1, 14
AGENT_RANGE_M = 60.0
COMMAND_LOOKAHEAD_M = 20.0
COMMAND_TURN_RAD = 0.5
#: Drivable-area polygons are clipped to this ego-frame window (x_min, y_min, x_max, y_max).
DRIVABLE_WINDOW_M = (-40.0, -60.0, 100.0, 60.0)

# Default front camera: 448 x 256, ~70° horizontal field of view, 1.5 m above the ground, 1.6 m ahead of
# the rear axle, pitched 3° down. OpenCV axes (x right, y down, z forward).
DEFAULT_IMAGE_SIZE = (448, 256)
DEFAULT_MOUNT = dict(x_m=1.6, z_m=1.5, pitch_down_rad=0.05)


def default_camera(width: int = DEFAULT_IMAGE_SIZE[0], height: int = DEFAULT_IMAGE_SIZE[1], *,
                   hfov_deg: float = 70.0, x_m: float = DEFAULT_MOUNT["x_m"], z_m: float = DEFAULT_MOUNT["z_m"],
                   pitch_down_rad: float = DEFAULT_MOUNT["pitch_down_rad"]) -> Camera:
    """The synthetic front camera: square pixels, principal point at the image centre."""
    f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    # camera axes in the ego frame with no pitch: x_cam = -y_ego, y_cam = -z_ego, z_cam = x_ego
    level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    c, s = np.cos(pitch_down_rad), np.sin(pitch_down_rad)
    pitch = np.array([[1, 0, 0], [0, c, s], [0, -s, c]])  # about x_cam: the optical axis tilts down
    T = np.eye(4)
    T[:3, :3] = level @ pitch
    T[:3, 3] = (x_m, 0.0, z_m)
    return Camera(K=K, cam_to_ego=T, width=width, height=height)


def route_command(scene: Scene, tick: int) -> str:
    """Route-based high-level command at ``tick``."""
    s, _, _ = scene.route.project(scene.ego_poses[tick, :2])
    h0, h1 = scene.route.at(np.array([s, s + COMMAND_LOOKAHEAD_M]))[:, 2]
    turn = float(wrap_angle(h1 - h0))
    return "left" if turn > COMMAND_TURN_RAD else ("right" if turn < -COMMAND_TURN_RAD else "straight")


def _agent_boxes(scene: Scene, ticks: np.ndarray, exists: np.ndarray, ego_pose, token: str) -> AgentBoxes | None:
    if not scene.agents:
        return None
    steps = len(ticks)
    safe = np.where(exists, ticks, ticks[0])
    poses = np.stack([a.poses[safe] for a in scene.agents], 1)            # (T+1, A, 3)
    rel = global_to_ego_poses(poses, ego_pose)
    within = np.hypot(rel[..., 0], rel[..., 1]) <= AGENT_RANGE_M
    valid = within & exists[:, None]
    keep = valid.any(0)
    if not keep.any():
        return None
    size = np.array([[a.length, a.width] for a in scene.agents])
    return AgentBoxes(
        centers=rel[:, keep, :2], size=np.broadcast_to(size[keep], (steps, int(keep.sum()), 2)),
        yaw=rel[:, keep, 2], valid=valid[:, keep],
        category=np.array([a.category for a, k in zip(scene.agents, keep, strict=True) if k], dtype=object),
        track_id=np.array([a.track_id for a, k in zip(scene.agents, keep, strict=True) if k], dtype=object),
        token=token)


def _drivable(scene: Scene, ego_pose) -> list[np.ndarray]:
    window = box(*DRIVABLE_WINDOW_M)
    out = []
    for ring in scene.drivable_area:
        local = Polygon(global_to_ego_points(ring, ego_pose)).buffer(0).intersection(window)
        for part in getattr(local, "geoms", [local]):
            if isinstance(part, Polygon) and not part.is_empty and part.area > 1e-6:
                out.append(np.asarray(part.exterior.coords)[:-1])
    return out


def scene_samples(scene: Scene, *, camera: Camera | None = None, frame_refs=None,
                  frame_stride_ticks: int = TICKS_PER_KEYFRAME) -> list[Sample]:
    """Every anchor sample of ``scene``.

    Args:
        scene: a simulated scene (:func:`~vatools.synthetic.world.make_scene`).
        camera: the camera stored in each sample (default :func:`default_camera`).
        frame_refs: optional mapping (or sequence) from simulation tick to a frame reference (path or array).
        frame_stride_ticks: ticks between frames: 5 for 2 Hz frames (the benchmark), 1 for 10 Hz video. The
            sample gets ``HISTORY_FRAMES`` history frames and the future frames covering the 4 s horizon
            (8 at 2 Hz, 40 at 10 Hz) at this spacing, ``frame_dt_s = stride * 0.1 s``.
    """
    camera = camera or default_camera()
    stride = int(frame_stride_ticks)
    if TICKS_PER_KEYFRAME % stride:
        raise ConfigError(f"frame_stride_ticks must divide {TICKS_PER_KEYFRAME}, got {stride}")
    n_future_frames = FUTURE_STEPS * TICKS_PER_KEYFRAME // stride
    last_tick = len(scene.ego_poses) - 1
    out = []
    for k in range(FIRST_ANCHOR, min(LAST_ANCHOR, scene.num_keyframes - 2) + 1):
        tick = k * TICKS_PER_KEYFRAME
        token = f"{scene.name}-k{k:02d}"
        ego = scene.ego_poses[tick]
        fut_ticks = tick + TICKS_PER_KEYFRAME * np.arange(1, FUTURE_STEPS + 1)
        valid = fut_ticks <= last_tick
        last_valid = fut_ticks[valid][-1]
        traj = global_to_ego_poses(scene.ego_poses[np.where(valid, fut_ticks, last_valid)], ego)
        hist_ticks = tick - TICKS_PER_KEYFRAME * np.arange(HISTORY_FRAMES - 1, -1, -1)
        history = global_to_ego_poses(scene.ego_poses[hist_ticks], ego)
        box_ticks = np.concatenate([[tick], fut_ticks])
        agents = _agent_boxes(scene, box_ticks, np.concatenate([[True], valid]), ego, token)
        hist_refs = fut_refs = ()
        if frame_refs is not None:
            hist_refs = tuple(frame_refs[tick - stride * j] for j in range(HISTORY_FRAMES - 1, -1, -1))
            fut_refs = tuple(frame_refs[tick + stride * j] for j in range(1, n_future_frames + 1)
                             if tick + stride * j <= last_tick)
        out.append(Sample(
            token=token, dataset=DATASET_NAME, scene=scene.name, timestamp_us=scene.tick_timestamp_us(tick),
            trajectory=traj, trajectory_valid=valid, trajectory_dt_s=STEP_DT_S,
            ego_velocity=np.array([scene.ego_speed[tick], 0.0]),
            history_frames=hist_refs, future_frames=fut_refs, frame_dt_s=stride * TICK_DT_S, history_poses=history,
            command=route_command(scene, tick), agents=agents, drivable_area=_drivable(scene, ego), camera=camera,
            meta={"scenario": scene.scenario, "split": scene.split}))
    return out
