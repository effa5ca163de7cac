"""``Bench2DriveLoader``: Bench2Drive clips (CARLA, 10 Hz) read from ``anno/*.json.gz`` and ``camera/rgb_front``.

Layout: ``root/<clip>/anno/00000.json.gz ...`` and ``root/<clip>/camera/rgb_front/00000.jpg ...`` (``root/v1/``
is looked into when it exists). Frames are ordered and addressed by the integer file stem, never by list
position, so a missing frame file is a gap, not a shift.

CARLA is left-handed (world x east, y south; vehicle x forward, y right; degrees; half extents). Everything
is mirrored into vatools' right-handed frames by flipping y (``M_rh = F M_lh F``, ``F = diag(1, -1, 1, 1)``).
The ego pose of a frame is the origin of the ego box's ``world2ego`` matrix (``bounding_boxes[0]``), not the
GNSS-derived ``x, y``, and not ``theta`` (a compass angle that CARLA sometimes reports as NaN); only if the
matrix is absent is ``theta`` used (yaw = pi/2 - theta), and a NaN there is an error naming the file.

Anchors are every ``anchor_stride``-th frame (5 = 2 Hz) with a full 1.5 s history; the history frames are
``f - 15, f - 10, f - 5, f`` and the future steps ``f + 5k`` (0.5 s), k = 1..8, valid while their files exist
(the clip's end stops it). Ego velocity: ``(speed, 0)``, or the displacement to the next frame over 0.1 s
when ``speed`` is None. Command: ``command_near`` (CARLA RoadOption: LEFT -> left, RIGHT -> right, lane changes
to their side, otherwise straight; route-based). Camera: each frame's ``sensors.CAM_FRONT`` ``intrinsic`` and
``cam2ego`` (Unreal camera axes converted to OpenCV's). Agents: ``vehicle`` and ``walker`` boxes (lights and
signs are skipped) with yaw from their ``world2vehicle`` matrix when present; token ``<clip>/<frame>``.
"""

from __future__ import annotations

import gzip
import json
import math
import os
import re
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from vatools.errors import DatasetError
from vatools.frames import global_to_ego_poses
from vatools.schema import AgentBoxes, Camera, Sample

from .base import ON_ERROR, LoadFailure, SampleIndex
from .common import choice, numbers

FLIP_Y = np.diag([1.0, -1.0, 1.0, 1.0])
CV_TO_UE = np.array([[0.0, 0, 1, 0], [1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
FPS = 10
STEP = 5                 # frames per 0.5 s step
HISTORY = 4
HORIZON = 8
ROAD_OPTION: dict[Any, str] = {1: "left", 2: "right", 3: "straight", 4: "straight", 5: "left", 6: "right",
                               -1: "straight"}
AGENT_CLASSES = {"vehicle": "vehicle.car", "walker": "human.pedestrian.adult"}
_STEM = re.compile(r"^(\d+)\.json\.gz$")


def _pose_from_matrix(ego2world_lh) -> np.ndarray:
    m = FLIP_Y @ np.asarray(ego2world_lh, float) @ FLIP_Y
    return np.array([m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])])


class Bench2DriveLoader(SampleIndex):
    """Samples of Bench2Drive clips.

    Args:
        root: the folder holding clip folders (or their ``v1/`` parent).
        clips: clip names to read (default: every folder with an ``anno/``).
        anchor_stride: frames between anchors (5 = every 0.5 s).
        on_error: ``"raise"`` or ``"skip"`` for missing or corrupt files.
        verify: ``"exists"`` or ``"none"`` for the camera files.
    """

    name = "bench2drive"

    def __init__(self, root, clips=None, anchor_stride: int = STEP, on_error: str = "raise", verify: str = "exists"):
        choice("on_error", on_error, ON_ERROR)
        root = Path(root)
        self.root = root / "v1" if (root / "v1").is_dir() else root
        self.on_error, self.verify, self.anchor_stride = on_error, verify, int(anchor_stride)
        available = sorted(p.name for p in self.root.iterdir() if (p / "anno").is_dir()) if self.root.is_dir() else []
        if clips is None:
            clips = available
        missing = [c for c in clips if c not in available]
        if missing:
            raise DatasetError(f"clip folder(s) not found: {missing[:3]}", path=str(self.root))
        if not clips:
            raise DatasetError("no Bench2Drive clip folders (with anno/)", path=str(self.root))
        self.clips = list(clips)

    @cached_property
    def _frames(self) -> dict[str, list[int]]:
        out = {}
        for clip in self.clips:
            stems = sorted(int(m.group(1)) for m in map(_STEM.match, os.listdir(self.root / clip / "anno")) if m)
            out[clip] = stems
        return out

    @cached_property
    def _index(self) -> dict[str, tuple[str, int]]:
        """Anchors with a full history and a next frame.

        An anchor that lacks one only because an annotation file inside the clip is missing is recorded in
        ``failures`` (the clip's first and last frames are not failures).
        """
        index = {}
        for clip, frames in self._frames.items():
            have = set(frames)
            for f in range(frames[0], frames[-1] + 1, self.anchor_stride):
                needed = [f - STEP * j for j in range(0, HISTORY)] + [f + STEP]
                if all(g in have for g in needed):
                    index[f"{clip}/{f:05d}"] = (clip, f)
                elif f - STEP * (HISTORY - 1) >= frames[0] and f + STEP <= frames[-1]:
                    gone = next(g for g in needed if g not in have)   # the anchor's own file, or one it needs
                    self.failures.append(LoadFailure(f"{clip}/{f:05d}", str(self._anno_path(clip, gone)),
                                                     "annotation file missing inside the clip"))
        return index

    def _all_tokens(self) -> list[str]:
        return list(self._index)

    def _anno_path(self, clip: str, frame: int) -> Path:
        return self.root / clip / "anno" / f"{frame:05d}.json.gz"

    #: annotation files kept decoded per loader (a window reads each frame's file several times)
    ANNO_CACHE = 256

    def _anno(self, clip: str, frame: int) -> dict:
        cache = self.__dict__.setdefault("_anno_cache", {})
        if (clip, frame) in cache:
            return cache[clip, frame]
        path = self._anno_path(clip, frame)
        try:
            anno = json.loads(gzip.decompress(path.read_bytes()))
        except (OSError, EOFError, json.JSONDecodeError) as exc:
            raise DatasetError(f"cannot read the annotation ({exc})", path=str(path),
                               token=f"{clip}/{frame:05d}") from None
        if len(cache) >= self.ANNO_CACHE:
            cache.pop(next(iter(cache)))
        cache[clip, frame] = anno
        return anno

    def _ego_pose(self, clip: str, frame: int, token: str) -> np.ndarray:
        anno = self._anno(clip, frame)
        path = str(self._anno_path(clip, frame))
        boxes = anno.get("bounding_boxes") or []
        ego = boxes[0] if boxes and boxes[0].get("class") == "ego_vehicle" else None
        if ego is not None and ego.get("world2ego") is not None:
            return _pose_from_matrix(np.linalg.inv(np.asarray(ego["world2ego"], float)))
        theta = anno.get("theta")
        if theta is None or not math.isfinite(theta):
            raise DatasetError("no ego world2ego matrix and theta is NaN/None", path=path, token=token, field="theta")
        return np.array([anno["x"], -anno["y"], math.pi / 2 - theta])

    def _load(self, token: str) -> Sample:
        clip, f = self._index[token]
        have = set(self._frames[clip])
        ego = self._ego_pose(clip, f, token)
        fut = [f + STEP * k for k in range(1, HORIZON + 1)]
        valid = np.array([g in have for g in fut])
        traj = np.zeros((HORIZON, 3))
        for k, g in enumerate(fut):
            if valid[k]:
                traj[k] = global_to_ego_poses(self._ego_pose(clip, g, token), ego)
            elif k:
                traj[k] = traj[k - 1]
        hist = [f - STEP * j for j in range(HISTORY - 1, -1, -1)]
        history_poses = np.stack([global_to_ego_poses(self._ego_pose(clip, h, token), ego) for h in hist])
        anno = self._anno(clip, f)
        speed = anno.get("speed")
        if speed is None or not math.isfinite(speed):
            nxt = f + 1 if f + 1 in have else None
            speed = (float(np.hypot(*global_to_ego_poses(self._ego_pose(clip, nxt, token), ego)[:2])) * FPS
                     if nxt is not None else 0.0)
        frames = []
        for g in hist + [g for g, ok in zip(fut, valid, strict=True) if ok]:
            p = str(self.root / clip / "camera" / "rgb_front" / f"{g:05d}.jpg")
            if self.verify == "exists" and not os.path.isfile(p):
                raise DatasetError("frame file not found", path=p, token=token, field="frames")
            frames.append(p)
        return Sample(
            token=token, dataset=self.name, scene=clip, timestamp_us=int(f * 1_000_000 // FPS), trajectory=traj,
            trajectory_valid=valid, trajectory_dt_s=STEP / FPS, ego_velocity=np.array([float(speed), 0.0]),
            history_frames=tuple(frames[:HISTORY]), future_frames=tuple(frames[HISTORY:]), frame_dt_s=STEP / FPS,
            history_timestamps_us=np.array([h * 1_000_000 // FPS for h in hist], np.int64),
            history_poses=history_poses, command=ROAD_OPTION.get(anno.get("command_near"), "straight"),
            agents=self._agents(clip, [f] + fut, np.concatenate([[True], valid]), ego, token),
            camera=self._camera(anno, clip, f, token),
            meta={"clip": clip, "frame": f, "pose_source": "ego world2ego matrix"})

    def _camera(self, anno, clip, frame, token) -> Camera:
        cam = (anno.get("sensors") or {}).get("CAM_FRONT")
        if cam is None:
            raise DatasetError("no sensors.CAM_FRONT", path=str(self._anno_path(clip, frame)), token=token,
                               field="sensors")
        cam2ego = FLIP_Y @ np.asarray(cam["cam2ego"], float) @ CV_TO_UE
        return Camera(K=np.asarray(cam["intrinsic"], float), cam_to_ego=cam2ego, width=int(cam["image_size_x"]),
                      height=int(cam["image_size_y"]), name="CAM_FRONT")

    def _agents(self, clip, frames, valid, ego, token) -> AgentBoxes | None:
        per = []
        for g, ok in zip(frames, valid, strict=True):
            rows = []
            if ok:
                for b in self._anno(clip, g).get("bounding_boxes", [])[1:]:
                    if b.get("class") not in AGENT_CLASSES:
                        continue
                    where = dict(token=token, path=self._anno_path(clip, g), table="bounding_box")
                    center = numbers(b, "center", 3, **where)
                    extent = numbers(b, "extent", 3, **where)
                    cx, cy = center[0], -center[1]
                    if b.get("world2vehicle") is not None:
                        yaw = _pose_from_matrix(np.linalg.inv(np.asarray(b["world2vehicle"], float)))[2]
                    else:
                        yaw = -math.radians(b["rotation"][-1])
                    if not (extent[0] > 0 and extent[1] > 0):
                        raise DatasetError(f"box {b.get('id')!r} has a non-positive extent {extent.tolist()}",
                                           path=str(self._anno_path(clip, g)), token=token, field="extent")
                    rows.append((str(b["id"]), b["class"], cx, cy, yaw, 2 * extent[0], 2 * extent[1]))
            per.append(rows)
        ids = sorted({r[0] for rows in per for r in rows})
        if not ids:
            return None
        col = {t: j for j, t in enumerate(ids)}
        steps = HORIZON + 1
        centers, size = np.zeros((steps, len(ids), 2)), np.ones((steps, len(ids), 2))
        yaw, ok = np.zeros((steps, len(ids))), np.zeros((steps, len(ids)), bool)
        category = ["unknown"] * len(ids)
        for k, rows in enumerate(per):
            for tid, cls, cx, cy, byaw, length, width in rows:
                j = col[tid]
                rel = global_to_ego_poses(np.array([cx, cy, byaw]), ego)
                centers[k, j], yaw[k, j], size[k, j], ok[k, j] = rel[:2], rel[2], (length, width), True
                category[j] = AGENT_CLASSES[cls]
        return AgentBoxes(centers=centers, size=size, yaw=yaw, valid=ok, category=np.array(category, dtype=object),
                          track_id=np.array(ids, dtype=object), token=token)
