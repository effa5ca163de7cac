"""Planar frame helpers: SE(2) poses, angle wrapping and global -> ego conversion.

Conventions (fixed for all of vatools):
- A pose is ``(x, y, yaw)`` in metres and radians, yaw counter-clockwise from +x, wrapped to (-pi, pi].
- Arrays broadcast over leading axes: poses are ``(..., 3)``, points ``(..., 2)``.
- ``compose(a, b)`` is ``a ∘ b``: ``b`` given in ``a``'s frame, returned in the frame ``a`` is given in.
- The ego frame of an anchor time is x forward, y left, z up, origin at the ego reference point.
- Quaternions are ``(w, x, y, z)`` as nuScenes and nuPlan store them.
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi


def wrap_angle(angle):
    """Wrap angles (radians) to (-pi, pi]; pi stays pi and -pi becomes pi."""
    angle = np.asarray(angle, dtype=np.float64)
    return np.pi - np.mod(np.pi - angle, TWO_PI)


def rotation_2d(yaw):
    """``(..., 2, 2)`` rotation matrices for yaw angles ``(...)``."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def rotate_points(points, yaw):
    """Rotate ``(..., 2)`` points by ``yaw`` (broadcast against the leading axes)."""
    points = np.asarray(points, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    c = np.asarray(c)[..., None]
    s = np.asarray(s)[..., None]
    x, y = points[..., :1], points[..., 1:2]
    return np.concatenate([c * x - s * y, s * x + c * y], axis=-1)


def compose(a, b):
    """SE(2) composition ``a ∘ b`` of ``(..., 3)`` poses."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    xy = a[..., :2] + rotate_points(b[..., :2], a[..., 2])
    return np.concatenate([xy, wrap_angle(a[..., 2] + b[..., 2])[..., None]], axis=-1)


def inverse(a):
    """SE(2) inverse of ``(..., 3)`` poses."""
    a = np.asarray(a, dtype=np.float64)
    xy = -rotate_points(a[..., :2], -a[..., 2])
    return np.concatenate([xy, wrap_angle(-a[..., 2])[..., None]], axis=-1)


def relative(a, b):
    """Pose ``b`` expressed in the frame of pose ``a`` (``inverse(a) ∘ b``); both ``(..., 3)``."""
    return compose(inverse(a), b)


def global_to_ego_points(points, ego_pose):
    """``(..., 2)`` global points -> the ego frame of ``ego_pose = (x, y, yaw)`` (global)."""
    ego_pose = np.asarray(ego_pose, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    return rotate_points(points - ego_pose[..., :2], -ego_pose[..., 2])


def global_to_ego_poses(poses, ego_pose):
    """``(..., 3)`` global poses (or box centres with yaw) -> the ego frame of ``ego_pose``."""
    return relative(np.asarray(ego_pose, dtype=np.float64), poses)


def ego_to_global_points(points, ego_pose):
    """Inverse of :func:`global_to_ego_points`."""
    ego_pose = np.asarray(ego_pose, dtype=np.float64)
    return rotate_points(points, ego_pose[..., 2]) + ego_pose[..., :2]


def yaw_from_quaternion(q):
    """Yaw (rotation about +z) of ``(..., 4)`` quaternions ``(w, x, y, z)``.

    Uses the ZYX-Euler yaw ``atan2(2(wz + xy), 1 - 2(y² + z²))``, which is exact for any roll and pitch
    (the heading of the rotated x axis projected on the ground plane differs when roll/pitch are large;
    loaders that use that formula say so).
    """
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
