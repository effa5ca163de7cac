"""The data model every loader produces and every model consumes.

Conventions:
- Units are metres, seconds and radians; raw timestamps are integer microseconds.
- Everything geometric is in the **ego frame of the anchor (current) time**: x forward, y left, z up, yaw
  counter-clockwise from +x, wrapped to (-pi, pi]. The origin is the dataset's ego reference point (the
  rear-axle centre for nuScenes, NAVSIM and the synthetic world).
- A trajectory is ``(T, 3)`` = (x, y, yaw) at ``dt_s * k`` for k = 1..T; the current pose is not a row.
  ``valid (T,)`` marks steps that exist (False past the end of a scene). Invalid rows hold finite filler
  (loaders repeat the last valid pose) and must never be scored.
- Agent boxes: index 0 of the time axis is now, 1..T the future steps. ``centers (T+1, M, 2)``,
  ``size (T+1, M, 2)`` = (length, width), ``yaw (T+1, M)``, ``valid (T+1, M)``, ``category (M,)`` with
  nuScenes-style names, ``track_id (M,)``. Values at invalid entries are ignored and may be NaN.
- Camera: OpenCV pinhole (x right, y down, z forward), ``K (3, 3)``, ``cam_to_ego (4, 4)``, image size.
- Frame references are paths (str / os.PathLike) or ``uint8`` arrays ``(H, W, 3)`` RGB or ``(H, W)`` grey;
  pixels are loaded lazily by :func:`load_frame`.

Objects are validated on construction; errors are :class:`vatools.errors.SchemaError` naming the token and
the field. A :class:`Sample` splits into what a model may see (:meth:`Sample.model_input`,
:class:`ModelInput`) and what it is scored against (:meth:`Sample.targets`, :class:`Targets`). (One module of
~530 lines on purpose: the data model's classes validate each other, and every loader, model and plugin
imports them from this one place.)
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import MediaError, MissingFileError, SchemaError
from .frames import wrap_angle

#: The command vocabulary of :attr:`Sample.command` (route-level, as NAVSIM's one-hot left/forward/right).
COMMANDS = ("left", "straight", "right")
#: The inference modes of a world-action model.
MODES = ("trajectory", "video", "joint")

FrameRef = Any  # str | os.PathLike | np.ndarray


def _array(value, *, token, name, shape, dtype=np.float64, finite=True, where=None):
    """Convert ``value`` to an array of ``dtype`` and check its shape (None = any size on that axis)."""
    try:
        arr = np.array(value, dtype=dtype, copy=True)
    except (TypeError, ValueError) as exc:
        raise SchemaError(f"cannot convert to {np.dtype(dtype).name}: {exc}", token=token, field=name) from None
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise SchemaError(f"shape {arr.shape}, expected {want}", token=token, field=name)
    if finite and arr.dtype.kind == "f":
        bad = ~np.isfinite(arr)
        if where is not None:
            bad &= where
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise SchemaError(f"non-finite value {arr[idx]} at index {idx}", token=token, field=name)
    arr.setflags(write=False)
    return arr


def _bool_array(value, *, token, name, shape):
    arr = np.asarray(value)
    if arr.dtype != np.bool_:
        if arr.dtype.kind in "iu" and np.isin(arr, (0, 1)).all():
            arr = arr.astype(bool)
        else:
            raise SchemaError(f"expected a boolean mask, got dtype {arr.dtype}", token=token, field=name)
    return _array(arr, token=token, name=name, shape=shape, dtype=bool)


def _positive(value, *, token, name):
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise SchemaError(f"expected a number, got {value!r}", token=token, field=name) from None
    if not np.isfinite(value) or value <= 0:
        raise SchemaError(f"must be a positive finite number, got {value}", token=token, field=name)
    return value


@dataclass(frozen=True, eq=False)
class Camera:
    """An OpenCV pinhole camera: ``K (3, 3)``, ``cam_to_ego (4, 4)``, image ``width`` x ``height`` pixels."""

    K: np.ndarray
    cam_to_ego: np.ndarray
    width: int
    height: int
    name: str = "CAM_FRONT"

    def __post_init__(self):
        K = _array(self.K, token=None, name="camera.K", shape=(3, 3))
        T = _array(self.cam_to_ego, token=None, name="camera.cam_to_ego", shape=(4, 4))
        if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1.0) > 1e-9 or np.any(K[2, :2] != 0) or K[1, 0] != 0:
            raise SchemaError(f"not a pinhole intrinsic matrix: {K.tolist()}", field="camera.K")
        if not np.allclose(T[3], (0, 0, 0, 1)):
            raise SchemaError(f"last row must be (0, 0, 0, 1), got {T[3].tolist()}", field="camera.cam_to_ego")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise SchemaError("rotation block is not a proper rotation", field="camera.cam_to_ego")
        for name in ("width", "height"):
            v = getattr(self, name)
            if int(v) != v or v <= 0:
                raise SchemaError(f"must be a positive integer, got {v!r}", field=f"camera.{name}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "cam_to_ego", T)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    def __eq__(self, other):
        return (isinstance(other, Camera) and self.name == other.name and self.width == other.width
                and self.height == other.height and np.array_equal(self.K, other.K)
                and np.array_equal(self.cam_to_ego, other.cam_to_ego))

    def ego_to_pixels(self, points_ego: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project ``(..., 3)`` ego-frame points; returns ``(uv (..., 2), depth (...))`` (depth along +z cam)."""
        pts = np.asarray(points_ego, dtype=np.float64)
        ego_to_cam = np.linalg.inv(self.cam_to_ego)
        cam = pts @ ego_to_cam[:3, :3].T + ego_to_cam[:3, 3]
        depth = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (cam @ self.K.T)[..., :2] / depth[..., None]
        return uv, depth


@dataclass(frozen=True, eq=False)
class AgentBoxes:
    """Other agents' boxes now (index 0) and at every future step, in the anchor's ego frame."""

    centers: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    valid: np.ndarray
    category: np.ndarray
    track_id: np.ndarray
    token: str | None = field(default=None, compare=False)

    def __post_init__(self):
        tok = self.token
        valid = np.asarray(self.valid)
        if valid.ndim != 2:
            raise SchemaError(f"shape {valid.shape}, expected (T+1, M)", token=tok, field="agents.valid")
        steps, m = valid.shape
        valid = _bool_array(valid, token=tok, name="agents.valid", shape=(steps, m))
        centers = _array(self.centers, token=tok, name="agents.centers", shape=(steps, m, 2),
                         where=valid[..., None])
        size = _array(self.size, token=tok, name="agents.size", shape=(steps, m, 2), where=valid[..., None])
        if np.any((size <= 0) & valid[..., None]):
            raise SchemaError("box length and width must be positive", token=tok, field="agents.size")
        yaw = _array(self.yaw, token=tok, name="agents.yaw", shape=(steps, m), where=valid)
        yaw = np.where(valid, wrap_angle(np.where(valid, yaw, 0.0)), yaw)
        yaw.setflags(write=False)
        category = np.asarray(self.category, dtype=object)
        track_id = np.asarray(self.track_id, dtype=object)
        for name, arr in (("agents.category", category), ("agents.track_id", track_id)):
            if arr.shape != (m,):
                raise SchemaError(f"shape {arr.shape}, expected ({m},)", token=tok, field=name)
            if not all(isinstance(v, str) and v for v in arr):
                raise SchemaError("every entry must be a non-empty string", token=tok, field=name)
        if len(set(track_id.tolist())) != m:
            raise SchemaError("track ids must be unique", token=tok, field="agents.track_id")
        for name, value in (("centers", centers), ("size", size), ("yaw", yaw), ("valid", valid),
                            ("category", category), ("track_id", track_id)):
            object.__setattr__(self, name, value)

    @property
    def num_steps(self) -> int:
        """T + 1 (now and every future step)."""
        return self.valid.shape[0]

    def __len__(self) -> int:
        return self.valid.shape[1]

    def __eq__(self, other):
        if not isinstance(other, AgentBoxes) or self.valid.shape != other.valid.shape:
            return False
        v = self.valid
        return (np.array_equal(v, other.valid)
                and np.array_equal(self.centers[v], other.centers[v])
                and np.array_equal(self.size[v], other.size[v])
                and np.array_equal(self.yaw[v], other.yaw[v])
                and list(self.category) == list(other.category)
                and list(self.track_id) == list(other.track_id))


def _frame_refs(refs, *, token, name) -> tuple:
    if refs is None:
        return ()
    out = []
    for i, ref in enumerate(refs):
        if isinstance(ref, np.ndarray):
            if ref.dtype != np.uint8 or not (ref.ndim == 2 or (ref.ndim == 3 and ref.shape[2] == 3)):
                raise SchemaError(f"frame {i}: expected uint8 (H, W, 3) or (H, W), got {ref.dtype} {ref.shape}",
                                  token=token, field=name)
        elif not isinstance(ref, (str, os.PathLike)):
            raise SchemaError(f"frame {i}: expected a path or a uint8 array, got {type(ref).__name__}",
                              token=token, field=name)
        out.append(ref)
    return tuple(out)


@dataclass(frozen=True, eq=False)
class Sample:
    """One anchor time of one scene: the model's inputs and the ground truth it is scored against."""

    token: str
    dataset: str
    scene: str
    timestamp_us: int
    trajectory: np.ndarray
    trajectory_valid: np.ndarray
    trajectory_dt_s: float = 0.5
    ego_velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))
    history_frames: tuple = ()
    history_valid: np.ndarray | None = None
    future_frames: tuple = ()
    frame_dt_s: float = 0.5
    history_poses: np.ndarray | None = None
    command: str | None = None
    instruction: str | None = None
    agents: AgentBoxes | None = None
    drivable_area: list | None = None
    camera: Camera | None = None
    meta: dict = field(default_factory=dict)
    history_timestamps_us: np.ndarray | None = None
    ego_acceleration: np.ndarray | None = None
    command_privileged: bool = False
    trajectory_timestamps_us: np.ndarray | None = None

    def __post_init__(self):
        if not isinstance(self.token, str) or not self.token:
            raise SchemaError(f"token must be a non-empty string, got {self.token!r}", field="token")
        tok = self.token
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen dataclass)
        for name in ("dataset", "scene"):
            if not isinstance(getattr(self, name), str):
                raise SchemaError("must be a string", token=tok, field=name)
        if isinstance(self.timestamp_us, bool) or int(self.timestamp_us) != self.timestamp_us:
            raise SchemaError(f"must be integer microseconds, got {self.timestamp_us!r}", token=tok,
                              field="timestamp_us")
        set_("timestamp_us", int(self.timestamp_us))
        traj = _array(self.trajectory, token=tok, name="trajectory", shape=(None, 3))
        if traj.shape[0] == 0:
            raise SchemaError("needs at least one future step", token=tok, field="trajectory")
        traj = traj.copy()
        traj[:, 2] = wrap_angle(traj[:, 2])
        traj.setflags(write=False)
        set_("trajectory", traj)
        set_("trajectory_valid", _bool_array(self.trajectory_valid, token=tok, name="trajectory_valid",
                                             shape=(traj.shape[0],)))
        set_("trajectory_dt_s", _positive(self.trajectory_dt_s, token=tok, name="trajectory_dt_s"))
        set_("frame_dt_s", _positive(self.frame_dt_s, token=tok, name="frame_dt_s"))
        set_("ego_velocity", _array(self.ego_velocity, token=tok, name="ego_velocity", shape=(2,)))
        set_("history_frames", _frame_refs(self.history_frames, token=tok, name="history_frames"))
        set_("future_frames", _frame_refs(self.future_frames, token=tok, name="future_frames"))
        n_hist = len(self.history_frames)
        if self.history_valid is None:
            set_("history_valid", np.ones(n_hist, dtype=bool))
        else:
            set_("history_valid", _bool_array(self.history_valid, token=tok, name="history_valid",
                                              shape=(n_hist,)))
        if self.history_poses is not None:
            hp = _array(self.history_poses, token=tok, name="history_poses", shape=(None, 3)).copy()
            hp[:, 2] = wrap_angle(hp[:, 2])
            hp.setflags(write=False)
            set_("history_poses", hp)
        if self.command is not None and self.command not in COMMANDS:
            raise SchemaError(f"unknown command {self.command!r}; expected one of {COMMANDS} or None",
                              token=tok, field="command")
        if self.instruction is not None and not isinstance(self.instruction, str):
            raise SchemaError("must be a string or None", token=tok, field="instruction")
        if self.agents is not None:
            if not isinstance(self.agents, AgentBoxes):
                raise SchemaError("must be an AgentBoxes", token=tok, field="agents")
            if self.agents.num_steps != traj.shape[0] + 1:
                raise SchemaError(f"{self.agents.num_steps} time steps, expected T+1 = {traj.shape[0] + 1}",
                                  token=tok, field="agents")
        if self.drivable_area is not None:
            polys = [_array(p, token=tok, name=f"drivable_area[{i}]", shape=(None, 2))
                     for i, p in enumerate(self.drivable_area)]
            for i, p in enumerate(polys):
                if len(p) < 3:
                    raise SchemaError("a polygon needs at least 3 vertices", token=tok, field=f"drivable_area[{i}]")
            set_("drivable_area", polys)
        if self.camera is not None and not isinstance(self.camera, Camera):
            raise SchemaError("must be a Camera", token=tok, field="camera")
        if not isinstance(self.meta, dict):
            raise SchemaError("must be a dict", token=tok, field="meta")
        if self.history_timestamps_us is not None:
            ts = np.asarray(self.history_timestamps_us)
            if ts.shape != (n_hist,) or ts.dtype.kind not in "iu":
                raise SchemaError(f"expected {n_hist} integer microsecond timestamps, got {ts.dtype} {ts.shape}",
                                  token=tok, field="history_timestamps_us")
            ts = ts.astype(np.int64)
            ts.setflags(write=False)
            set_("history_timestamps_us", ts)
        if self.ego_acceleration is not None:
            set_("ego_acceleration", _array(self.ego_acceleration, token=tok, name="ego_acceleration", shape=(2,)))
        set_("command_privileged", bool(self.command_privileged))
        if self.trajectory_timestamps_us is not None:   # real times of the GT steps (None: the nominal grid)
            ts = np.asarray(self.trajectory_timestamps_us)
            if ts.shape != (traj.shape[0],) or ts.dtype.kind not in "iu":
                raise SchemaError(f"expected {traj.shape[0]} integer microsecond timestamps, got {ts.dtype} "
                                  f"{ts.shape}", token=tok, field="trajectory_timestamps_us")
            ts = ts.astype(np.int64)
            ts.setflags(write=False)
            set_("trajectory_timestamps_us", ts)

    @property
    def horizon(self) -> int:
        """T, the number of future trajectory steps."""
        return self.trajectory.shape[0]

    def model_input(self) -> ModelInput:
        """What a model may see of this sample (:class:`ModelInput`): the past, the present, the task."""
        history_ts = self.history_timestamps_us
        if history_ts is None:   # nominal times on the frame grid, oldest first
            n = len(self.history_frames)
            history_ts = self.timestamp_us - np.round(1e6 * self.frame_dt_s * np.arange(n - 1, -1, -1)).astype(np.int64)
        return ModelInput(token=self.token, dataset=self.dataset, scene=self.scene, timestamp_us=self.timestamp_us,
                          history_frames=self.history_frames, history_valid=self.history_valid,
                          history_timestamps_us=history_ts, frame_dt_s=self.frame_dt_s, camera=self.camera,
                          ego_velocity=self.ego_velocity, ego_acceleration=self.ego_acceleration,
                          history_poses=self.history_poses, command=self.command,
                          command_privileged=self.command_privileged, instruction=self.instruction,
                          horizon=self.horizon, trajectory_dt_s=self.trajectory_dt_s)

    def targets(self) -> Targets:
        """What the sample is scored against (:class:`Targets`): the future, never shown to a model."""
        return Targets(token=self.token, trajectory=self.trajectory, trajectory_valid=self.trajectory_valid,
                       trajectory_dt_s=self.trajectory_dt_s, future_frames=self.future_frames, agents=self.agents,
                       drivable_area=self.drivable_area, meta=self.meta,
                       trajectory_timestamps_us=self.trajectory_timestamps_us)

    def trajectory_times_s(self) -> np.ndarray:
        """Seconds after the anchor of each GT step (the nominal ``dt * k`` without real timestamps).

        From real timestamps as the UNIVERSE release computes them: ``ts / 1e6 - t0 / 1e6``.
        """
        if self.trajectory_timestamps_us is None:
            return self.trajectory_dt_s * np.arange(1, self.horizon + 1)
        return self.trajectory_timestamps_us / 1e6 - self.timestamp_us / 1e6

    def __eq__(self, other):
        if not isinstance(other, Sample):
            return False
        return sample_differences(self, other) == []


#: the fields of a Sample that are answers, not inputs (what :class:`ModelInput` refuses to hand over)
TARGET_FIELDS = ("trajectory", "trajectory_valid", "future_frames", "agents", "drivable_area", "meta",
                 "trajectory_timestamps_us")


@dataclass(frozen=True, eq=False)
class ModelInput:
    """What a model may see of a sample: the past and the present, the camera and the task, never the future.

    The history frames (oldest first, the last is the current frame) with their validity and integer
    microsecond timestamps, the camera, the ego velocity and (where the dataset has it) acceleration in the
    current ego frame, the history poses, the route command (``command_privileged`` is True when the loader
    derived it from the GT future, as UniAD/VAD do), the instruction, and the task: ``horizon`` poses at
    ``trajectory_dt_s``. Reading a target (``trajectory``, ``future_frames``, ``agents``, ...) raises
    :class:`AttributeError`: a plugin that needs the ground truth declares ``privileged = True`` and gets the
    :class:`Sample`, and its runs are marked as such.
    """

    token: str
    dataset: str
    scene: str
    timestamp_us: int
    history_frames: tuple
    history_valid: np.ndarray
    history_timestamps_us: np.ndarray
    frame_dt_s: float
    camera: Camera | None
    ego_velocity: np.ndarray
    ego_acceleration: np.ndarray | None
    history_poses: np.ndarray | None
    command: str | None
    command_privileged: bool
    instruction: str | None
    horizon: int
    trajectory_dt_s: float

    def __getattr__(self, name: str):
        if name in TARGET_FIELDS:
            raise AttributeError(f"{name!r} is a target, not a model input: models see the past only (a plugin that "
                                 "needs the ground truth declares privileged = True and is marked as such)")
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


@dataclass(frozen=True, eq=False)
class Targets:
    """What a sample is scored against: the GT future trajectory, frames, agents and map (see :class:`Sample`)."""

    token: str
    trajectory: np.ndarray
    trajectory_valid: np.ndarray
    trajectory_dt_s: float
    future_frames: tuple
    agents: AgentBoxes | None
    drivable_area: list | None
    meta: dict
    trajectory_timestamps_us: np.ndarray | None = None


def _frames_equal(a: tuple, b: tuple) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and np.array_equal(x, y)):
                return False
        elif os.fspath(x) != os.fspath(y):
            return False
    return True


def sample_differences(a: Sample, b: Sample, *, atol: float = 0.0) -> list[str]:
    """Names of the fields in which two samples differ (an empty list when they are equal).

    Arrays compare with ``atol`` (0 = exact); frame references compare as paths or pixel arrays.
    """
    diffs = []

    def close(x, y):
        if x is None or y is None:
            return x is None and y is None
        x, y = np.asarray(x), np.asarray(y)
        if x.shape != y.shape:
            return False
        if x.dtype.kind in "fc" or y.dtype.kind in "fc":
            return bool(np.allclose(x, y, atol=atol, rtol=0.0, equal_nan=True)) if atol else \
                bool(np.array_equal(x, y, equal_nan=True))
        return bool(np.array_equal(x, y))

    for name in ("token", "dataset", "scene", "timestamp_us", "trajectory_dt_s", "frame_dt_s", "command",
                 "instruction", "camera", "meta"):
        if getattr(a, name) != getattr(b, name):
            diffs.append(name)
    for name in ("trajectory", "trajectory_valid", "ego_velocity", "history_valid", "history_poses",
                 "trajectory_timestamps_us"):
        if not close(getattr(a, name), getattr(b, name)):
            diffs.append(name)
    for name in ("history_frames", "future_frames"):
        if not _frames_equal(getattr(a, name), getattr(b, name)):
            diffs.append(name)
    if (a.agents is None) != (b.agents is None):
        diffs.append("agents")
    elif a.agents is not None:
        ga, gb = a.agents, b.agents
        v = ga.valid
        if (ga.valid.shape != gb.valid.shape or not np.array_equal(v, gb.valid)
                or not close(ga.centers[v], gb.centers[v]) or not close(ga.size[v], gb.size[v])
                or not close(ga.yaw[v], gb.yaw[v]) or list(ga.category) != list(gb.category)
                or list(ga.track_id) != list(gb.track_id)):
            diffs.append("agents")
    if (a.drivable_area is None) != (b.drivable_area is None):
        diffs.append("drivable_area")
    elif a.drivable_area is not None:
        if len(a.drivable_area) != len(b.drivable_area) or not all(
                close(p, q) for p, q in zip(a.drivable_area, b.drivable_area, strict=True)):
            diffs.append("drivable_area")
    return diffs


@dataclass(frozen=True, eq=False)
class Prediction:
    """What a model returns for one token: a future trajectory and/or a future video.

    ``trajectory`` is ``(T, 3)`` poses (x, y, yaw) or ``(T, 2)`` points (x, y; headings are then derived where
    a convention needs them) in the anchor's ego frame, at ``dt_s * k``, k = 1..T.
    """

    token: str
    trajectory: np.ndarray | None
    dt_s: float = 0.5
    video: Any = None  # uint8 (T, H, W, 3) array, a sequence of frame references, or a video file / folder
    mode: str | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.token, str) or not self.token:
            raise SchemaError(f"token must be a non-empty string, got {self.token!r}", field="token")
        tok = self.token
        if self.trajectory is None and self.video is None:
            raise SchemaError("a prediction needs a trajectory, a video or both", token=tok, field="trajectory")
        if self.trajectory is not None:
            traj = _array(self.trajectory, token=tok, name="trajectory", shape=(None, None))
            if traj.shape[0] == 0 or traj.shape[1] not in (2, 3):
                raise SchemaError(f"shape {traj.shape}: expected (T >= 1, 3) poses or (T, 2) points", token=tok,
                                  field="trajectory")
            object.__setattr__(self, "trajectory", traj)
        object.__setattr__(self, "dt_s", _positive(self.dt_s, token=tok, name="dt_s"))
        if isinstance(self.video, np.ndarray):
            v = self.video
            if v.dtype != np.uint8 or v.ndim != 4 or v.shape[3] != 3:
                raise SchemaError(f"expected uint8 (T, H, W, 3), got {v.dtype} {v.shape}", token=tok, field="video")
        elif isinstance(self.video, (list, tuple)):
            object.__setattr__(self, "video", _frame_refs(self.video, token=tok, name="video"))
        elif self.video is not None and not isinstance(self.video, (str, os.PathLike)):
            raise SchemaError(f"expected an array, frame references or a path, got {type(self.video).__name__}",
                              token=tok, field="video")
        if self.mode is not None and self.mode not in MODES:
            raise SchemaError(f"unknown mode {self.mode!r}; expected one of {MODES}", token=tok, field="mode")
        if not isinstance(self.meta, dict):
            raise SchemaError("must be a dict", token=tok, field="meta")


def load_frame(ref: FrameRef, *, grey: bool = False) -> np.ndarray:
    """Pixels of a frame reference: ``uint8 (H, W, 3)`` RGB, or ``(H, W)`` with ``grey=True``.

    Raises:
        MissingFileError: the file does not exist (a FileNotFoundError).
        MediaError: the file exists but cannot be decoded (a ValueError).
    """
    if isinstance(ref, np.ndarray):
        img = ref
    else:
        import cv2  # deferred: importing the schema must stay cheap

        path = os.fspath(ref)
        if not os.path.exists(path):
            raise MissingFileError("frame file not found", path=path)
        img = cv2.imread(path, cv2.IMREAD_COLOR)
        if img is None:
            raise MediaError("cannot decode image", path=path)
        img = img[..., ::-1]
    if grey and img.ndim == 3:
        img = (img.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)).round().astype(np.uint8)
    elif not grey and img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.ascontiguousarray(img)


def stack_trajectories(samples: Sequence[Sample], horizon: int | None = None):
    """``(N, T, 3)`` GT trajectories and ``(N, T)`` validity of ``samples`` (first ``horizon`` steps)."""
    T = horizon or min(s.horizon for s in samples)
    traj = np.stack([s.trajectory[:T] for s in samples])
    valid = np.stack([s.trajectory_valid[:T] for s in samples])
    return traj, valid
