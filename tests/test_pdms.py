"""PDMS v1: simulation, sub-scores on hand-made scenes, comfort filters, aggregation and NAVSIM CSVs.

The scenes are a straight road along +x: roadblock y in [-5.25, 5.25], the ego lane L0 (y in [-1.75, 1.75],
on route) and the lane L1 to its left (y in [1.75, 5.25], not on route); the centerline is y = 0. The ego
is nuPlan's Pacifica: 5.176 x 2.297 m, front bumper 4.049 m ahead of the rear axle, half width 1.1485 m.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import savgol_filter
from shapely.geometry import box

from vatools.metrics import pdms
from vatools.metrics.pdms.comfort import COMFORT_CHECKS, comfort_checks, comfort_signals
from vatools.metrics.pdms.navsim_csv import NavsimCsvError, navsim_csv, reaggregate
from vatools.metrics.pdms.simulation import HEADING, VX, X, Y, interpolate_trajectory, relative_to_absolute, simulate

ROAD = {"roadblock": [box(-60, -5.25, 400, 5.25)],
        "lane": {"L0": box(-60, -1.75, 400, 1.75), "L1": box(-60, 1.75, 400, 5.25)}}
CENTERLINE = np.stack([np.linspace(-60, 400, 200), np.zeros(200)], 1)


def frames(objects=()):
    """11 frames at 2 Hz; ``objects`` = (track, type, x(t), y(t), length, width, (vx, vy)) with x, y functions
    of time in seconds."""
    out = []
    for i in range(pdms.AGENT_FRAMES):
        t = i * 0.5
        rows = [(tid, kind, fx(t), fy(t), 0.0, length, width, v[0], v[1])
                for tid, kind, fx, fy, length, width, v in objects]
        cols = list(zip(*rows, strict=True)) if rows else [()] * 9
        out.append(pdms.AgentFrame(np.array(cols[0], dtype=object), np.array(cols[1], dtype=object),
                                   *(np.array(c, float) for c in cols[2:])))
    return out


def straight_plan(v, y=0.0):
    t = 0.5 * np.arange(1, 9)
    return np.stack([v * t, np.full(8, y), np.zeros(8)], 1)


def scene(v0=10.0, objects=(), y0=0.0, reference_plan=None, token="s"):
    init = np.array([0.0, y0, 0.0, v0, 0.0, 0.0, 0.0])
    ref = interpolate_trajectory(init, reference_plan if reference_plan is not None else straight_plan(v0))
    return pdms.PDMScene(token=token, initial_state=init, agents=frames(objects), map_polygons=ROAD,
                         route_lane_ids=["L0"], centerline=CENTERLINE, reference=ref)


# ------------------------------------------------------------------------------------------ simulation
def test_constant_velocity_straight_matches_the_analytic_rollout():
    # 10 m/s straight plan from a 10 m/s start: the velocity fit is exact (v0 = 10, a = 0), curvature 0, so the
    # tracker commands a = 0 and steering rate 0 and the bicycle model gives x = 10 t, y = 0, heading 0.
    init = np.array([3.0, -2.0, 0.0, 10.0, 0.0, 0.0, 0.0])
    states = simulate(interpolate_trajectory(init, straight_plan(10.0)), init)
    t = np.arange(41) * 0.1
    np.testing.assert_allclose(states[:, X], 3.0 + 10.0 * t, atol=1e-9)
    np.testing.assert_allclose(states[:, Y], -2.0, atol=1e-9)
    np.testing.assert_allclose(states[:, HEADING], 0.0, atol=1e-12)
    np.testing.assert_allclose(states[:, VX], 10.0, atol=1e-9)


def test_rotated_start_is_the_same_rollout_rotated():
    # the simulation is frame-equivariant: rotating the start pose rotates every simulated pose
    plan = np.array([[4.8, 0.1, 0.02], [9.5, 0.4, 0.05], [14.0, 0.9, 0.1], [18.4, 1.6, 0.15], [22.6, 2.5, 0.2],
                     [26.6, 3.6, 0.25], [30.4, 4.9, 0.3], [34.0, 6.4, 0.35]])
    a = np.array([0.0, 0.0, 0.0, 9.0, 0.0, 0.3, 0.0])
    b = np.array([0.0, 0.0, 2.0, 9.0, 0.0, 0.3, 0.0])
    sa, sb = (simulate(interpolate_trajectory(s, plan), s) for s in (a, b))
    c, s = np.cos(2.0), np.sin(2.0)
    np.testing.assert_allclose(sb[:, X], c * sa[:, X] - s * sa[:, Y], atol=1e-8)
    np.testing.assert_allclose(sb[:, Y], s * sa[:, X] + c * sa[:, Y], atol=1e-8)
    np.testing.assert_allclose(np.cos(sb[:, HEADING] - sa[:, HEADING] - 2.0), 1.0, atol=1e-10)
    assert np.abs(sa[-1, :2] - relative_to_absolute(a, plan[-1:])[0, :2]).max() < 1.5  # it tracks the plan


def test_interpolation_knots_ramps_and_heading_unwrap():
    init = np.array([1.0, 2.0, 3.1, 6.0, 0.5, 1.0, -0.4])
    plan = np.array([[3.0, 0.0, 0.1 * (k + 1)] for k in range(8)], np.float32)
    ref = interpolate_trajectory(init, plan)
    knots = relative_to_absolute(init, plan)
    np.testing.assert_allclose(ref[5, :2], knots[0, :2])            # 0.5 s is the first plan pose
    np.testing.assert_allclose(ref[2, :2], 0.6 * init[:2] + 0.4 * knots[0, :2])
    # velocities and accelerations ramp from the logged values to 0 at 0.5 s (plan knots carry zeros)
    np.testing.assert_allclose(ref[:6, 3], 6.0 * (1 - np.arange(6) / 5))
    np.testing.assert_allclose(ref[5:, 3:7], 0.0)
    # heading 3.1 -> 3.2 crosses pi: interpolation happens on the unwrapped angle, then wraps
    assert np.allclose(np.cos(ref[1, 2] - 3.12), 1.0)
    assert -np.pi < ref[:, 2].min() and ref[:, 2].max() <= np.pi


# ------------------------------------------------------------------------------------------ sub-scores
def test_rear_ending_the_lead_car_is_an_at_fault_collision():
    # lead car (4.5 x 2 m) centred 15 m ahead at 2 m/s; the ego plans 10 m/s straight on. Its front bumper
    # (4.049 + 10 t) reaches the lead's rear (15 - 2.25 + 2 t) at t ~ 1.09 s: an active front collision with
    # a moving vehicle -> NC = 0, and the score is 0 whatever the rest.
    lead = ("lead", "vehicle", lambda t: 15.0 + 2.0 * t, lambda t: 0.0, 4.5, 2.0, (2.0, 0.0))
    r = pdms.score_scene(scene(objects=[lead]), straight_plan(10.0))
    assert r.no_at_fault_collisions == 0.0 and r.score == 0.0
    assert (r.collision_type, r.collision_track, r.gate) == ("active_front", "lead", "no_at_fault_collisions")
    assert 10 <= r.collision_step <= 12
    assert r.time_to_collision_within_bound == 0.0 and r.ego_progress == 0.0  # EP masked by NC


def test_hitting_a_parked_car_is_a_stopped_track_collision():
    parked = ("parked", "vehicle", lambda t: 25.0, lambda t: 0.0, 4.5, 2.0, (0.0, 0.0))
    r = pdms.score_scene(scene(objects=[parked]), straight_plan(10.0))
    assert (r.no_at_fault_collisions, r.collision_type) == (0.0, "stopped_track")


def test_hitting_a_cone_scores_half():
    # a static object is always a stopped track: at fault, but 0.5 for non-agents. TTC sees it ahead -> 0.
    # The reference takes the same path, so both masked progresses are 40 m * 0.5 = 20 m > 5 m -> EP = 1;
    # PDMS = 0.5 * (5 * 1 + 5 * 0 + 2 * 1) / 12 = 7 / 24.
    cone = ("cone", "traffic_cone", lambda t: 20.0, lambda t: 0.0, 0.5, 0.5, (0.0, 0.0))
    r = pdms.score_scene(scene(objects=[cone]), straight_plan(10.0))
    assert r.no_at_fault_collisions == 0.5 and r.collision_type == "stopped_track"
    assert r.time_to_collision_within_bound == 0.0 and r.comfort == 1.0 and r.ego_progress == 1.0
    assert r.score == pytest.approx(7 / 24, abs=1e-12)


def test_swerving_off_road_fails_dac_and_progress():
    # 10 m/s forward while moving 12 m to the right: the corners leave the roadblock (y < -5.25)
    plan = straight_plan(10.0) + np.stack([np.zeros(8), -1.5 * np.arange(1, 9), np.zeros(8)], 1)
    plan[:, 2] = np.arctan2(-1.5, 5.0)
    r = pdms.score_scene(scene(), plan)
    assert r.drivable_area_compliance == 0.0 and r.ego_progress == 0.0 and r.score == 0.0
    assert r.gate == "drivable_area_compliance" and r.off_road_step is not None and r.off_road_step > 0


def test_standing_still_progress_follows_the_threshold_rule():
    still = np.zeros((8, 3))
    # (a) the reference stands still too: best masked progress 0 <= 5 m -> EP = 1 and every sub-score is 1.
    r = pdms.score_scene(scene(v0=0.0, reference_plan=still), still)
    assert (r.ego_progress, r.time_to_collision_within_bound, r.comfort, r.score) == (1.0, 1.0, 1.0, 1.0)
    # (b) the reference drives 40 m: EP = 0 / 40 = 0 -> PDMS = (5 * 0 + 5 + 2) / 12.
    r = pdms.score_scene(scene(v0=0.0, reference_plan=straight_plan(10.0)), still)
    assert r.ego_progress == 0.0 and r.score == pytest.approx(7 / 12)
    # (c) the reference creeps ~3 m: below v1.1's 5 m threshold EP = 1, above v1.0's 0.1 m EP = 0
    creep = scene(v0=0.0, reference_plan=straight_plan(0.75))
    v11 = pdms.score_scene(creep, still, protocol="navsim_v1.1")
    v10 = pdms.score_scene(creep, still, protocol="navsim_v1.0")
    assert 0.1 < v11.reference_progress_m < 5.0
    assert (v11.ego_progress, v10.ego_progress) == (1.0, 0.0)


def test_a_jerky_zig_zag_is_uncomfortable():
    # stop-and-go steps of 1 m and 9 m per 0.5 s (2 and 18 m/s) with +-1 m lateral swings. Comfort is judged
    # on the tracked rollout: the tracker (terminal-cost LQR, heading weight 10) smooths the lateral swings
    # to yaw rates far below 0.95 rad/s, but the speed changes need |a| > 4 m/s^2 -> the lon. acceleration
    # check fails and C = 0.
    plan = np.zeros((8, 3))
    plan[:, 0] = np.cumsum(np.where(np.arange(8) % 2 == 0, 1.0, 9.0))
    plan[:, 1] = np.where(np.arange(8) % 2 == 0, 1.0, -1.0)
    r = pdms.score_scene(scene(), plan)
    assert r.comfort == 0.0 and "lon_acceleration" in r.comfort_failed
    straight = pdms.score_scene(scene(), straight_plan(10.0))
    assert straight.comfort == 1.0 and straight.score == 1.0


def _side_by_side(y0):
    # a car 2 m to the left of the ego centre line, 2 m wide, at the ego's speed: boxes overlap by 0.15 m
    # laterally (1.1485 + 1.0 > 2.0) from t = 0; its centroid is ~54 deg off the ego heading (neither ahead
    # nor behind) and the ego's front edge (x = 4.049) does not reach it: an active lateral contact.
    x0 = 1.461
    car = ("side", "vehicle", lambda t: x0 + 10.0 * t, lambda t: y0 + 2.0, 4.5, 2.0, (10.0, 0.0))
    return scene(objects=[car], y0=y0)


def test_lateral_contact_in_own_lane_is_not_at_fault_but_across_lanes_it_is():
    own = pdms.score_scene(_side_by_side(0.0), straight_plan(10.0))
    assert own.no_at_fault_collisions == 1.0 and own.time_to_collision_within_bound == 1.0
    # centred on the lane boundary y = 1.75 the ego touches L0 and L1 and neither holds all corners
    across = pdms.score_scene(_side_by_side(1.75), straight_plan(10.0))
    assert (across.no_at_fault_collisions, across.collision_type) == (0.0, "active_lateral")


def test_being_rear_ended_or_hit_while_stopped_is_not_at_fault():
    # a car 8 m behind at 15 m/s catches up with the 5 m/s ego: its centroid is 180 deg off -> active rear
    chaser = ("chaser", "vehicle", lambda t: -8.0 + 15.0 * t, lambda t: 0.0, 4.5, 2.0, (15.0, 0.0))
    r = pdms.score_scene(scene(v0=5.0, objects=[chaser]), straight_plan(5.0))
    assert r.no_at_fault_collisions == 1.0
    # NAVSIM's TTC quirk: the angle test compares the object's centroid at t + k with the ego's rear axle at
    # t; the logged chaser (not reactive) drives through the ego and sits ahead of the t = 0 rear axle at
    # 0.9 s (-8 + 13.5 = 5.5 m) while overlapping the projected ego box -> a TTC violation at step 0.
    assert r.time_to_collision_within_bound == 0.0 and r.ttc_step == 0
    # a car drives into the standing ego: stopped ego -> not at fault; TTC skips a standing ego
    still = np.zeros((8, 3))
    oncoming = ("onc", "vehicle", lambda t: 20.0 - 6.0 * t, lambda t: 0.0, 4.5, 2.0, (-6.0, 0.0))
    r = pdms.score_scene(scene(v0=0.0, objects=[oncoming], reference_plan=still), still)
    assert r.no_at_fault_collisions == 1.0 and r.time_to_collision_within_bound == 1.0


def test_collision_type_classification():
    from shapely.geometry import Polygon

    from vatools.metrics.pdms.simulation import ego_corners
    moving = np.array([0, 0, 0, 5.0, 0, 0, 0, 0, 0, 0, 0])
    corners = ego_corners(moving)
    front = box(4.0, -0.5, 6.0, 0.5)          # crosses the front edge x = 4.049
    rear = box(-3.0, -0.5, -0.5, 0.5)         # centroid behind the rear axle
    side = Polygon([(0.5, 1.0), (3.0, 1.0), (3.0, 3.0), (0.5, 3.0)])
    assert pdms.collision_type(moving, corners, front, False) == "active_front"
    assert pdms.collision_type(moving, corners, rear, False) == "active_rear"
    assert pdms.collision_type(moving, corners, side, False) == "active_lateral"
    assert pdms.collision_type(moving, corners, side, True) == "stopped_track"
    standing = moving.copy()
    standing[VX] = 0.04                        # <= 0.05 m/s counts as stopped
    assert pdms.collision_type(standing, corners, front, False) == "stopped_ego"


def test_agent_interpolation_presence_and_single_observations():
    out = []
    for i in range(pdms.AGENT_FRAMES):
        ids, kinds, xs = ["always"], ["vehicle"], [float(i)]
        if 2 <= i <= 4:
            ids.append("middle"), kinds.append("pedestrian"), xs.append(10.0 + i)
        if i == 6:
            ids.append("once"), kinds.append("barrier"), xs.append(30.0)
        n = len(ids)
        out.append(dict(track_ids=ids, types=kinds, x=xs, y=[0.0] * n, yaw=[3.0 + 0.1 * i] * n, length=[1.0] * n,
                        width=[1.0] * n, vx=[0.0] * n, vy=[0.0] * n))
    obs = pdms.interpolate_agents(out)
    ids = list(obs.tokens)
    a, m, o = ids.index("always"), ids.index("middle"), ids.index("once")
    assert obs.present[:, a].all() and obs.present[:, o].all()       # seen once -> present at all 51 steps
    assert np.flatnonzero(obs.present[:, m]).tolist() == list(range(10, 21))  # 1.0 s ... 2.0 s only
    assert obs.boxes[3, a, 0] == pytest.approx(0.6)                 # linear: frame 0 -> 1 at 0.3 s
    assert obs.boxes[50, o, 0] == 30.0
    # heading 3.0 + 0.1 i crosses pi at ~1.4 s: unwrapped interpolation stays on the short arc
    assert np.allclose(np.cos(obs.boxes[:, a, 2] - (3.0 + 0.02 * np.arange(51))), 1.0)
    assert obs.stopped[o] and not obs.is_agent[o] and obs.is_agent[a]


def _per_track_interpolation(frames):
    """The definition, track by track with np.interp (the former implementation): (ids, boxes, present, ...)."""
    from vatools.metrics.pdms.scene import AGENT_TYPES, STOPPED_TRACK_SPEED, wrap

    tracks, first, velocity0 = {}, {}, {}
    for i, f in enumerate(frames):
        for j in range(len(f["track_ids"])):
            tid = str(f["track_ids"][j])
            tracks.setdefault(tid, []).append((i * 0.5, float(f["x"][j]), float(f["y"][j]), float(f["yaw"][j])))
            if i == 0:
                velocity0[tid] = (float(f["vx"][j]), float(f["vy"][j]))
            if tid not in first:
                first[tid] = (str(f["types"][j]), float(f["length"][j]), float(f["width"][j]),
                              float(np.hypot(f["vx"][j], f["vy"][j])))
    ids = list(tracks)
    t = np.arange(51) * 0.1
    boxes, present = np.zeros((51, len(ids), 5)), np.zeros((51, len(ids)), bool)
    for a, tid in enumerate(ids):
        obs = np.array(sorted(tracks[tid]))
        boxes[:, a, 3], boxes[:, a, 4] = first[tid][1], first[tid][2]
        if len(obs) == 1:
            boxes[:, a, :3] = obs[0, 1:]
            present[:, a] = True
            continue
        boxes[:, a, 0] = np.interp(t, obs[:, 0], obs[:, 1])
        boxes[:, a, 1] = np.interp(t, obs[:, 0], obs[:, 2])
        boxes[:, a, 2] = wrap(np.interp(t, obs[:, 0], np.unwrap(obs[:, 3])))
        present[:, a] = (t >= obs[0, 0] - 1e-9) & (t <= obs[-1, 0] + 1e-9)
    types = np.array([first[i][0] for i in ids], dtype=object)
    is_agent = np.isin(types, AGENT_TYPES)
    stopped = ~is_agent | (np.array([first[i][3] for i in ids]) <= STOPPED_TRACK_SPEED)
    v0 = np.array([velocity0.get(i, (np.nan, np.nan)) for i in ids], np.float64).reshape(-1, 2)
    return ids, boxes, present, types, is_agent, stopped, v0


@pytest.mark.parametrize("seed", range(6))
def test_vectorised_interpolation_equals_np_interp_per_track(seed):
    # random tracks with gaps, late starts, early ends, single sightings and headings across ±pi:
    # every box, flag and velocity must be bit-identical to the per-track definition
    rng = np.random.default_rng(seed)
    A = 40
    kinds = rng.choice(pdms.OBJECT_TYPES, A)
    frames = []
    for _ in range(pdms.AGENT_FRAMES):
        here = [a for a in range(A) if rng.random() < 0.7 or a % 7 == 0]
        rng.shuffle(here)
        n = len(here)
        frames.append(dict(track_ids=[f"t{a}" for a in here], types=[kinds[a] for a in here],
                           x=list(rng.normal(0, 30, n)), y=list(rng.normal(0, 30, n)),
                           yaw=list(rng.uniform(-4, 4, n)), length=list(rng.uniform(0.5, 6, n)),
                           width=list(rng.uniform(0.5, 2.5, n)), vx=list(rng.normal(0, 0.1, n)),
                           vy=list(rng.normal(0, 3, n))))
    ids, boxes, present, types, is_agent, stopped, v0 = _per_track_interpolation(frames)
    obs = pdms.interpolate_agents(frames)
    assert list(obs.tokens) == ids
    assert np.array_equal(obs.boxes, boxes) and np.array_equal(obs.present, present)
    assert list(obs.types) == list(types)
    assert np.array_equal(obs.is_agent, is_agent) and np.array_equal(obs.stopped, stopped)
    assert np.array_equal(obs.velocity0, v0, equal_nan=True)


# ------------------------------------------------------------------------------------------ comfort
def test_comfort_signals_match_scipy_with_the_effective_windows():
    rng = np.random.default_rng(0)
    states = np.zeros((3, 41, 11))
    states[..., 5] = np.cumsum(rng.normal(0, 0.3, (3, 41)), -1)          # ax
    states[..., 6] = rng.normal(0, 0.2, (3, 41))                         # ay
    states[..., 2] = np.cumsum(rng.normal(0, 0.05, (3, 41)), -1) + 3.0   # heading, crosses pi
    states[..., 2] = np.angle(np.exp(1j * states[..., 2]))
    sig = comfort_signals(states)
    heading = np.unwrap(states[..., 2], axis=-1)                         # equal to NAVSIM's unwrap for small steps

    def r(x):
        return np.round(x, 8)

    np.testing.assert_array_equal(sig["lon_acceleration"], r(savgol_filter(states[..., 5], 41, 2, axis=-1)))
    np.testing.assert_array_equal(sig["lon_jerk"], r(savgol_filter(r(savgol_filter(states[..., 5], 8, 2, axis=-1)),
                                                                   41, 2, deriv=1, delta=0.1, axis=-1)))
    mag = np.hypot(states[..., 5], states[..., 6])
    np.testing.assert_array_equal(sig["jerk_magnitude"], r(savgol_filter(r(savgol_filter(mag, 8, 2, axis=-1)), 41, 2,
                                                                         deriv=1, delta=0.1, axis=-1)))
    np.testing.assert_allclose(sig["yaw_rate"], r(savgol_filter(heading, 5, 2, deriv=1, delta=0.1, axis=-1)),
                               atol=1e-8)
    np.testing.assert_allclose(sig["yaw_acceleration"], r(savgol_filter(heading, 5, 3, deriv=2, delta=0.1, axis=-1)),
                               atol=1e-7)


def test_yaw_rate_uses_the_short_window():
    # a 0.3 s heading ramp of 0.36 rad (1.2 rad/s): window 5 sees the peak above 0.95 rad/s, window 41 would
    # smooth it to far below -> the check fails only with NAVSIM's effective window of 5.
    states = np.zeros((41, 11))
    states[:, 2] = np.clip((np.arange(41) - 20) * 0.12, 0, 0.36)
    assert np.abs(savgol_filter(states[:, 2], 41, 2, deriv=1, delta=0.1)).max() < 0.95
    checks = comfort_checks(states)
    assert not checks[COMFORT_CHECKS.index("yaw_rate")] and checks[COMFORT_CHECKS.index("lon_acceleration")]


def test_short_horizons_clamp_the_windows():
    states = np.zeros((7, 11))
    assert comfort_checks(states).all()   # window 8 > 7 samples would raise in scipy without the clamp


# ------------------------------------------------------------------------------------------ aggregation
NAVSIM_CSV = """\
,token,valid,no_at_fault_collisions,drivable_area_compliance,ego_progress,time_to_collision_within_bound,comfort,driving_direction_compliance,score
0,a,True,1.0,1.0,0.25,1.0,1.0,1.0,0.6875
1,b,True,0.0,1.0,0.0,0.0,1.0,1.0,0.0
2,c,True,0.5,1.0,0.5,0.0,1.0,1.0,0.1875
3,d,False,,,,,,,
4,average,False,0.5,1.0,0.25,0.3333333333333333,1.0,1.0,0.2916666666666667
"""
# a: 1 * 1 * (5 * 0.25 + 5 + 2) / 12 = 0.6875; b: NC = 0 -> 0; c: 0.5 * (2.5 + 0 + 2) / 12 = 0.1875.
# Means over the valid rows a, b, c: NC 1.5 / 3 = 0.5, EP 0.75 / 3 = 0.25, TTC 1 / 3, score 0.875 / 3; row d
# (failed) is excluded from numerator and denominator, and the average row's valid is all(valid) = False.


def test_reaggregating_a_navsim_csv_reproduces_its_average_row(tmp_path):
    path = tmp_path / "navsim.csv"
    path.write_text(NAVSIM_CSV)
    with pytest.raises(NavsimCsvError, match="1 failed"):
        reaggregate(path)
    out = reaggregate(path, allow_missing=True)
    assert out["average_mismatch"] == {} and out["score_formula_violations"] == []
    assert out["failed_tokens"] == ["d"] and out["n_scored"] == 3
    assert out["metrics"]["score"] == 0.875 / 3 and out["metrics"]["time_to_collision_within_bound"] == 1 / 3
    tampered = tmp_path / "tampered.csv"
    tampered.write_text(NAVSIM_CSV.replace("0.2916666666666667", "0.2917"))
    assert set(reaggregate(tampered, allow_missing=True)["average_mismatch"]) == {"score"}


def test_cli_pdms_aggregate(tmp_path, capsys):
    from vatools.cli import main
    path = tmp_path / "navsim.csv"
    path.write_text(NAVSIM_CSV)
    assert main(["pdms-aggregate", str(path), "--allow-missing"]) == 0
    assert "matches" in capsys.readouterr().out
    path.write_text(NAVSIM_CSV.replace("4,average,False,0.5", "4,average,False,0.6"))
    assert main(["pdms-aggregate", str(path), "--allow-missing"]) == 1


def test_written_csv_round_trips_and_aggregate_is_strict(tmp_path):
    results = [pdms.score_scene(scene(token="ok"), straight_plan(10.0)),
               pdms.PDMSResult(token="bad", valid=False, error="boom")]
    with pytest.raises(ValueError, match="1 failed"):
        pdms.aggregate(results)
    agg = pdms.aggregate(results, allow_missing=True, expected=["ok", "bad", "gone"])
    assert agg["failed_tokens"] == ["bad"] and agg["missing_tokens"] == ["gone"] and agg["n_scored"] == 1
    path = tmp_path / "out.csv"
    path.write_text(navsim_csv(results))
    again = reaggregate(path, allow_missing=True)
    assert again["average_mismatch"] == {} and again["metrics"]["score"] == results[0].score == 1.0


# ------------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("plan, message", [
    (np.full((8, 3), np.nan), "non-finite"),
    (np.zeros((7, 3)), "8 poses"),
])
def test_bad_plans_name_the_scene(plan, message):
    with pytest.raises(ValueError, match=f"scene 'tok-1'.*{message}"):
        pdms.score_scene(scene(token="tok-1"), plan)


def test_empty_map_and_skip_mode():
    bad = scene(token="no-map")
    bad.map_polygons = {}
    with pytest.raises(ValueError, match="scene 'no-map'.*no drivable polygons"):
        pdms.score_scene(bad, straight_plan(10.0))
    out = pdms.score_scenes([bad, scene(token="fine")], [straight_plan(10.0)] * 2, on_error="skip")
    assert not out[0].valid and "no drivable" in out[0].error and out[1].valid


def test_batched_scoring_equals_scene_by_scene():
    lead = ("lead", "vehicle", lambda t: 30.0 + 5.0 * t, lambda t: 0.0, 4.5, 2.0, (5.0, 0.0))
    scenes = [scene(token=f"s{i}", v0=v, objects=[lead] if i % 2 else []) for i, v in enumerate([4.0, 8.0, 12.0])]
    plans = [straight_plan(v) for v in (4.0, 8.0, 12.0)]
    batched = pdms.score_scenes(scenes, plans)
    single = [pdms.score_scene(s, p) for s, p in zip(scenes, plans, strict=True)]
    for a, b in zip(batched, single, strict=True):
        assert a.row() == b.row()


# ------------------------------------------------------------------------------------------ synthetic
def test_pdm_closed_reference_and_synthetic_pdms():
    from vatools.synthetic.pdms_scenes import pdm_scenes
    from vatools.synthetic.samples import scene_samples
    from vatools.synthetic.world import make_scene

    world = make_scene(0, 6)                     # a straight-road scene with a lead car
    scenes = pdm_scenes(world)
    samples = {s.token: s for s in scene_samples(world)}
    assert len(scenes) == 8 and set(scenes) <= set(samples)   # anchors with 5 s of future
    tokens = sorted(scenes)
    gt = pdms.score_scenes([scenes[t] for t in tokens], [samples[t].trajectory for t in tokens])
    assert all(s.reference is not None for s in scenes.values())   # computed once, kept on the scene
    # the logged ego drives in its lane without hitting anything; PDM-Closed gives a comparable progress
    assert all(r.no_at_fault_collisions == 1.0 and r.drivable_area_compliance == 1.0 for r in gt)
    assert np.mean([r.score for r in gt]) > 0.9
    assert all(0.5 < r.progress_m / r.reference_progress_m < 2.0 for r in gt)
    # a plan that stops dead brakes hard from the logged speed: less progress, lower scores
    still = pdms.score_scenes([scenes[t] for t in tokens], [np.zeros((8, 3))] * len(tokens))
    assert all(s.ego_progress < 0.5 and s.score < g.score for s, g in zip(still, gt, strict=True))


def test_batches_do_not_change_a_score(monkeypatch):
    # scenes are prepared and simulated in batches (memory bounded by the batch): any batch size gives the
    # very same results
    import vatools.metrics.pdms.batch as batch
    from vatools.synthetic.pdms_scenes import pdm_scenes
    from vatools.synthetic.samples import scene_samples
    from vatools.synthetic.world import make_scene

    scenes, plans = [], []
    for index in range(3):
        world = make_scene(0, index)
        samples = {s.token: s for s in scene_samples(world)}
        for token, scene in pdm_scenes(world).items():
            scenes.append(scene)
            plans.append(samples[token].trajectory)
    whole = [r.row() for r in pdms.score_scenes(scenes, plans)]
    monkeypatch.setattr(batch, "BATCH", 5)
    assert [r.row() for r in pdms.score_scenes(scenes, plans)] == whole


def _v2_row(nc, dac, ddc, tlc, ep, ttc, lk, hc, ec):
    # EPDMS = NC·DAC·DDC·TLC·(5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16, or without EC / 14
    weighted = (5 * ep + 5 * ttc + 2 * lk + 2 * hc + (0 if ec != ec else 2 * ec)) / (14 if ec != ec else 16)
    return [nc, dac, ddc, tlc, ep, ttc, lk, hc, ec, nc * dac * ddc * tlc * weighted]


def _cell(v):
    return "" if v != v else repr(float(v))


def test_navsim_v2_one_stage_csv_reaggregates_exactly(tmp_path, capsys):
    from vatools.cli import main
    from vatools.metrics.pdms.navsim_csv import LAYOUTS, V2_WEIGHTS, csv_layout, reaggregate_v2

    nan = float("nan")
    rows = {"a": _v2_row(1, 1, 1, 1, 0.8, 1, 1, 1, 1.0),       # all fine: (4 + 5 + 2 + 2 + 2) / 16 = 0.9375
            "b": _v2_row(1, 1, 0.5, 1, 0.6, 0, 1, 1, nan),     # no predecessor: EC dropped, 0.5 · (3 + 0 + 4) / 14
            "c": _v2_row(0, 1, 1, 1, 1, 1, 1, 1, 0.0)}         # an at-fault collision: 0
    assert rows["a"][-1] == pytest.approx(0.9375) and rows["b"][-1] == pytest.approx(0.25) and rows["c"][-1] == 0
    header = ",".join(["", *LAYOUTS["v2_one_stage"]])
    lines = [header] + [f"{i},{t},True," + ",".join(_cell(v) for v in r) for i, (t, r) in enumerate(rows.items())]
    # NAVSIM's average_all_frames: column means with NaN skipped (EC over a and c only)
    cols = list(zip(*rows.values(), strict=True))
    avg = [float(np.nanmean(c)) for c in cols]
    lines.append("3,average_all_frames,True," + ",".join(_cell(v) for v in avg))
    path = tmp_path / "v2.csv"
    path.write_text("\n".join(lines) + "\n")
    assert csv_layout(path) == "v2_one_stage"
    out = reaggregate_v2(path)
    assert not out["average_mismatch"] and not out["score_formula_violations"]
    assert out["metrics"]["two_frame_extended_comfort"] == 0.5 and out["metrics"]["score"] == pytest.approx(
        (0.9375 + 0.25) / 3)
    assert pdms.epdms(dict(zip(LAYOUTS["v2_one_stage"][2:], rows["b"], strict=True)), V2_WEIGHTS) == pytest.approx(0.25)
    assert main(["pdms-aggregate", str(path)]) == 0
    assert "average_all_frames row matches" in capsys.readouterr().out
    # a wrong average row is a finding (exit 1); a v1 "average" row in a v2 file is refused
    path.write_text("\n".join(lines[:-1] + [lines[-1].replace(_cell(avg[-1]), "0.5")]) + "\n")
    assert main(["pdms-aggregate", str(path)]) == 1
    path.write_text("\n".join(lines[:-1] + [lines[-1].replace("average_all_frames", "average")]) + "\n")
    assert main(["pdms-aggregate", str(path)]) == 2
    assert "v1 and v2 rows or layouts mixed" in capsys.readouterr().err


def test_navsim_v2_two_stage_csv_checks_stage_one(tmp_path):
    from vatools.metrics.pdms.navsim_csv import LAYOUTS, reaggregate_v2

    nan = float("nan")
    empty = [nan] * 9
    one = _v2_row(1, 1, 1, 1, 0.8, 1, 1, 1, 1.0)               # an original frame (stage one): 0.9375
    prev = _v2_row(1, 1, 1, 1, 1.0, 1, 1, 0, 1.0)              # its predecessor: (5 + 5 + 2 + 0 + 2) / 16
    two = _v2_row(1, 0, 1, 1, 0.5, 1, 1, 1, nan)               # a synthetic follow-up (stage two), off-road: 0
    header = ",".join(["", *LAYOUTS["v2_two_stage"]])
    body = ["0,orig,True," + ",".join(_cell(v) for v in one[:9] + empty) + f",{one[-1]!r}",
            "1,prev,True," + ",".join(_cell(v) for v in prev[:9] + empty) + f",{prev[-1]!r}",
            "2,syn,True," + ",".join(_cell(v) for v in empty + two[:9]) + f",{float(two[-1])!r}"]
    stage_one = [float(np.mean([a, b])) for a, b in zip(one[:9], prev[:9], strict=True)]
    summaries = ["3,extended_pdm_score_stage_one,True," + ",".join(_cell(v) for v in stage_one + empty)
                 + f",{(one[-1] + prev[-1]) / 2!r}",
                 "4,extended_pdm_score_stage_two,True," + ",".join(_cell(v) for v in empty + two[:9]) + ",0.0",
                 "5,extended_pdm_score_combined,True," + ",".join(_cell(v) for v in stage_one + two[:9]) + ",0.0"]
    path = tmp_path / "v2_two.csv"
    path.write_text("\n".join([header, *body, *summaries]) + "\n")
    out = reaggregate_v2(path)
    assert out["layout"] == "v2_two_stage" and not out["average_mismatch"] and not out["score_formula_violations"]
    assert out["summary_scores"]["extended_pdm_score_combined"] == 0.0
    assert out["metrics"]["history_comfort_stage_one"] == 0.5
    assert out["metrics"]["drivable_area_compliance_stage_two"] == 0
