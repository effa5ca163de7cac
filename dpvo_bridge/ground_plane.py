"""Camera tracks on the ego ground plane.

Frames: camera poses are camera-to-world 4x4 matrices with OpenCV camera axes (x right, y down, z
forward), the world being whatever the visual odometry chose (usually the first camera). The output is in
the **current** ego frame's axes (x forward, y left), re-anchored at the current frame (index 0): point k
is where the camera centre is at frame k relative to where it is now, projected on the ground plane.

Why camera tracks and not ego tracks: VO scale is unknown, so the camera's lever arm (``cam_to_ego``
translation, metres) cannot be removed on the VO side. It is added on the reference side instead
(:func:`reference_camera_track`), which makes a perfect VO of a perfectly rendered video match exactly.
"""

from __future__ import annotations

import numpy as np

from vatools.metrics.errors import MetricError


def camera_track_on_ground(T_wc, cam_to_ego) -> np.ndarray:
    """``(N, 4, 4)`` camera-to-world poses (index 0 = current frame) -> ``(N - 1, 2)`` future ground points."""
    T_wc = np.asarray(T_wc, np.float64)
    if T_wc.ndim != 3 or T_wc.shape[1:] != (4, 4) or len(T_wc) < 2:
        raise MetricError(f"T_wc: expected (N >= 2, 4, 4) camera-to-world poses, got {T_wc.shape}")
    R_ec = np.asarray(cam_to_ego, np.float64)[:3, :3]
    centres = T_wc[:, :3, 3]
    R_c0w = T_wc[0, :3, :3].T
    rel = (centres[1:] - centres[0]) @ R_c0w.T @ R_ec.T  # in the current ego axes
    return rel[:, :2]


def reference_camera_track(trajectory, cam_to_ego) -> np.ndarray:
    """Ground track ``(T, 2)`` of the camera for ego poses ``(T, 3)`` (x, y, yaw in the current ego frame)."""
    traj = np.asarray(trajectory, np.float64)
    lever = np.asarray(cam_to_ego, np.float64)[:2, 3]
    c, s = np.cos(traj[:, 2]), np.sin(traj[:, 2])
    cam = traj[:, :2] + np.stack([c * lever[0] - s * lever[1], s * lever[0] + c * lever[1]], -1)
    return cam - lever
