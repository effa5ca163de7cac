"""A 3-D scene of one scored sample, exported as binary glTF (``.glb``) with trimesh.

Frames: every node sits under the root node ``ego_frame`` and is given in the anchor's ego frame (x
forward, y left, z up, metres). glTF is +Y up, so ``ego_frame`` carries the rotation that stands the
scene up in any viewer (ego x -> glTF X, ego z -> glTF Y, ego y -> glTF -Z); read transforms relative to
``ego_frame`` to get ego coordinates back.

Node names (one geometry per node):

- ``ground``, ``drivable/<i>``: the ground plane and the drivable-area polygons (1 cm thick);
- ``agent/<track_id>/t<k>``: agent boxes at step k = 0 (now) .. T, coloured by category;
- ``ego_gt/t<k>``, ``ego_pred/t<k>``: the ego box at every future step (k = 1..T) along the GT and the
  prediction; steps where the prediction's box collides (the run's per-sample record) are red;
- ``camera_frustum``: the camera's view pyramid to 12 m;
- ``vo/<name>/p<k>``: points of the visual-odometry tracks after alignment (from the consistency results).
"""

from __future__ import annotations

import numpy as np

try:
    import trimesh
except ImportError as exc:  # the optional extra
    from ..errors import MissingExtraError

    raise MissingExtraError('3-D inspection needs trimesh: pip install "vatools[mesh]" (or trimesh itself; '
                            'the viewer window also needs the "viz3d" extra)') from exc

from ..schema import Prediction, Sample

CATEGORY_STYLE = {  # prefix -> (RGBA, box height in metres)
    "vehicle.truck": ((70, 90, 150, 255), 3.0),
    "vehicle.bus": ((70, 90, 150, 255), 3.2),
    "vehicle.": ((80, 110, 190, 255), 1.6),
    "human.": ((240, 140, 40, 255), 1.75),
    "movable_object.": ((240, 210, 40, 255), 0.8),
    "animal": ((150, 100, 60, 255), 0.8),
}
DEFAULT_STYLE = ((150, 150, 150, 255), 1.0)
EGO_GT = (40, 170, 70, 160)
EGO_PRED = (40, 120, 230, 160)
COLLISION = (230, 30, 30, 220)
EGO_HEIGHT_M = 1.5
FRUSTUM_DEPTH_M = 12.0
#: ego (x fwd, y left, z up) -> glTF (+Y up): a rotation of -90° about x
EGO_TO_GLTF = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])


def category_style(category: str):
    """``(RGBA colour, box height in metres)`` of an agent box of ``category``."""
    for prefix, style in CATEGORY_STYLE.items():
        if category.startswith(prefix):
            return style
    return DEFAULT_STYLE


def _pose(x, y, yaw, z=0.0) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, z], [0, 0, 0, 1.0]])


def _box(length, width, height, color):
    mesh = trimesh.creation.box(extents=(length, width, height))
    mesh.visual.face_colors = color
    return mesh


def _polygon_mesh(ring: np.ndarray, z: float, color) -> trimesh.Trimesh | None:
    import shapely
    from shapely.geometry import Polygon

    poly = Polygon(ring).buffer(0)
    tris = shapely.constrained_delaunay_triangles(poly)
    verts, faces = [], []
    for tri in getattr(tris, "geoms", []):
        pts = np.asarray(tri.exterior.coords)[:3]
        base = len(verts)
        verts.extend(np.c_[pts, np.full(3, z)])
        # counter-clockwise seen from above: the face normal points up
        a, b, c = pts
        order = [0, 1, 2] if (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) > 0 else [0, 2, 1]
        faces.append([base + i for i in order])
    if not faces:
        return None
    mesh = trimesh.Trimesh(np.asarray(verts), np.asarray(faces), process=False)
    mesh.visual.face_colors = color
    return mesh


def _frustum(camera) -> trimesh.Trimesh:
    """Pyramid from the camera centre to the image corners at FRUSTUM_DEPTH_M, in the ego frame."""
    w, h = camera.width, camera.height
    corners_px = np.array([[0, 0, 1.0], [w, 0, 1], [w, h, 1], [0, h, 1]])
    rays = corners_px @ np.linalg.inv(camera.K).T * FRUSTUM_DEPTH_M
    pts_cam = np.vstack([[0, 0, 0], rays])
    pts = pts_cam @ camera.cam_to_ego[:3, :3].T + camera.cam_to_ego[:3, 3]
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1], [1, 3, 2], [1, 4, 3]])
    mesh = trimesh.Trimesh(pts, faces, process=False)
    mesh.visual.face_colors = (255, 255, 255, 70)
    return mesh


def build_scene(sample: Sample, prediction: Prediction | None = None, record: dict | None = None, *,
                ego_length_m: float = 4.084, ego_width_m: float = 1.85, ego_offset_m: float = 1.042,
                vo_tracks: dict | None = None) -> trimesh.Scene:
    """The scene of ``sample`` (see the module docstring for frames and node names).

    Args:
        sample: the scored sample (its agents, drivable area, camera and GT trajectory).
        prediction: the model's prediction for the token (its trajectory is drawn as ego boxes).
        record: the run's per-sample row (``collision_<t>s`` flags mark colliding prediction steps).
        ego_length_m: ego box length.
        ego_width_m: ego box width.
        ego_offset_m: the ego box centre ahead of the trajectory point.
        vo_tracks: ``{name: (K, 2) ego-frame points}`` of aligned visual-odometry tracks.
    """
    scene = trimesh.Scene()
    scene.graph.update(frame_to="ego_frame", frame_from=scene.graph.base_frame, matrix=EGO_TO_GLTF)

    def add(name, mesh, transform=None):
        scene.add_geometry(mesh, node_name=name, geom_name=name, parent_node_name="ego_frame",
                           transform=np.eye(4) if transform is None else transform)

    ground = trimesh.creation.box(extents=(200.0, 200.0, 0.02))
    ground.visual.face_colors = (95, 120, 80, 255)
    add("ground", ground, _pose(30.0, 0.0, 0.0, -0.02))
    for i, ring in enumerate(sample.drivable_area or []):
        mesh = _polygon_mesh(ring, 0.005, (90, 90, 95, 255))
        if mesh is not None:
            add(f"drivable/{i}", mesh)
    if sample.agents is not None:
        a = sample.agents
        for m in range(len(a)):
            color, height = category_style(str(a.category[m]))
            for k in np.flatnonzero(a.valid[:, m]):
                length, width = a.size[k, m]
                x, y = a.centers[k, m]
                add(f"agent/{a.track_id[m]}/t{k}", _box(length, width, height, color),
                    _pose(x, y, a.yaw[k, m], height / 2))
    dt = sample.trajectory_dt_s
    for tag, traj, valid in (("ego_gt", sample.trajectory, sample.trajectory_valid),
                             ("ego_pred", None if prediction is None else prediction.trajectory, None)):
        if traj is None:
            continue
        for k, (x, y, yaw) in enumerate(traj, start=1):
            if valid is not None and not valid[k - 1]:
                continue
            hit = tag == "ego_pred" and record is not None and bool(record.get(f"collision_{k * dt:g}s"))
            color = COLLISION if hit else (EGO_GT if tag == "ego_gt" else EGO_PRED)
            c, s = np.cos(yaw), np.sin(yaw)
            add(f"{tag}/t{k}", _box(ego_length_m, ego_width_m, EGO_HEIGHT_M, color),
                _pose(x + c * ego_offset_m, y + s * ego_offset_m, yaw, EGO_HEIGHT_M / 2))
    if sample.camera is not None:
        add("camera_frustum", _frustum(sample.camera))
    for name, points in (vo_tracks or {}).items():
        for k, (x, y) in enumerate(np.asarray(points, float)):
            dot = trimesh.creation.icosphere(subdivisions=1, radius=0.25)
            dot.visual.face_colors = (250, 60, 220, 255)
            add(f"vo/{name}/p{k}", dot, _pose(x, y, 0.0, 0.3))
    return scene


def export_glb(scene: trimesh.Scene, path) -> None:
    """Write the scene as one binary glTF file, atomically."""
    from ..atomic import atomic_write

    atomic_write(path, scene.export(file_type="glb"))


def node_transform_in_ego(scene: trimesh.Scene, node: str) -> np.ndarray:
    """4x4 transform of ``node`` relative to ``ego_frame`` (i.e. in ego coordinates)."""
    return scene.graph.get(frame_to=node, frame_from="ego_frame")[0]
