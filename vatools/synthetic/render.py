"""Front-camera renderer for the synthetic world (OpenCV + numpy only).

Camera model: the OpenCV pinhole of :class:`vatools.schema.Camera` (x right, y down, z forward; pixel
``(u, v)`` integer coordinates are pixel centres), mounted by ``cam_to_ego`` on the ego rear-axle frame
(x forward, y left, z up). The camera pose in the world at tick ``i`` is ``ego_pose[i] ∘ cam_to_ego`` with
the ego frame lying on the ground plane z = 0 — so the projection of any world point is exactly
``K · (ego_to_cam · ego_point)``; :func:`world_to_pixels` computes it and the tests check the drawn pixels
against it.

How a frame is drawn:
1. Ground: every pixel's ray is intersected with z = 0 and the hit point looks up a per-scene bird's-eye
   texture (asphalt with noise, lane markings, kerbs, grass) with bilinear sampling; distance haze.
2. Sky: a vertical gradient where rays do not hit the ground within range.
3. Agents and roadside props: shaded 3-D boxes, far to near (painter's order), back faces culled, faces
   clipped at the near plane, building faces with windows (texture and parallax for visual odometry).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from shapely.geometry import Polygon

from ..schema import Camera
from .world import Scene

BEV_RES_M = 0.1           # bird's-eye texture resolution, metres per texel
VIEW_RANGE_M = 150.0      # ground beyond this is drawn as haze
NEAR_M = 0.2              # near clipping plane (camera z)
SUBPIXEL_SHIFT = 4        # cv2.fillPoly fractional bits
LIGHT = np.array([0.35, 0.5, 0.8]) / np.linalg.norm([0.35, 0.5, 0.8])
SKY_TOP, SKY_HORIZON, HAZE = np.array([110, 160, 225]), np.array([200, 220, 240]), np.array([185, 195, 200])
GRASS, KERB, ASPHALT = (78, 110, 58), (165, 165, 160), 88
LINE_WIDTH_M = 0.15
DASH_ON_M, DASH_OFF_M = 3.0, 6.0


def camera_world_pose(ego_pose, camera: Camera) -> np.ndarray:
    """4x4 camera-to-world transform for a planar ego pose ``(x, y, yaw)`` (ego frame on z = 0)."""
    x, y, yaw = ego_pose
    c, s = np.cos(yaw), np.sin(yaw)
    ego_to_world = np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    return ego_to_world @ camera.cam_to_ego


def world_to_pixels(points_world, ego_pose, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Project ``(..., 3)`` world points; returns pixel coordinates ``(..., 2)`` and camera depth ``(...)``."""
    world_to_cam = np.linalg.inv(camera_world_pose(ego_pose, camera))
    p = np.asarray(points_world, float) @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p @ camera.K.T)[..., :2] / p[..., 2:3]
    return uv, p[..., 2]


def _dashes(points: np.ndarray) -> list[np.ndarray]:
    d = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(d)])
    out = []
    start = 0.0
    while start < s[-1]:
        stop = min(start + DASH_ON_M, s[-1])
        q = np.linspace(start, stop, max(2, int((stop - start) / 0.5) + 1))
        out.append(np.stack([np.interp(q, s, points[:, 0]), np.interp(q, s, points[:, 1])], -1))
        start += DASH_ON_M + DASH_OFF_M
    return out


@dataclass
class GroundTexture:
    """A bird's-eye texture: texel ``(col, row)`` is the world point ``(x0 + col·res, y0 + row·res)``."""

    image: np.ndarray
    x0: float
    y0: float
    res: float = BEV_RES_M

    def to_texels(self, xy):
        """Texel coordinates of ground points ``xy`` (metres) in the bird's-eye texture."""
        xy = np.asarray(xy, float)
        return np.stack([(xy[..., 0] - self.x0) / self.res, (xy[..., 1] - self.y0) / self.res], -1)


def build_ground_texture(scene: Scene, rng: np.random.Generator, margin_m: float = 100.0) -> GroundTexture:
    """Rasterise the scene's road surface around the ego path into a :class:`GroundTexture`."""
    lo = scene.ego_poses[:, :2].min(0) - margin_m
    hi = scene.ego_poses[:, :2].max(0) + margin_m
    w, h = (np.ceil((hi - lo) / BEV_RES_M)).astype(int) + 1
    tex = GroundTexture(np.empty((h, w, 3), np.uint8), float(lo[0]), float(lo[1]))
    scale = float(1 << SUBPIXEL_SHIFT)

    def pts(xy):
        return np.round(tex.to_texels(xy) * scale).astype(np.int32)

    # base colours sit NOISE below their nominal value; adding noise in [0, 2·NOISE] centres them again
    noise_amp = 14
    img = tex.image
    img[:] = np.array(GRASS) - noise_amp
    kerbs, roads = [], []
    for ring in scene.drivable_area:
        roads.append(pts(ring))
        outer = Polygon(ring).buffer(2.0, join_style=2)
        kerbs.extend(pts(np.asarray(part.exterior.coords)) for part in getattr(outer, "geoms", [outer]))
    cv2.fillPoly(img, kerbs, tuple(int(c) - noise_amp for c in KERB), shift=SUBPIXEL_SHIFT)
    cv2.fillPoly(img, roads, (ASPHALT - noise_amp,) * 3, shift=SUBPIXEL_SHIFT)
    # fine grain plus coarse stains and patches (about 1 m and 4 m): features for visual odometry
    noise = rng.integers(0, noise_amp + 1, size=(h, w), dtype=np.uint8)
    noise = cv2.blur(noise, (3, 3))
    for cell_m, amp in ((1.0, noise_amp // 2), (4.0, noise_amp // 2)):
        coarse = rng.integers(0, amp + 1, size=(int(h * BEV_RES_M / cell_m) + 2, int(w * BEV_RES_M / cell_m) + 2),
                              dtype=np.uint8)
        noise = cv2.add(noise, cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC))
    cv2.add(img, cv2.merge([noise, noise, noise]), dst=img)
    width_px = max(1, int(round(LINE_WIDTH_M / BEV_RES_M)))
    for line in scene.lane_lines:
        color = (230, 190, 40) if line.kind == "centre" else (235, 235, 235)
        pieces = _dashes(line.points) if line.kind == "dashed" else [line.points]
        cv2.polylines(img, [pts(p) for p in pieces], False, color, thickness=width_px + 1, lineType=cv2.LINE_AA,
                      shift=SUBPIXEL_SHIFT)
    return tex


@dataclass
class Box3D:
    """An upright box on the ground: centre ``(x, y)`` (world), heading, size, base colour (RGB)."""

    center: np.ndarray
    heading: float
    length: float
    width: float
    height: float
    color: tuple
    windows: bool = False

    def corners(self) -> np.ndarray:
        """``(8, 3)`` corners: bottom face (rear-right, front-right, front-left, rear-left), then the top."""
        c, s = np.cos(self.heading), np.sin(self.heading)
        dx = np.array([-1, 1, 1, -1]) * self.length / 2
        dy = np.array([-1, -1, 1, 1]) * self.width / 2
        x = self.center[0] + c * dx - s * dy
        y = self.center[1] + s * dx + c * dy
        bottom = np.stack([x, y, np.zeros(4)], -1)
        top = np.stack([x, y, np.full(4, self.height)], -1)
        return np.concatenate([bottom, top])

    def face_normals(self) -> np.ndarray:
        """Outward unit normals ``(6, 3)`` of :data:`FACES`."""
        c, s = np.cos(self.heading), np.sin(self.heading)
        return np.array([[s, -c, 0], [c, s, 0], [-s, c, 0], [-c, -s, 0], [0, 0, 1], [0, 0, -1.0]])


# faces as corner indices, counter-clockwise seen from outside
FACES = ((0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7), (4, 5, 6, 7), (3, 2, 1, 0))


def _clip_near(poly_cam: np.ndarray) -> np.ndarray:
    """Sutherland–Hodgman clip of a camera-frame polygon against the plane z = NEAR_M."""
    out = []
    n = len(poly_cam)
    for i in range(n):
        a, b = poly_cam[i], poly_cam[(i + 1) % n]
        ina, inb = a[2] >= NEAR_M, b[2] >= NEAR_M
        if ina:
            out.append(a)
        if ina != inb:
            t = (NEAR_M - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out)


class FrameRenderer:
    """Renders frames of one scene for one camera; the ground texture is built once per scene."""

    def __init__(self, scene: Scene, camera: Camera, *, texture_seed: int | None = None):
        self.scene = scene
        self.camera = camera
        seed = scene.index if texture_seed is None else texture_seed
        self.texture = build_ground_texture(scene, np.random.default_rng([scene.seed, seed, 7]))
        u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
        pix = np.stack([u, v, np.ones_like(u)], -1)
        self._rays_cam = (pix @ np.linalg.inv(camera.K).T).astype(np.float32)  # (H, W, 3), z = 1
        self._sky = self._sky_gradient()
        self._haze = HAZE.astype(np.float32)
        self.boxes_static = [Box3D(p.center, p.heading, p.length, p.width, p.height, p.color, p.kind == "building")
                             for p in scene.props]

    def _sky_gradient(self) -> np.ndarray:
        t = np.linspace(0, 1, self.camera.height)[:, None, None]
        sky = SKY_TOP * (1 - t) + SKY_HORIZON * t
        return np.broadcast_to(sky, (self.camera.height, self.camera.width, 3)).astype(np.float32)

    def boxes_at(self, tick: int) -> list[Box3D]:
        """The 3-D boxes of the scene's agents and props at ``tick``."""
        boxes = list(self.boxes_static)
        for a in self.scene.agents:
            x, y, h = a.poses[tick]
            boxes.append(Box3D(np.array([x, y]), h, a.length, a.width, a.height, a.color))
        return boxes

    def render(self, tick: int) -> np.ndarray:
        """``uint8 (H, W, 3)`` RGB frame at simulation tick ``tick``."""
        ego = self.scene.ego_poses[tick]
        cam_to_world = camera_world_pose(ego, self.camera)
        R, o = cam_to_world[:3, :3], cam_to_world[:3, 3]
        d = self._rays_cam @ R.T.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.float32(-o[2]) / d[..., 2]
        hit = (d[..., 2] < 0) & (t > 0)
        dx, dy = t * d[..., 0], t * d[..., 1]
        dist = np.where(hit, np.hypot(dx, dy), np.float32(np.inf))
        tex = self.texture
        inv = np.float32(1.0 / tex.res)
        mx = np.where(hit, (dx + np.float32(o[0] - tex.x0)) * inv, np.float32(-1e4))
        my = np.where(hit, (dy + np.float32(o[1] - tex.y0)) * inv, np.float32(-1e4))
        ground = cv2.remap(tex.image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                           borderValue=GRASS).astype(np.float32)
        haze = np.clip((dist - np.float32(50.0)) * np.float32(1.0 / (VIEW_RANGE_M - 50.0)), 0.0, 1.0)[..., None]
        ground += (self._haze - ground) * haze
        img = np.where((hit & (dist < VIEW_RANGE_M))[..., None], ground, self._sky)
        img = img.astype(np.uint8)
        self._draw_boxes(img, self.boxes_at(tick), cam_to_world)
        return img

    def _draw_boxes(self, img: np.ndarray, boxes: list[Box3D], cam_to_world: np.ndarray) -> None:
        world_to_cam = np.linalg.inv(cam_to_world)
        cam_centre = cam_to_world[:3, 3]
        order = sorted(boxes, key=lambda b: -np.hypot(*(b.center - cam_centre[:2])))
        for box in order:
            if np.hypot(*(box.center - cam_centre[:2])) > VIEW_RANGE_M:
                continue
            corners = box.corners()
            cam = corners @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
            if (cam[:, 2] < NEAR_M).all():
                continue
            normals = box.face_normals()
            for f, face in enumerate(FACES):
                if normals[f] @ (cam_centre - corners[face[0]]) <= 0:
                    continue  # back face
                shade = 0.55 + 0.45 * max(0.0, float(normals[f] @ LIGHT))
                color = tuple(int(min(255, c * shade)) for c in box.color)
                self._fill(img, [cam[list(face)]], color)
                if box.windows and f < 4:
                    quads = _window_quads(corners[list(face)])
                    cam_q = quads @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
                    # lit and dark windows in a pattern fixed by the building's position and face
                    lit = np.random.default_rng([int(abs(box.center[0]) * 100), int(abs(box.center[1]) * 100), f])
                    levels = lit.integers(0, 3, len(quads))
                    for level, base in enumerate(((40, 50, 65), (90, 110, 140), (210, 200, 150))):
                        pick = levels == level
                        if pick.any():
                            self._fill(img, cam_q[pick], tuple(int(c * shade) for c in base))

    def _fill(self, img, polys_cam, color) -> None:
        """Fill camera-frame polygons (each ``(P, 3)``), clipped at the near plane, with one colour."""
        K = self.camera.K
        scale = float(1 << SUBPIXEL_SHIFT)
        out = []
        for poly in polys_cam:
            if (poly[:, 2] < NEAR_M).any():
                poly = _clip_near(poly)
                if len(poly) < 3:
                    continue
            uv = (poly @ K.T)[:, :2] / poly[:, 2:3]
            out.append(np.round(np.clip(uv, -1e5, 1e5) * scale).astype(np.int32))
        if out:
            cv2.fillPoly(img, out, color, lineType=cv2.LINE_8, shift=SUBPIXEL_SHIFT)


def _window_quads(face_world: np.ndarray) -> np.ndarray:
    """``(n, 4, 3)`` window quads on a building face (corners: bottom-a, bottom-b, top-b, top-a)."""
    a, b, top_b = face_world[0], face_world[1], face_world[2]
    along, up = b - a, top_b - b
    n_cols = max(1, int(np.linalg.norm(along) / 3.0))
    n_rows = max(1, int(np.linalg.norm(up) / 3.0))
    i, j = np.meshgrid(np.arange(n_cols), np.arange(n_rows), indexing="ij")
    u0, u1 = ((i + 0.25) / n_cols).ravel(), ((i + 0.75) / n_cols).ravel()
    v0, v1 = ((j + 0.3) / n_rows).ravel(), ((j + 0.75) / n_rows).ravel()
    corners_uv = [(u0, v0), (u1, v0), (u1, v1), (u0, v1)]
    return np.stack([a + along * u[:, None] + up * v[:, None] for u, v in corners_uv], 1)


def render_scene_frames(scene: Scene, camera: Camera, ticks) -> list[np.ndarray]:
    """Frames of ``scene`` at the given simulation ticks."""
    renderer = FrameRenderer(scene, camera)
    return [renderer.render(int(t)) for t in ticks]
