"""Open-loop planning metrics: L2 displacement and collision rate, in every published convention.

Frames and units: inputs are in the anchor's ego frame, x forward, y left, metres, yaw counter-clockwise in
radians. ``pred_xy`` and ``gt_xy`` are ``(N, T, 2)`` at times ``dt_s * k``, k = 1..T; ``gt_valid (N, T)``
marks steps that exist; ``gt_times_s (N, T)``, optional, the real time of each GT step in seconds after the
anchor (read only by ``time_base="timestamps"`` protocols). Agents (``Agents`` or any mapping with these
keys): ``xy (N, A, T+1, 2)`` box centres with index 0 = now, ``yaw (N, A, T+1)``, ``size (N, A, 2)`` =
(length, width), ``category (N, A)`` nuScenes names (``""`` for padding slots that are never valid),
``valid (N, A, T+1)``.

Every choice a published number depends on is a field of :class:`PlanningConventions`, which is written
into every result. Presets (JSON files in ``protocols/planning/``):

- ``vatools`` (default): exact oriented boxes, ego box yawed by the given headings, no GT masking, each
  horizon over the samples that reach it; reports per-step L2 and any-collision-up-to-t.
- ``stp3_legacy``: ST-P3 — 0.5 m raster, vehicles and pedestrians seen now, axis-aligned ego box +0.5 m,
  GT masking, samples without a full future dropped, averages up to t.
- ``uniad_legacy``: UniAD — vehicles only, every sample kept with zero L2 / no collision at missing steps,
  per-step values at t.
- ``vad_legacy``: VAD — agents annotated now followed along their track while it is unbroken, rows flipped,
  averages up to t; ``vad_point_probe_bug=True`` reproduces its point probe (not a reported number).
- ``bevplanner_legacy``: BEV-Planner — 0.1 m raster, vehicles only, ego box +1.486 m yawed from waypoint
  deltas (reset to 0 below 1 m steps), any-collision-up-to-t.
- ``universe_b2d_legacy``: the UNIVERSE release's Bench2Drive metric (``b2d_planning_metrics.py``) — VAD's
  0.5 m raster rows filled with PIL (a 40-cell footprint), vehicles and pedestrians seen now, GT masking,
  float32 L2, averages up to t over the steps a sample has (``clip_horizon``). Its quirks: ego footprint
  cells off the grid are clamped to the border (a waypoint beyond ±50 m still probes the edge cells); agent
  futures come from Bench2DriveZoo's ``attr_labels``, whose offset after a track gap is an absolute position,
  so a box reappears displaced after a gap (``B2DInfoLoader(tracks="attr_labels")``, the loader's default,
  reproduces it; ``tracks="ids"`` does not); a NaN L2 is counted as 0 (``np.nan_to_num``), where vatools
  refuses non-finite predictions instead.
- ``universe_nuscenes_legacy``: the UNIVERSE release's nuScenes metric (``infer_nuscenes.py``), on real GT
  timestamps (:mod:`~vatools.metrics.planning_timed`): L2 between prediction and GT both interpolated at the
  horizon (the VAD-style mean over the GT steps up to it as ``l2_avg_to``), a 0.1 m PIL raster at float
  vertices with every annotated category, GT masking, collision averaged over the GT steps up to t, no
  average over the horizons. Its quirks, kept: a GT keyframe 1e-6 s or more after a horizon (1.0003 s) is
  outside that horizon's window; one before 0.5 s (0.4999 s) cannot be read from the prediction and is
  skipped (a 1 s window may then be empty and the token left out of the 1 s averages); the ego box's yaw is
  reset to 0 (not held) below 1 m steps, and an unreadable step does not move the next step's start; the
  anchor pose is CAM_FRONT's ``ego_pose`` (``NuScenesLoader(pose_channel="CAM_FRONT")``). The ``vatools``
  default has none of these.

Counting at horizon t (K = t / dt steps): ``*_at_t`` is the value at step K; ``*_avg_to_t`` the per-sample
mean over steps 1..K; ``collision_any_to_t`` whether any step 1..K collides. ``*_avg`` is the plain mean of
the 1/2/3 s values. Collision values are fractions (tables multiply by 100).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from . import bev_raster, exact_sum, planning_timed, protocols
from .errors import MetricError
from .geometry import boxes_overlap, headings_from_waypoints, point_in_box

#: nuScenes category names (v1.0); anything else is an error.
NUSCENES_CATEGORIES = (
    "animal", "human.pedestrian.adult", "human.pedestrian.child", "human.pedestrian.construction_worker",
    "human.pedestrian.personal_mobility", "human.pedestrian.police_officer", "human.pedestrian.stroller",
    "human.pedestrian.wheelchair", "movable_object.barrier", "movable_object.debris",
    "movable_object.pushable_pullable", "movable_object.trafficcone", "static_object.bicycle_rack",
    "vehicle.bicycle", "vehicle.bus.bendy", "vehicle.bus.rigid", "vehicle.car", "vehicle.construction",
    "vehicle.emergency.ambulance", "vehicle.emergency.police", "vehicle.motorcycle", "vehicle.trailer",
    "vehicle.truck",
)
#: the integer code of each category inside the metric (0: the padding name ``""``)
CATEGORY_CODES = ("", *NUSCENES_CATEGORIES)
YAW_MODES = ("none", "waypoint_deltas", "given")
COLLISION_METHODS = ("exact", "raster")
INVALID_POLICIES = ("drop", "mask_and_count", "mask_and_exclude", "clip_horizon")
COUNTINGS = ("per_step", "average_to_t", "any_to_t")
AGENT_STEPS = ("per_step", "seen_now", "tracked_from_now")
TIME_BASES = ("nominal", "timestamps")
PRESETS = protocols.names("planning")


@dataclass(frozen=True)
class PlanningConventions:
    """Every convention an open-loop L2 / collision number depends on (see the module docstring).

    Attributes:
        name, version: the protocol identifier recorded in results.
        dt_s: time between steps; horizons_s: the reported horizons (multiples of dt_s).
        ego_length_m, ego_width_m: ego box; ego_offset_m: box centre ahead of the trajectory point.
        yaw_mode: ``none`` (box always points forward), ``waypoint_deltas`` (heading of the step that reaches
            the waypoint; steps under ``min_step_m`` use ``short_step``: ``hold`` the previous heading or
            ``zero``), ``given`` (the headings passed in; waypoint deltas when none are passed).
        collision_method: ``exact`` (oriented boxes) or ``raster`` (``raster_style`` of bev_raster).
        occupancy_classes: category names or prefixes ending in ``.`` that count as obstacles.
        agent_steps: which agent boxes are drawn at step k: ``per_step`` (valid at k), ``seen_now`` (valid
            at k and now), ``tracked_from_now`` (valid now and at every step up to k).
        gt_masking: steps where the GT ego box collides are not counted as prediction collisions.
        invalid_policy: ``drop`` samples without all steps, ``mask_and_count`` (missing steps count as zero
            error and no collision, every sample in the denominator), ``mask_and_exclude`` (each horizon
            over the samples that reach it), ``clip_horizon`` (a horizon past a sample's last valid step
            takes the sample's value over the steps it has: every sample with a first step counts at every
            horizon; valid steps must come first).
        l2_dtype: ``float64``, or ``float32`` as the anchors that compute L2 in single precision.
        l2_counting, collision_counting: what ``reported`` shows (``per_step``, ``average_to_t``, ``any_to_t``).
        vad_point_probe_bug: reproduce VAD's shifted point probe (vad style only).
        time_base: ``nominal`` (step k is at ``k * dt_s``) or ``timestamps`` (GT step k is at its real time
            ``gt_times_s``; :mod:`~vatools.metrics.planning_timed` interpolates to the GT times and horizons).
        gt_lookahead_steps: GT steps past the last horizon used (when present) to interpolate GT at a horizon.
        report_average: whether ``reported`` has the ``@avg`` mean of the horizons.
    """

    name: str = "vatools"
    version: int = 1
    dt_s: float = 0.5
    horizons_s: tuple = (1.0, 2.0, 3.0)
    ego_length_m: float = 4.084
    ego_width_m: float = 1.85
    ego_offset_m: float = 1.485793
    yaw_mode: str = "given"
    min_step_m: float = 1.0
    short_step: str = "hold"
    collision_method: str = "exact"
    raster_style: str | None = None
    occupancy_classes: tuple = ("vehicle.", "human.", "movable_object.barrier", "movable_object.trafficcone",
                                "animal")
    agent_steps: str = "per_step"
    gt_masking: bool = False
    invalid_policy: str = "mask_and_exclude"
    l2_counting: str = "per_step"
    collision_counting: str = "any_to_t"
    vad_point_probe_bug: bool = False
    l2_dtype: str = "float64"
    time_base: str = "nominal"
    gt_lookahead_steps: int = 0
    report_average: bool = True
    description: str = field(default="", compare=False)

    def __post_init__(self):
        object.__setattr__(self, "horizons_s", tuple(float(h) for h in self.horizons_s))
        object.__setattr__(self, "occupancy_classes", tuple(self.occupancy_classes))
        for name, value, allowed in (("yaw_mode", self.yaw_mode, YAW_MODES),
                                     ("collision_method", self.collision_method, COLLISION_METHODS),
                                     ("invalid_policy", self.invalid_policy, INVALID_POLICIES),
                                     ("l2_counting", self.l2_counting, COUNTINGS[:2]),
                                     ("collision_counting", self.collision_counting, COUNTINGS),
                                     ("agent_steps", self.agent_steps, AGENT_STEPS),
                                     ("short_step", self.short_step, ("hold", "zero")),
                                     ("l2_dtype", self.l2_dtype, ("float64", "float32")),
                                     ("time_base", self.time_base, TIME_BASES)):
            if value not in allowed:
                raise MetricError(f"PlanningConventions.{name}: {value!r} is not one of {allowed}")
        if self.collision_method == "raster" and self.raster_style not in bev_raster.STYLES:
            raise MetricError(f"PlanningConventions.raster_style: {self.raster_style!r} is not one of "
                             f"{bev_raster.STYLES}")
        if (self.time_base == "timestamps") != (self.raster_style in bev_raster.FLOAT_STYLES):
            raise MetricError(f"PlanningConventions: time_base 'timestamps' goes with raster_style "
                              f"{bev_raster.FLOAT_STYLES} and only with it (got {self.time_base!r}, "
                              f"{self.raster_style!r})")
        for h in self.horizons_s:
            k = h / self.dt_s
            if h <= 0 or abs(k - round(k)) > 1e-9:
                raise MetricError(f"PlanningConventions.horizons_s: {h} s is not a positive multiple of dt_s")

    @property
    def num_steps(self) -> int:
        """Steps scored: up to the longest horizon."""
        return int(round(max(self.horizons_s) / self.dt_s))

    def steps_of(self, horizon_s: float) -> int:
        """The step index (1-based count) of ``horizon_s``."""
        return int(round(horizon_s / self.dt_s))

    def to_dict(self) -> dict:
        """Every field as JSON-safe values (the record written into results)."""
        d = dataclasses.asdict(self)
        d["horizons_s"] = list(self.horizons_s)
        d["occupancy_classes"] = list(self.occupancy_classes)
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> PlanningConventions:
        """Conventions from :meth:`to_dict`'s record (unknown fields are an error)."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise MetricError(f"PlanningConventions: unknown fields {sorted(unknown)}")
        return cls(**d)

    @classmethod
    def preset(cls, name: str, **overrides) -> PlanningConventions:
        """A named preset (``protocols/planning/<name>.json``), optionally with fields overridden."""
        record = protocols.load("planning", name)
        record.pop("default", None)
        return dataclasses.replace(cls.from_dict(record), **overrides)

    def counts_as_obstacle(self, category: str) -> bool:
        """Whether agents of ``category`` are obstacles under these conventions."""
        return any(category.startswith(c) if c.endswith(".") else category == c for c in self.occupancy_classes)


@dataclass(frozen=True)
class Agents:
    """Agent boxes for a batch (shapes in the module docstring); a plain mapping works as well."""

    xy: np.ndarray
    yaw: np.ndarray
    size: np.ndarray
    category: np.ndarray
    valid: np.ndarray

    def __getitem__(self, key):
        return getattr(self, key)


@dataclass
class OpenLoopResult:
    """Per-sample arrays and the summary of :func:`open_loop_metrics`."""

    per_sample: dict
    summary: dict
    conventions: PlanningConventions


def _as_conventions(conventions) -> PlanningConventions:
    if isinstance(conventions, PlanningConventions):
        return conventions
    if isinstance(conventions, str):
        return PlanningConventions.preset(conventions)
    raise TypeError(f"conventions must be a preset name or PlanningConventions, got {type(conventions).__name__}")


def _check_inputs(pred_xy, gt_xy, gt_valid, agents, pred_yaw, gt_yaw, T, gt_times_s=None):
    def arr(name, value, shape, dtype=np.float64):
        a = np.asarray(value, dtype=dtype)
        if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape, strict=True)):
            want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
            raise MetricError(f"{name}: expected shape {want}, got {a.shape}")
        return a

    gt = arr("gt_xy", gt_xy, (None, None, 2))
    N, T_in = gt.shape[:2]
    if T_in < T:
        raise MetricError(f"gt_xy: {T_in} steps, the conventions need {T}")
    pred = arr("pred_xy", pred_xy, (N, None, 2))
    if pred.shape[1] < T:
        raise MetricError(f"pred_xy: shape {pred.shape} has fewer than {T} steps")
    valid = arr("gt_valid", gt_valid, (N, T_in), bool) if gt_valid is not None else np.ones((N, T_in), bool)
    if not np.isfinite(gt[valid]).all():
        n, k = np.argwhere(~np.isfinite(gt).all(-1) & valid)[0]
        raise MetricError(f"gt_xy: non-finite value at a valid step: sample {n}, step {k} (shape {gt.shape})")
    times = None       # nominal: the timed path takes dt_s * k
    if gt_times_s is not None:
        times = arr("gt_times_s", gt_times_s, (N, T_in))
        if not np.isfinite(times[valid]).all():
            n, k = np.argwhere(~np.isfinite(times) & valid)[0]
            raise MetricError(f"gt_times_s: non-finite time at a valid step: sample {n}, step {k}")
    ext = (gt, valid, times)
    pred, gt, valid = pred[:, :T], gt[:, :T], valid[:, :T]
    if not np.isfinite(pred).all():
        n, k = np.argwhere(~np.isfinite(pred).all(-1))[0]
        raise MetricError(f"pred_xy: non-finite value at sample {n}, step {k} (shape {pred.shape})")
    yaws: list[np.ndarray | None] = []
    for name, y in (("pred_yaw", pred_yaw), ("gt_yaw", gt_yaw)):
        if y is None:
            yaws.append(None)
            continue
        y = arr(name, y, (N, None))
        if y.shape[1] < T:
            raise MetricError(f"{name}: shape {y.shape} has fewer than {T} steps")
        y = y[:, :T]
        if not np.isfinite(y[valid] if name == "gt_yaw" else y).all():
            raise MetricError(f"{name}: non-finite values (shape {y.shape})")
        yaws.append(y)
    if agents is None or (isinstance(agents, Mapping) and not agents):
        raise MetricError("agents: empty; pass arrays with A = 0 (e.g. xy of shape (N, 0, T+1, 2)) for samples "
                         "without agents")
    missing = [k for k in ("xy", "yaw", "size", "category", "valid") if not _has(agents, k)]
    if missing:
        raise MetricError(f"agents: missing keys {missing}")
    a_xy = arr("agents['xy']", agents["xy"], (N, None, None, 2))
    A, S = a_xy.shape[1:3]
    if S < T + 1:
        raise MetricError(f"agents['xy']: shape {a_xy.shape} has fewer than T+1 = {T + 1} steps")
    a_yaw = arr("agents['yaw']", agents["yaw"], (N, A, S))
    a_size = arr("agents['size']", agents["size"], (N, A, 2))
    a_valid = arr("agents['valid']", agents["valid"], (N, A, S), bool)
    cat = np.asarray(agents["category"], dtype=object)
    if cat.shape != (N, A):
        raise MetricError(f"agents['category']: expected shape ({N}, {A}), got {cat.shape}")
    a_xy, a_yaw, a_valid = a_xy[:, :, :T + 1], a_yaw[:, :, :T + 1], a_valid[:, :, :T + 1]
    bad = a_valid & ~(np.isfinite(a_xy).all(-1) & np.isfinite(a_yaw))
    if bad.any():
        n, a, k = np.argwhere(bad)[0]
        raise MetricError(f"agents: non-finite box at sample {n}, agent {a}, step {k} (xy shape {a_xy.shape})")
    used = a_valid.any(-1)
    if (used & ~(np.isfinite(a_size).all(-1) & (a_size > 0).all(-1))).any():
        n, a = np.argwhere(used & ~(np.isfinite(a_size).all(-1) & (a_size > 0).all(-1)))[0]
        raise MetricError(f"agents['size']: sample {n}, agent {a} has size {a_size[n, a].tolist()} "
                          f"(shape {a_size.shape})")
    index = {name: i for i, name in enumerate(CATEGORY_CODES)}
    codes = np.fromiter((index.get(c, -1) for c in cat.ravel().tolist()), np.int16, cat.size).reshape(cat.shape)
    bad = (codes < 0) | ((codes == 0) & used)
    if bad.any():
        n, a = np.argwhere(bad)[0]
        raise MetricError(f"agents['category']: unknown category {cat[n, a]!r} at sample {n}, agent {a} "
                         f"(shape {cat.shape}); expected nuScenes names such as 'vehicle.car'")
    return pred, gt, valid, yaws, (a_xy, a_yaw, a_size, codes, a_valid), ext


def _has(agents, key) -> bool:
    try:
        agents[key]
    except (KeyError, AttributeError, TypeError):
        return False
    return True


def _agent_active(conv: PlanningConventions, codes, a_valid) -> np.ndarray:
    """``(N, A, T+1)``: which agent boxes are obstacles at each step under ``conv``.

    ``codes (N, A)``: the agents' categories as indices into :data:`CATEGORY_CODES`.
    """
    obstacle = np.array([bool(c) and conv.counts_as_obstacle(c) for c in CATEGORY_CODES])
    active = a_valid & obstacle[codes][..., None]
    if conv.agent_steps == "seen_now":
        active &= a_valid[..., :1]
    elif conv.agent_steps == "tracked_from_now":
        active &= np.cumprod(a_valid, axis=-1).astype(bool)
    return active


def _headings(conv: PlanningConventions, xy, given):
    if conv.yaw_mode == "none":
        return np.zeros(xy.shape[:2]), "none"
    if conv.yaw_mode == "given" and given is not None:
        return given, "given"
    return headings_from_waypoints(xy, min_step_m=conv.min_step_m, short_step=conv.short_step), "waypoint_deltas"


#: every collision test starts from the valid agent boxes whose disc comes within this distance of the
#: waypoint (one list per trajectory, shared by the presets); a query that must look farther (a VAD point
#: probe with the anchor's offset bug, a footprint clipped at the grid's border, an ego box longer than
#: ~7 m) scans every box of its own (sample, step) instead
NEIGHBOUR_M = 6.0


def _neighbours(xy: np.ndarray, agent_boxes: np.ndarray, agent_valid: np.ndarray) -> bev_raster.NearBoxes:
    """The valid agent boxes at steps 1..T near waypoint ``xy[n, t]`` (indices into steps 1..T).

    Near: the box centre lies within its half-diagonal + :data:`NEIGHBOUR_M` of the waypoint.
    """
    T = xy.shape[1]
    steps = agent_boxes[:, :, 1:T + 1]
    # differences in float32 with 1 cm to spare: a superset is all that is asked of this list
    dx = (steps[..., 0] - xy[:, None, :, 0]).astype(np.float32)
    dy = (steps[..., 1] - xy[:, None, :, 1]).astype(np.float32)
    reach = 0.5 * np.hypot(agent_boxes[:, :, 0, 3], agent_boxes[:, :, 0, 4]) + (NEIGHBOUR_M + 0.01)  # per agent
    close = dx * dx + dy * dy < (reach * reach).astype(np.float32)[..., None]
    return bev_raster.NearBoxes.of(steps, *np.nonzero(close & agent_valid[:, :, 1:T + 1]))


def _candidates(near: bev_raster.NearBoxes, act: np.ndarray, xy: np.ndarray, centre: np.ndarray, radius,
                steps: np.ndarray) -> bev_raster.NearBoxes:
    """The active boxes ``act (N, A, T)`` a test around ``centre (N, T, 2)`` with query ``radius`` may touch.

    ``near`` (:func:`_neighbours` of ``xy``) holds them all for a query whose disc lies within
    :data:`NEIGHBOUR_M` of its waypoint (triangle inequality); the few queries that reach farther get every
    active box of their (sample, step) from ``steps (N, A, T, 5)``.
    """
    need = np.hypot(centre[..., 0] - xy[..., 0], centre[..., 1] - xy[..., 1]) + radius
    far = need >= NEIGHBOUR_M - 1e-6
    found = near.subset(act[near.n, near.a, near.t] & ~far[near.n, near.t])
    if not far.any():
        return found
    return bev_raster.NearBoxes.concat(found, bev_raster.NearBoxes.of(steps, *np.nonzero(act & far[:, None, :])))


def _exact_collisions(conv, xy, heading, agent_boxes, active, near, *, with_point: bool = True):
    """Box and point collision ``(N, T)`` with exact oriented boxes (SAT on nearby agents only)."""
    c, s = np.cos(heading), np.sin(heading)
    ego = np.stack([xy[..., 0] + c * conv.ego_offset_m, xy[..., 1] + s * conv.ego_offset_m, heading,
                    np.full(heading.shape, conv.ego_length_m), np.full(heading.shape, conv.ego_width_m)], -1)
    steps = agent_boxes[:, :, 1:]                                     # (N, A, T, 5)
    act = active[:, :, 1:]
    r_ego = 0.5 * np.hypot(conv.ego_length_m, conv.ego_width_m)
    box = np.zeros(heading.shape, bool)
    point = np.zeros(heading.shape, bool)
    for query, reach_extra, out in ((ego[..., :2], r_ego, box), (xy, 0.0, point)):
        if out is point and not with_point:
            break
        found = _candidates(near, act, xy, query, reach_extra, steps)
        n, t, boxes = found.n, found.t, found.boxes
        d2 = (boxes[:, 0] - query[n, t, 0]) ** 2 + (boxes[:, 1] - query[n, t, 1]) ** 2
        close = d2 < (found.half_diagonal + reach_extra) ** 2
        n, t, boxes = n[close], t[close], boxes[close]
        if n.size == 0:
            continue
        if out is box:
            hit = boxes_overlap(ego[n, t], boxes)
        else:
            hit = point_in_box(xy[n, t, 0], xy[n, t, 1], boxes)
        out[n[hit], t[hit]] = True
    return box, point


def _raster_collisions(conv, xy, heading, agent_boxes, active, near, *, with_point: bool = True):
    """Box and point collision ``(N, T)`` by the legacy BEV-raster rules of ``conv.raster_style``."""
    style = conv.raster_style
    g = bev_raster.grid_of(style)
    steps, act = agent_boxes[:, :, 1:], active[:, :, 1:]
    heading = heading if style == "bevplanner" else None
    rc = bev_raster.footprint_cells(style, conv.ego_length_m, conv.ego_width_m, conv.ego_offset_m)
    centre, radius = bev_raster.footprint_bounds(style, xy, heading, conv.ego_length_m, conv.ego_width_m,
                                                 conv.ego_offset_m)
    near.corners                   # noqa: B018  (computed once per list, shared by every preset's subset)
    candidates = _candidates(near, act, xy, centre, radius + 3 * g.dx, steps)
    box = bev_raster.occupancy_hits(style, candidates, centre, radius,
                                    bev_raster.FootprintQueries(style, xy, heading, rc))
    if not with_point:
        return box, None
    probe, inside = bev_raster.probe_cells(style, xy, vad_point_probe_bug=conv.vad_point_probe_bug)
    p_centre = bev_raster.cells_to_ego(style, probe[:, :, 0].astype(np.float64))
    p_radius = np.full(xy.shape[:2], g.dx)
    candidates = _candidates(near, act, xy, p_centre, p_radius + 3 * g.dx, steps)
    point = bev_raster.occupancy_hits(style, candidates, p_centre, p_radius,
                                      bev_raster.ProbeQueries(probe)) & inside
    return box, point


@dataclass
class _Checked:
    """Validated inputs (see :func:`_check_inputs`), long enough for ``T`` steps."""

    pred: np.ndarray
    gt: np.ndarray
    valid: np.ndarray
    pred_yaw: np.ndarray | None
    gt_yaw: np.ndarray | None
    agent_xy: np.ndarray         # (N, A, T+1, 2)
    agent_yaw: np.ndarray        # (N, A, T+1)
    agent_size: np.ndarray       # (N, A, 2): length, width
    category: np.ndarray         # (N, A) codes into CATEGORY_CODES
    agent_valid: np.ndarray
    gt_ext: np.ndarray           # (N, S, 2), S >= T: every GT step passed in (lookahead of the timed path)
    valid_ext: np.ndarray        # (N, S)
    gt_times: np.ndarray | None  # (N, S) seconds after the anchor, None for the nominal grid

    @classmethod
    def of(cls, pred_xy, gt_xy, gt_valid, agents, pred_yaw, gt_yaw, T, gt_times_s=None) -> _Checked:
        pred, gt, valid, yaws, agent, ext = _check_inputs(pred_xy, gt_xy, gt_valid, agents, pred_yaw, gt_yaw, T,
                                                          gt_times_s)
        return cls(pred, gt, valid, *yaws, *agent, *ext)

    @functools.cached_property
    def agent_boxes(self) -> np.ndarray:
        """``(N, A, T+1, 5)`` boxes ``(x, y, yaw, length, width)``, built on first use (per chunk: memory O(chunk))."""
        size = np.broadcast_to(self.agent_size[:, :, None, :], self.agent_xy.shape)
        return np.concatenate([self.agent_xy, self.agent_yaw[..., None], size], -1)

    def part(self, rows: slice, T: int) -> _Checked:
        """Samples ``rows``, truncated to ``T`` steps."""
        def cut(a, steps):
            return None if a is None else a[rows, :steps]
        return _Checked(cut(self.pred, T), cut(self.gt, T), cut(self.valid, T), cut(self.pred_yaw, T),
                        cut(self.gt_yaw, T), self.agent_xy[rows, :, :T + 1], self.agent_yaw[rows, :, :T + 1],
                        self.agent_size[rows], self.category[rows], self.agent_valid[rows, :, :T + 1],
                        self.gt_ext[rows], self.valid_ext[rows], None if self.gt_times is None else self.gt_times[rows])


def _per_sample(conv: PlanningConventions, x: _Checked, cache: dict) -> dict:
    """Per-sample arrays of ``conv`` on checked inputs.

    ``cache`` holds the work presets share (agent activity, headings, GT-pass collisions), keyed by the
    convention fields it depends on; pass one dict for every preset scored on the same inputs.
    """
    T = conv.num_steps

    def shared(key, compute):
        if key not in cache:
            cache[key] = compute()
        return cache[key]

    active_key = ("active", conv.occupancy_classes, conv.agent_steps, T)
    active = shared(active_key, lambda: _agent_active(conv, x.category, x.agent_valid))
    if conv.time_base == "timestamps":
        return planning_timed.per_sample(conv, x, active)
    heading_key = (conv.yaw_mode, conv.min_step_m, conv.short_step, T)
    gt_xy = shared(("gt_xy", T), lambda: np.where(x.valid[..., None], x.gt, 0.0))
    pred_heading, yaw_source = shared(("pred_heading", *heading_key), lambda: _headings(conv, x.pred, x.pred_yaw))
    gt_heading, _ = shared(("gt_heading", *heading_key), lambda: _headings(conv, gt_xy, x.gt_yaw))
    check = _exact_collisions if conv.collision_method == "exact" else _raster_collisions
    geometry = (conv.collision_method, conv.raster_style, conv.ego_length_m, conv.ego_width_m, conv.ego_offset_m,
                active_key, heading_key)
    pred_near = shared(("pred_near", T), lambda: _neighbours(x.pred, x.agent_boxes, x.agent_valid))
    box, point = shared(("pred_collisions", conv.vad_point_probe_bug, *geometry),
                        lambda: check(conv, x.pred, pred_heading, x.agent_boxes, active, pred_near))
    gt_box = shared(("gt_collisions", *geometry),
                    lambda: check(conv, gt_xy, gt_heading, x.agent_boxes, active,
                                  shared(("gt_near", T), lambda: _neighbours(gt_xy, x.agent_boxes, x.agent_valid)),
                                  with_point=False)[0] & x.valid)
    if conv.gt_masking:
        box = box & ~gt_box
        point = point & ~gt_box
    l2 = shared(("l2", T, conv.l2_dtype), lambda: _l2(x, conv.l2_dtype))
    return {"l2": l2, "box_collision": box & x.valid, "point_collision": point & x.valid, "gt_box_collision": gt_box,
            "valid": x.valid, "yaw_source": yaw_source}


def _l2(x, dtype: str) -> np.ndarray:
    """Per-step L2 ``(N, T)``, NaN at invalid steps; float32 as ``np.linalg.norm`` of float32 differences."""
    if dtype == "float32":
        d = x.pred.astype(np.float32) - x.gt.astype(np.float32)
        return np.where(x.valid, np.linalg.norm(d, axis=-1), np.float32(np.nan))
    return np.where(x.valid, np.sqrt(((x.pred - x.gt) ** 2).sum(-1)), np.nan)


def per_sample_metrics(pred_xy, gt_xy, gt_valid, agents, *, conventions="vatools", pred_yaw=None,
                       gt_yaw=None, gt_times_s=None) -> tuple[dict, PlanningConventions]:
    """Per-sample ``(N, T)`` arrays of L2 and collisions under ``conventions``.

    ``l2`` (NaN at invalid steps), ``box_collision``, ``point_collision`` (after GT masking if the
    conventions mask), ``gt_box_collision``, ``valid``; plus ``yaw_source``.
    """
    conv = _as_conventions(conventions)
    x = _Checked.of(pred_xy, gt_xy, gt_valid, agents, pred_yaw, gt_yaw, conv.num_steps, gt_times_s)
    return _per_sample(conv, x, {}), conv


#: samples per internal batch: the collision tests' temporaries stay in cache and the cost linear in N
CHUNK = 2048


def update_accumulators(accumulators, pred_xy, gt_xy, gt_valid, agents, *, pred_yaw=None,
                        gt_yaw=None, gt_times_s=None) -> list[dict]:
    """Add one batch to several accumulators (one per preset) at the cost of the work they do not share.

    Inputs are checked once for the longest preset; agent activity, headings and GT-pass collisions are
    computed once per distinct combination of the convention fields they depend on; the batch is processed
    in chunks of :data:`CHUNK` samples. Returns each accumulator's per-sample arrays (as its ``update``).
    """
    accumulators = list(accumulators)
    if not accumulators:
        return []
    T = max(acc.conventions.num_steps for acc in accumulators)
    x = _Checked.of(pred_xy, gt_xy, gt_valid, agents, pred_yaw, gt_yaw, T, gt_times_s)
    N = x.pred.shape[0]
    parts: list[list[dict]] = [[] for _ in accumulators]
    for start in range(0, max(N, 1), CHUNK):
        rows = slice(start, start + CHUNK)
        cache: dict = {}
        chunk: dict[int, _Checked] = {}      # one view per horizon: its agent boxes are built once
        for acc, out in zip(accumulators, parts, strict=True):
            T = acc.conventions.num_steps
            if T not in chunk:
                chunk[T] = x.part(rows, T)
            part = chunk[T]
            out.append(acc._accumulate(_per_sample(acc.conventions, part, cache)))
    return [_concat(p) for p in parts]


def _concat(parts: list[dict]) -> dict:
    if len(parts) == 1:
        return parts[0]
    return {k: (parts[0][k] if k == "yaw_source" else np.concatenate([p[k] for p in parts])) for k in parts[0]}


class OpenLoopAccumulator:
    """Streaming open-loop metrics with exact sums and integer counts per horizon.

    Sums are exact (:mod:`~vatools.metrics.exact_sum`) and merge by addition, so any sharding gives
    bit-identical results.

    ``update`` takes the same arguments as :func:`open_loop_metrics` and returns its per-sample arrays;
    ``compute`` returns the summary; ``merge`` adds another accumulator's state (shards on any executor).
    """

    name = "open_loop_planning"
    #: (unit, higher_is_better) by metric-key prefix
    METRIC_INFO = {"l2": ("m", False), "L2": ("m", False), "collision": ("fraction", False),
                   "point_collision": ("fraction", False), "Col": ("fraction", False)}

    def __init__(self, conventions="vatools"):
        self.conventions = _as_conventions(conventions)
        self.reset()

    def reset(self) -> None:
        """Forget every update."""
        self.sums: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.num_samples = 0
        self.num_used = 0
        self.num_gt_collisions = 0

    def _add(self, key, values: np.ndarray, used: np.ndarray) -> None:
        self.sums[key] = self.sums.get(key, 0) + exact_sum.scaled(np.asarray(values, np.float64)[used])
        self.counts[key] = self.counts.get(key, 0) + int(used.sum())

    def update(self, pred_xy, gt_xy, gt_valid, agents, *, pred_yaw=None, gt_yaw=None, gt_times_s=None) -> dict:
        """Add a batch (arguments as :func:`open_loop_metrics`); returns its per-sample arrays."""
        return update_accumulators([self], pred_xy, gt_xy, gt_valid, agents, pred_yaw=pred_yaw, gt_yaw=gt_yaw,
                                   gt_times_s=gt_times_s)[0]

    def _accumulate(self, per: dict) -> dict:
        """Add the per-sample arrays of one chunk; returns them with ``used``."""
        conv = self.conventions
        valid = per["valid"]
        N, T = valid.shape
        full = valid.all(1)
        # a sample is used when it contributes to at least one value (the shortest horizon's step)
        # the number of leading valid steps: what a ``clip_horizon`` sample has
        have = np.argmin(np.concatenate([valid, np.zeros((N, 1), bool)], 1), axis=1)
        used_any = {"drop": full, "mask_and_count": np.ones(N, bool), "clip_horizon": have > 0,
                    "mask_and_exclude": valid[:, conv.steps_of(min(conv.horizons_s)) - 1]}[conv.invalid_policy]
        if "horizon_values" in per:   # the timestamp path: values per horizon, each with its own samples
            for tag, values in per["horizon_values"].items():
                for family, (value, used) in values.items():
                    self._add(f"{family}_{tag}", value, used)
            used_any = next(iter(per["horizon_values"].values()))["l2_at"][1]
            self.num_samples += N
            self.num_used += int(used_any.sum())
            self.num_gt_collisions += int(per["gt_box_collision"].any(1).sum())
            return {**{k: v for k, v in per.items() if k != "horizon_values"}, "used": used_any}
        l2 = np.where(valid, per["l2"], per["l2"].dtype.type(0))
        box = per["box_collision"].astype(np.float64)
        point = per["point_collision"].astype(np.float64)
        for h in conv.horizons_s:
            K = conv.steps_of(h)
            tag = f"{h:g}s"
            if conv.invalid_policy == "clip_horizon":
                self._add_clipped(tag, K, have, l2, box, point)
                continue
            if conv.invalid_policy == "drop":
                at = upto = full
            elif conv.invalid_policy == "mask_and_count":
                at = upto = np.ones(N, bool)
            else:
                at, upto = valid[:, K - 1], valid[:, :K].all(1)
            self._add(f"l2_at_{tag}", l2[:, K - 1], at)
            self._add(f"l2_avg_to_{tag}", l2[:, :K].mean(1), upto)
            self._add(f"collision_at_{tag}", box[:, K - 1], at)
            self._add(f"collision_avg_to_{tag}", box[:, :K].mean(1), upto)
            self._add(f"collision_any_to_{tag}", box[:, :K].max(1), upto)
            self._add(f"point_collision_at_{tag}", point[:, K - 1], at)
            self._add(f"point_collision_avg_to_{tag}", point[:, :K].mean(1), upto)
        self.num_samples += N
        self.num_used += int(used_any.sum())
        self.num_gt_collisions += int(per["gt_box_collision"].any(1).sum())
        return {**per, "used": used_any}

    def _add_clipped(self, tag: str, K: int, have: np.ndarray, l2, box, point) -> None:
        """``clip_horizon``: each sample's values over its first ``min(K, have)`` steps (samples with none skipped).

        The means over steps use the L2 array's own dtype, as the anchor's ``norm(...).mean()``.
        """
        per: dict[str, np.ndarray] = {k: np.zeros(len(have)) for k in
                                      ("l2_at", "l2_avg_to", "collision_at", "collision_avg_to",
                                       "collision_any_to", "point_collision_at", "point_collision_avg_to")}
        steps = np.minimum(have, K)
        for k in np.unique(steps[steps > 0]):
            rows = steps == k
            per["l2_at"][rows] = l2[rows, k - 1]
            per["l2_avg_to"][rows] = l2[rows, :k].mean(1)
            per["collision_at"][rows] = box[rows, k - 1]
            per["collision_avg_to"][rows] = box[rows, :k].mean(1)
            per["collision_any_to"][rows] = box[rows, :k].max(1)
            per["point_collision_at"][rows] = point[rows, k - 1]
            per["point_collision_avg_to"][rows] = point[rows, :k].mean(1)
        for family, values in per.items():
            self._add(f"{family}_{tag}", values, steps > 0)

    def merge(self, other: OpenLoopAccumulator) -> OpenLoopAccumulator:
        """Add ``other``'s sums and counts (same conventions only); returns ``self``."""
        if other.conventions != self.conventions:
            raise MetricError("cannot merge accumulators with different planning conventions")
        for k, v in other.sums.items():
            self.sums[k] = self.sums.get(k, 0) + v
            self.counts[k] = self.counts.get(k, 0) + other.counts[k]
        self.num_samples += other.num_samples
        self.num_used += other.num_used
        self.num_gt_collisions += other.num_gt_collisions
        return self

    def compute(self) -> dict:
        """The summary of every update so far (see :func:`open_loop_metrics`)."""
        conv = self.conventions
        out: dict = {}
        for k in sorted(self.sums):
            out[k] = exact_sum.mean(self.sums[k], self.counts[k])
        tags = [f"{h:g}s" for h in conv.horizons_s]
        for family in ("l2_at", "l2_avg_to", "collision_at", "collision_avg_to", "collision_any_to",
                       "point_collision_at", "point_collision_avg_to"):
            if f"{family}_{tags[0]}" not in out:   # a family the conventions do not compute (no point probe)
                continue
            out[f"{family}_avg"] = float(np.mean([out[f"{family}_{t}"] for t in tags])) if tags else float("nan")
        out["n"] = {k: self.counts[k] for k in sorted(self.counts)}
        out["num_samples"] = self.num_samples
        out["num_used"] = self.num_used
        out["num_gt_collisions"] = self.num_gt_collisions
        l2_key = "l2_at" if conv.l2_counting == "per_step" else "l2_avg_to"
        col_key = {"per_step": "collision_at", "average_to_t": "collision_avg_to",
                   "any_to_t": "collision_any_to"}[conv.collision_counting]
        reported = {}
        for h, t in zip(conv.horizons_s, tags, strict=True):
            reported[f"L2@{h:g}s"] = out[f"{l2_key}_{t}"]
        if conv.report_average:
            reported["L2@avg"] = out[f"{l2_key}_avg"]
        for h, t in zip(conv.horizons_s, tags, strict=True):
            reported[f"Col@{h:g}s"] = out[f"{col_key}_{t}"]
        if conv.report_average:
            reported["Col@avg"] = out[f"{col_key}_avg"]
        out["reported"] = reported
        out["reported_as"] = {"L2": l2_key, "Col": col_key}
        return out

    def state_dict(self) -> dict:
        """The exact sums, counts and conventions, as JSON-safe values."""
        return {"conventions": self.conventions.to_dict(), "sums": dict(self.sums), "counts": dict(self.counts),
                "num_samples": self.num_samples, "num_used": self.num_used,
                "num_gt_collisions": self.num_gt_collisions}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`."""
        self.conventions = PlanningConventions.from_dict(state["conventions"])
        self.sums = {k: int(v) for k, v in state["sums"].items()}
        self.counts = dict(state["counts"])
        self.num_samples = int(state["num_samples"])
        self.num_used = int(state["num_used"])
        self.num_gt_collisions = int(state["num_gt_collisions"])


def open_loop_metrics(pred_xy, gt_xy, gt_valid, agents, *, conventions="vatools", pred_yaw=None,
                      gt_yaw=None, gt_times_s=None) -> OpenLoopResult:
    """L2 and collision of predicted trajectories under ``conventions`` (a preset name or object).

    Returns:
        OpenLoopResult with ``per_sample`` (``l2``, ``box_collision``, ``point_collision``,
        ``gt_box_collision``, ``valid`` as ``(N, T)``; ``used (N,)``) and ``summary`` (``l2_at_1s`` …,
        ``l2_avg_to_*``, ``collision_at_*``, ``collision_avg_to_*``, ``collision_any_to_*``, their ``*_avg``,
        ``num_samples``, ``num_used``, ``num_gt_collisions`` and ``reported``: the preset's headline numbers
        ``L2@1s … L2@avg``, ``Col@1s … Col@avg``).

    Example:
        >>> import numpy as np
        >>> gt = np.cumsum(np.full((1, 6, 2), [2.0, 0.0]), axis=1)
        >>> none = {"xy": np.zeros((1, 0, 7, 2)), "yaw": np.zeros((1, 0, 7)), "size": np.zeros((1, 0, 2)),
        ...         "category": np.zeros((1, 0), object), "valid": np.zeros((1, 0, 7), bool)}
        >>> r = open_loop_metrics(gt + [0.0, 0.3], gt, None, none)
        >>> round(r.summary["l2_at_3s"], 6), r.summary["collision_any_to_3s"]
        (0.3, 0.0)
    """
    acc = OpenLoopAccumulator(conventions)
    per = acc.update(pred_xy, gt_xy, gt_valid, agents, pred_yaw=pred_yaw, gt_yaw=gt_yaw, gt_times_s=gt_times_s)
    return OpenLoopResult(per, acc.compute(), acc.conventions)


def open_loop_metrics_by_preset(pred_xy, gt_xy, gt_valid, agents, *, presets=PRESETS, pred_yaw=None,
                                gt_yaw=None, gt_times_s=None) -> dict[str, OpenLoopResult]:
    """:func:`open_loop_metrics` under several conventions at once, sharing the work they have in common.

    ``presets``: preset names or :class:`PlanningConventions` (keyed by their ``name``). Each result equals
    ``open_loop_metrics(..., conventions=preset)``.
    """
    accs = [OpenLoopAccumulator(p) for p in presets]
    pers = update_accumulators(accs, pred_xy, gt_xy, gt_valid, agents, pred_yaw=pred_yaw, gt_yaw=gt_yaw,
                               gt_times_s=gt_times_s)
    return {acc.conventions.name: OpenLoopResult(per, acc.compute(), acc.conventions)
            for acc, per in zip(accs, pers, strict=True)}
