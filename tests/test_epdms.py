"""NAVSIM v2 (EPDMS): traffic lights, lane keeping, history and two-frame comfort, the v2 DDC and EP, the human
filter, EC injection and the one- and two-stage aggregations, on hand-made scenes with hand-derived values.

The road is test_pdms's: a straight road along +x, roadblock y in [-5.25, 5.25], the ego lane y in
[-1.75, 1.75], the lane to its left y in [1.75, 5.25] (off route), centerline y = 0. Here the ego lane is cut at
x = 30 and 60 into L0 | lane connector C0 | L2, all on the route. The ego (nuPlan's Pacifica) has its front
bumper 4.049 m ahead of the rear axle, its centre 1.461 m ahead; a constant 10 m/s straight plan from a
10 m/s start simulates exactly to x = 10 t (test_pdms' analytic rollout), so the front bumper is at
4.049 + 10 t and the centre at 1.461 + 10 t.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import box
from test_pdms import CENTERLINE, frames, straight_plan

from vatools.errors import ConfigError
from vatools.metrics import pdms
from vatools.metrics.pdms.comfort import comfort_signals, extended_comfort, extended_comfort_rms
from vatools.metrics.pdms.navsim_csv import navsim_csv, reaggregate_v2
from vatools.metrics.pdms.simulation import AX, REAR_AXLE_TO_CENTER_M, interpolate_trajectory

V2 = "navsim_v2_one_stage"
LANES = {"roadblock": [box(-60, -5.25, 400, 5.25)],
         "lane": {"L0": box(-60, -1.75, 30, 1.75), "L1": box(-60, 1.75, 400, 5.25), "L2": box(60, -1.75, 400, 1.75)},
         "lane_connector": {"C0": box(30, -1.75, 60, 1.75)}}
ROUTE = ["L0", "C0", "L2"]


def scene(*, y0=0.0, objects=(), lights=None, human=None, past=None, previous=None, token="s", x0=0.0,
          map_polygons=None):
    init = np.array([x0, y0, 0.0, 10.0, 0.0, 0.0, 0.0])
    return pdms.PDMScene(token=token, initial_state=init, agents=frames(objects),
                         map_polygons=map_polygons or LANES, route_lane_ids=ROUTE, centerline=CENTERLINE,
                         reference=interpolate_trajectory(init, straight_plan(10.0)), traffic_lights=lights,
                         human_trajectory=human, human_past=past, previous_token=previous)


def red(frames_red, connector="C0"):
    """9 light frames (2 Hz, 0 ... 4 s): ``connector`` red in ``frames_red``, green otherwise."""
    return [{connector: k in frames_red} for k in range(9)]


# ------------------------------------------------------------------------------------------ TLC
def test_running_a_red_light_gives_tlc_zero_and_a_zero_score():
    # red at every frame: the front bumper reaches the connector (x = 30) when 4.049 + 10 t >= 30, first at
    # step 26 (t = 2.6 s, front at 30.049); TLC = 0 gates the EPDMS to 0
    r = pdms.score_scene(scene(lights=red(range(9))), straight_plan(10.0), protocol=V2)
    assert r.traffic_light_compliance == 0.0 and r.score == 0.0
    assert r.red_light_step == 26 and r.gate == "traffic_light_compliance"


def test_a_light_is_held_for_half_a_second_and_only_on_route_connectors_count():
    # frames 0-4 red = steps 0-24 (step k reads frame k // 5): the front is at 4.049 + 24 = 28.05 < 30 while
    # red -> TLC 1; frames 0-5 red = steps 0-29, the front passes 30 at step 26 -> TLC 0
    passed = pdms.score_scene(scene(lights=red(range(5))), straight_plan(10.0), protocol=V2)
    caught = pdms.score_scene(scene(lights=red(range(6))), straight_plan(10.0), protocol=V2)
    assert passed.traffic_light_compliance == 1.0 and caught.traffic_light_compliance == 0.0
    # a red connector off the route is someone else's light (NAVSIM's _get_traffic_light_geometries)
    off = scene(lights=red(range(9)))
    off.route_lane_ids = ["L0", "L2"]
    assert pdms.score_scene(off, straight_plan(10.0), protocol=V2).traffic_light_compliance == 1.0
    # v1 has no traffic lights: the same scene scores as without them
    v1 = pdms.score_scene(scene(lights=red(range(9))), straight_plan(10.0))
    assert v1.score == pdms.score_scene(scene(), straight_plan(10.0)).score and math.isnan(
        v1.traffic_light_compliance)


def test_a_red_on_route_connector_missing_from_the_map_is_an_error_naming_it():
    with pytest.raises(ValueError, match="'C9'.*lane_connector"):
        s = scene(lights=red(range(9), connector="C9"))
        s.route_lane_ids = ROUTE + ["C9"]
        pdms.score_scene(s, straight_plan(10.0), protocol=V2)


# ------------------------------------------------------------------------------------------ LK
def _drive(y):
    """(1, 41, 11) hand-made states: heading 0, 10 m/s, rear axle at x = 10 t and the given y per step."""
    s = np.zeros((1, 41, 11))
    s[0, :, 0] = 10.0 * 0.1 * np.arange(41)
    s[0, :, 1] = y
    s[0, :, 3] = 10.0
    return s


def _lane_keeping(y, intersections=()):
    polygons = {**LANES, "intersection": list(intersections)} if intersections else LANES
    area = pdms.AreaMap.build(polygons)
    obs = pdms.interpolate_agents(frames())
    sub = pdms.score_proposals(_drive(y), obs, area, ROUTE, CENTERLINE, pdms.load_pdms_protocol(V2))
    return sub["lk"][0], sub["lk_first"][0]


def test_lane_keeping_counts_20_consecutive_steps_off_the_centerline():
    # 0.6 m off for steps 5-29 (2.5 s, 25 steps) > 0.5 m: the run reaches 20 = ceil(2.0 / 0.1) at step 24
    drift = np.where((np.arange(41) >= 5) & (np.arange(41) <= 29), 0.6, 0.0)
    assert _lane_keeping(drift) == (0.0, 24)
    # 1.9 s off (steps 5-23, 19 steps) never reaches 20
    short = np.where((np.arange(41) >= 5) & (np.arange(41) <= 23), 0.6, 0.0)
    assert _lane_keeping(short) == (1.0, None)
    # 0.5 m exactly is not beyond the limit
    assert _lane_keeping(np.full(41, 0.5)) == (1.0, None)


def test_lane_keeping_skips_intersection_steps_without_resetting():
    drift = np.where((np.arange(41) >= 5) & (np.arange(41) <= 29), 0.6, 0.0)
    # the drift happens inside an intersection (centres x = 1.461 + t_k * 10 for steps 5-29 lie in x 5-32)
    assert _lane_keeping(drift, [box(5.0, -5.25, 32.0, 5.25)]) == (1.0, None)
    # an intersection over steps 10-19 only (centres x 11.461 ... 20.461): 5 steps before + 10 after = 15 < 20
    assert _lane_keeping(drift, [box(11.0, -5.25, 21.0, 5.25)]) == (1.0, None)
    # ... but over steps 10-13 only: 5 + 16 = 21 counted steps, the 20th at step 28 (skipped ones do not reset)
    assert _lane_keeping(drift, [box(11.0, -5.25, 14.5, 5.25)]) == (0.0, 28)


# ------------------------------------------------------------------------------------------ DDC v2
def test_v2_driving_direction_is_a_multiplier_and_ignores_intersections():
    # driving 3.5 m left, in the oncoming lane L1 (not on route), for 4 s: 10 m of oncoming progress per
    # second >= 6 m -> DDC 0. v1 reports it with weight 0; v2 multiplies it (and LK fails: 3.5 m off for
    # 41 steps), so the EPDMS is 0. Inside an intersection neither counts: DDC 1, LK 1, EPDMS 1 (EC NaN).
    plan = straight_plan(10.0)
    v1 = pdms.score_scene(scene(y0=3.5), plan)
    v2 = pdms.score_scene(scene(y0=3.5), plan, protocol=V2)
    assert v1.driving_direction_compliance == 0.0 and v1.score > 0.9
    assert v2.driving_direction_compliance == 0.0 and v2.lane_keeping == 0.0 and v2.score == 0.0
    junction = {**LANES, "intersection": [box(-60, -5.25, 400, 5.25)]}
    inside = pdms.score_scene(scene(y0=3.5, map_polygons=junction), plan, protocol=V2)
    assert inside.driving_direction_compliance == 1.0 and inside.lane_keeping == 1.0 and inside.score == 1.0


# ------------------------------------------------------------------------------------------ HC / comfort
def _past(ax=0.0):
    """The logged ego at -1.5, -1.0, -0.5, 0 s, driving at 10 m/s along y = 0 with acceleration ``ax``."""
    t = np.array([-1.5, -1.0, -0.5, 0.0])
    return np.stack([10.0 * t, np.zeros(4), np.zeros(4), np.full(4, 10.0), np.zeros(4), np.full(4, ax),
                     np.zeros(4)], 1)


def test_history_is_resampled_at_10_hz_without_its_last_sample():
    # NAVSIM samples arange(-1.5 s, 0 s, 0.1 s) = -1.5 ... -0.1 and drops the last: 14 states, -1.5 ... -0.2
    h = pdms.history_states(_past())
    assert h.shape == (14, 11)
    np.testing.assert_allclose(h[:, 0], 10.0 * (-1.5 + 0.1 * np.arange(14)), atol=1e-12)
    with pytest.raises(ValueError, match="human_past must be"):
        pdms.history_states(np.zeros((3, 7)))


def test_history_comfort_fails_after_a_hard_braking_past():
    # a past at ax = -6 m/s^2 (below -4.05): the v2 lon-acceleration SG window (8) reproduces the constant over
    # the 14 history steps, so the padded states fail lon_acceleration -> HC 0; EPDMS = (5 + 5 + 2 + 0) / 14
    smooth = pdms.score_scene(scene(past=_past(0.0)), straight_plan(10.0), protocol=V2)
    braking = pdms.score_scene(scene(past=_past(-6.0)), straight_plan(10.0), protocol=V2)
    assert smooth.history_comfort == 1.0 and smooth.score == 1.0
    assert braking.history_comfort == 0.0 and "lon_acceleration" in braking.comfort_failed
    assert braking.score == pytest.approx(12 / 14, abs=1e-15)
    # without a past NAVSIM skips the check: HC = 1
    assert pdms.score_scene(scene(), straight_plan(10.0), protocol=V2).history_comfort == 1.0


def test_v2_comfort_reads_the_longitudinal_acceleration_at_the_vehicle_centre():
    # turning at a constant yaw rate 0.5 rad/s, no angular acceleration, ax = ay = 0 at the rear axle:
    # get_acceleration_shifted adds d * (w^2 + alpha) = 1.461 * 0.25 to ax only; v1 reads the rear axle (0)
    s = np.zeros((1, 41, 11))
    s[0, :, 2] = 0.05 * np.arange(41)
    s[0, :, 9] = 0.5
    v1, v2 = comfort_signals(s, version=1), comfort_signals(s, version=2)
    np.testing.assert_allclose(v1["lon_acceleration"], 0.0, atol=1e-12)
    np.testing.assert_allclose(v2["lon_acceleration"], round(REAR_AXLE_TO_CENTER_M * 0.25, 8), atol=1e-12)
    np.testing.assert_allclose(v2["lat_acceleration"], 0.0, atol=1e-12)


def test_extended_comfort_bounds_the_rms_difference_of_two_frames():
    # the overlap of two frames 0.5 s apart: current[:-5] vs previous[5:]. Constant signals pass through the
    # SG filters unchanged, so the RMS difference of the acceleration magnitude is |a_cur - a_prev|.
    prev = np.zeros((41, 11))
    cur = np.zeros((41, 11))
    cur[:, AX] = 0.5
    assert extended_comfort(cur, prev, 5) and extended_comfort_rms(cur, prev, 5)["acceleration"] == \
        pytest.approx(0.5, abs=1e-12)
    cur[:, AX] = 2.0                      # RMS 2 > 0.7 m/s^2
    assert not extended_comfort(cur, prev, 5)
    # a jerky pair: over the 36 overlapping steps (t = 0 ... 3.5 s) one frame's acceleration is
    # 0.6 (t - 1.75): its magnitude differs from the other's by RMS 0.6 * sqrt((36^2 - 1) / 12) * 0.1 = 0.6233
    # (a little more where the SG window smooths the V at the sign change) <= 0.7, but its jerk is
    # +-0.6 m/s^3, RMS > 0.5
    cur[:, AX] = 0.6 * (0.1 * np.arange(41) - 1.75)
    rms = extended_comfort_rms(cur, prev, 5)
    assert 0.6 * math.sqrt((36 ** 2 - 1) / 12) * 0.1 <= rms["acceleration"] < 0.7
    assert rms["jerk"] > 0.5 and not extended_comfort(cur, prev, 5)
    assert extended_comfort(prev, prev, 5)


# ------------------------------------------------------------------------------------------ human filter
def test_the_human_filter_forgives_what_the_logged_human_fails_too():
    plan = straight_plan(10.0)
    # the logged human runs the red light as well: TLC is forgiven (set to 1) and recorded; then everything
    # else passes: EP = 1 (every masked progress is 0 <= 5 m), EPDMS = (5 + 5 + 2 + 2) / 14 = 1
    both = pdms.score_scene(scene(lights=red(range(9)), human=plan), plan, protocol=V2)
    assert both.forgiven == ("traffic_light_compliance",) and both.traffic_light_compliance == 1.0
    assert both.score == 1.0
    # a human who stops (all poses at the origin) never reaches the light: nothing forgiven, TLC 0, score 0
    stops = pdms.score_scene(scene(lights=red(range(9)), human=np.zeros((8, 3))), plan, protocol=V2)
    assert stops.forgiven == () and stops.score == 0.0
    # only exact zeros are forgiven: a cone at x = 20 gives agent and human NC = 0.5 (kept) and TTC = 0
    # (forgiven). EP: best masked progress 40 * 0.5 = 20 m > 5 m, EP = clip(40 / 20) = 1;
    # EPDMS = 0.5 * (5 + 5 + 2 + 2) / 14 = 0.5
    cone = ("cone", "traffic_cone", lambda t: 20.0, lambda t: 0.0, 0.5, 0.5, (0.0, 0.0))
    r = pdms.score_scene(scene(objects=[cone], human=plan), plan, protocol=V2)
    assert r.no_at_fault_collisions == 0.5 and r.forgiven == ("time_to_collision_within_bound",)
    assert r.ego_progress == 1.0 and r.score == pytest.approx(0.5, abs=1e-15)
    # without a human trajectory the filter is not applied (and says so)
    assert pdms.score_scene(scene(objects=[cone]), plan, protocol=V2).forgiven is None


# ------------------------------------------------------------------------------------------ EC and aggregation
def test_ec_is_injected_from_the_previous_frame_and_dropped_without_one():
    # frame b starts 0.5 s (5 m) after frame a on the same straight drive, with the same plan: the overlapping
    # simulated signals are identical, EC = 1 and b's EPDMS = (5 + 5 + 2 + 2 + 2) / 16 = 1. Frame a has no
    # scored predecessor: EC NaN, its weight dropped, (5 + 5 + 2 + 2) / 14 = 1.
    a, b = scene(token="a"), scene(token="b", x0=5.0, previous="a")
    plan = straight_plan(10.0)
    ra, rb = pdms.score_scenes([a, b], [plan, plan], protocol=V2)
    assert math.isnan(ra.two_frame_extended_comfort) and rb.two_frame_extended_comfort == 1.0
    assert ra.score == 1.0 and rb.score == 1.0 and ra.states is None
    # a plan that brakes hard in b differs from a's over the overlap: EC 0, EPDMS = (5 EP + 5 + 2 + 2) / 16
    rb2 = pdms.score_scenes([a, b], [plan, np.zeros((8, 3))], protocol=V2)[1]
    assert rb2.two_frame_extended_comfort == 0.0
    gate = (rb2.no_at_fault_collisions * rb2.drivable_area_compliance * rb2.driving_direction_compliance
            * rb2.traffic_light_compliance)
    assert rb2.score == pytest.approx(gate * (5 * rb2.ego_progress + 5 * rb2.time_to_collision_within_bound
                                              + 2 * rb2.lane_keeping + 2 * rb2.history_comfort) / 16, abs=1e-15)
    # two-stage pairs share the value: a gets b's EC too
    two = pdms.score_scenes([a, b], [plan, plan], protocol="navsim_v2")
    assert [r.two_frame_extended_comfort for r in two] == [1.0, 1.0]


def test_one_stage_accumulator_and_csv_skip_nan_ec():
    a, b = scene(token="a"), scene(token="b", x0=5.0, previous="a")
    plan = straight_plan(10.0)
    results = pdms.score_scenes([a, b], [plan, plan], protocol=V2)
    acc = pdms.PDMSAccumulator(V2)
    acc.update(results)
    out = acc.compute()["metrics"]
    assert out["two_frame_extended_comfort"] == 1.0 and acc.counts["two_frame_extended_comfort"] == 1
    assert out["score"] == 1.0 and "comfort" not in out


def test_synthetic_world_v2_csv_reaggregates_and_ec_follows_previous_tokens(tmp_path):
    from vatools.synthetic.pdms_scenes import pdm_scenes
    from vatools.synthetic.samples import scene_samples
    from vatools.synthetic.world import make_scene

    world = make_scene(0, 6)
    scenes = pdm_scenes(world)
    samples = {s.token: s for s in scene_samples(world)}
    tokens = sorted(scenes)
    results = pdms.score_scenes([scenes[t] for t in tokens], [samples[t].trajectory for t in tokens], protocol=V2)
    # the first anchor has no predecessor; every later one pairs with the anchor 0.5 s before it
    assert math.isnan(results[0].two_frame_extended_comfort)
    assert all(not math.isnan(r.two_frame_extended_comfort) for r in results[1:])
    assert all(r.forgiven is not None for r in results)           # the logged plan is the human's
    path = tmp_path / "v2.csv"
    path.write_text(navsim_csv(results, "v2_one_stage"))
    again = reaggregate_v2(path)
    assert not again["average_mismatch"] and not again["score_formula_violations"]
    acc = pdms.PDMSAccumulator(V2)
    acc.update(results)
    assert acc.compute()["metrics"]["score"] == pytest.approx(again["metrics"]["score"], abs=1e-15)


def _stage(token, score, start=None, end=None):
    r = pdms.PDMSResult(token, **{c: 1.0 for c in pdms.V2_RESULT_COLUMNS})
    r.score, r.start_point, r.plan_endpoint = score, start, end
    return r


def test_two_stage_aggregation_weights_follow_ups_by_distance():
    # mapping (o, p, [(n1, q1), (n2, q2)]). "Now" group: o's plan ends at (0, 0); n1 starts there (d = 0,
    # weight 1), n2 100 m away (weight e^-50000 ~ 0) -> stage two = 0.8, group = 1.0 * 0.8.
    # "Previous" group: p ends at (10, 0); q1 starts there (weight 1), q2 1 m off (weight e^(-1 / 0.2) = e^-5)
    # -> stage two = 0.6 / (1 + e^-5) (q2 scores 0), group = 0.5 * that. Combined = mean of the two groups.
    results = [_stage("o", 1.0, end=(0.0, 0.0)), _stage("p", 0.5, end=(10.0, 0.0)),
               _stage("n1", 0.8, start=(0.0, 0.0)), _stage("n2", 0.2, start=(100.0, 0.0)),
               _stage("q1", 0.6, start=(10.0, 0.0)), _stage("q2", 0.0, start=(10.0, 1.0))]
    out = pdms.aggregate_two_stage(results, [("o", "p", [("n1", "q1"), ("n2", "q2")])])
    prev_two = 0.6 / (1 + math.exp(-5))
    assert out["combined"]["score"] == pytest.approx((0.8 + 0.5 * prev_two) / 2, abs=1e-15)
    assert out["stage_one"]["score"] == pytest.approx(0.75, abs=1e-15)
    assert out["stage_two"]["score"] == pytest.approx((0.8 + prev_two) / 2, abs=1e-15)
    assert out["n_mappings"] == 1 and out["missing"] == []
    # every follow-up far away: the weights vanish and NAVSIM falls back to uniform weights
    far = [_stage("o", 1.0, end=(0.0, 0.0)), _stage("p", 1.0, end=(0.0, 0.0)),
           _stage("n1", 0.8, start=(90.0, 0.0)), _stage("n2", 0.2, start=(99.0, 0.0)),
           _stage("q1", 0.6, start=(90.0, 0.0)), _stage("q2", 0.0, start=(99.0, 0.0))]
    out = pdms.aggregate_two_stage(far, [("o", "p", [("n1", "q1"), ("n2", "q2")])])
    assert out["combined"]["score"] == pytest.approx((0.5 + 0.3) / 2, abs=1e-15)
    # a token without a result is left out of its group (NAVSIM selects with isin) and listed: q1 alone
    out = pdms.aggregate_two_stage(results[:-1], [("o", "p", [("n1", "q1"), ("n2", "q2")])])
    assert out["missing"] == ["q2"] and out["combined"]["score"] == pytest.approx(
        (0.8 + 0.5 * 0.6) / 2, abs=1e-15)


def test_the_two_stage_protocol_is_refused_where_no_loader_has_the_mapping():
    from vatools.families.pdms import PdmsOptions

    with pytest.raises(ConfigError, match="two-stage"):
        PdmsOptions("navsim_v2")


def test_the_family_pairs_frames_across_shards():
    # EC needs a frame's predecessor, which may land in another shard: merging the two halves of the samples
    # gives exactly the one-shard EPDMS, per token and on average
    from vatools.families.base import ScoringContext
    from vatools.families.pdms import PdmsFamily
    from vatools.schema import Prediction
    from vatools.synthetic.loader import SyntheticLoader

    loader = SyntheticLoader(scenes=3, seed=5)
    context = ScoringContext(loader)
    samples = [s for s in (loader.get(t) for t in loader.tokens()) if loader.pdm_scene(s.token) is not None]
    predictions = {s.token: Prediction(s.token, s.trajectory, dt_s=s.trajectory_dt_s) for s in samples}
    family = PdmsFamily({"protocol": V2})
    whole = family.merge([family.shard(context, samples, predictions)])
    half = len(samples) // 2
    split = family.merge([family.shard(context, samples[:half], predictions),
                          family.shard(context, samples[half:], predictions)])
    assert split.metrics["epdms"]["value"] == whole.metrics["epdms"]["value"]
    assert split.rows == whole.rows
    ec = [row["epdms_two_frame_extended_comfort"] for row in whole.rows.values()]
    assert sum(not math.isnan(v) for v in ec) > len(ec) // 2
    assert whole.metrics["epdms/two_frame_extended_comfort"]["n"] == sum(not math.isnan(v) for v in ec)


def test_the_unfiltered_protocol_forgives_nothing():
    # the same red-light run as above, logged human included: without the filter TLC stays 0
    plan = straight_plan(10.0)
    r = pdms.score_scene(scene(lights=red(range(9)), human=plan), plan, protocol="navsim_v2_one_stage_unfiltered")
    assert r.forgiven is None and r.traffic_light_compliance == 0.0 and r.score == 0.0
