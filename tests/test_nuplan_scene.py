"""PDMS scenes from logs + nuPlan maps, as NAVSIM's metric caching builds them (``vatools.loaders.nuplan_scene``).

End to end: the synthetic world written as logs + one nuPlan GPKG per scene scores as its direct scenes do.
Unit cases on a hand-made map check the route correction (each of NAVSIM's three fixes), the starting lane,
the Dijkstra centerline and the drivable map against expectations derived by hand from NAVSIM's code.
"""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import LineString, Polygon

from vatools.errors import DatasetError
from vatools.loaders.navsim import NavsimLoader
from vatools.loaders.nuplan_map import open_map, write_gpkg
from vatools.loaders.nuplan_scene import (
    RoadGraph,
    dijkstra,
    discrete_centerline,
    drivable_map,
    load_route,
    route_roadblock_correction,
    scene_map_record,
    starting_lane,
)
from vatools.metrics import pdms
from vatools.synthetic.export import write_navsim
from vatools.synthetic.nuplan_gpkg import navsim_centerline
from vatools.synthetic.samples import default_camera
from vatools.synthetic.world import make_scene


# ------------------------------------------------------------------------------------------ end to end
@pytest.fixture(scope="module")
def world(tmp_path_factory):
    # seed 0: scene 2 a curve, 3 a lane change, 7 a left turn, 28 a right turn
    scenes = [make_scene(0, i) for i in (2, 3, 7, 28)]
    assert [s.scenario for s in scenes] == ["curve", "lane_change", "junction_left", "junction_right"]
    root = write_navsim(scenes, tmp_path_factory.mktemp("navsim"), camera=default_camera(160, 96), render=False)
    direct = NavsimLoader(root, "mini", verify="none")
    maps = NavsimLoader(root, "mini", verify="none", maps_root=root / "maps")
    tokens = [t for t in direct.tokens() if direct.has_pdm_scene(t)]
    return scenes, direct, maps, tokens


@pytest.mark.parametrize("protocol", ["navsim_v1.1", "navsim_v2_one_stage"])
def test_pdms_from_logs_and_maps_equals_pdms_of_the_direct_scenes(world, protocol):
    _, direct, maps, tokens = world
    assert len(tokens) == 32 and all(maps.has_pdm_scene(t) for t in tokens)
    samples = [direct.get(t) for t in tokens]
    # the logged plan and a straight constant-velocity one
    plans = [s.trajectory for s in samples]
    plans += [np.stack([np.arange(1, 9) * 0.5 * np.hypot(*s.ego_velocity), np.zeros(8), np.zeros(8)], -1)
              for s in samples]
    a = pdms.score_scenes([direct.pdm_scene(t) for t in tokens] * 2, plans, protocol=protocol)
    b = pdms.score_scenes([maps.pdm_scene(t) for t in tokens] * 2, plans, protocol=protocol)
    columns = pdms.result_columns(pdms.load_pdms_protocol(protocol))
    for x, y in zip(a, b, strict=True):
        for c in columns:
            assert getattr(y, c) == pytest.approx(getattr(x, c), abs=1e-9, nan_ok=True), (x.token, c)
    assert len({round(r.score, 6) for r in a}) > 10          # the plans score differently: the check has reach


def test_the_map_record_follows_navsims_route_search(world):
    scenes, direct, maps, tokens = world
    by_log = {f"2026.01.01.00.00.00_syn_{s.name}": s for s in scenes}
    starts = set()
    for token in tokens:
        frames, cur, _ = maps._scenes[token]
        scene = by_log[frames[cur]["log_name"]]
        record = maps.map_record(token)
        # no correction is needed on this map: the logged route comes back as it is
        assert record["route_roadblock_ids"] == list(frames[cur]["roadblock_ids"])
        pose = maps._pose(frames[cur], token, "")
        np.testing.assert_allclose(record["centerline"], navsim_centerline(scene, pose), atol=1e-8)
        assert record["speed_limit_mps"] == pytest.approx(scene.speed_limit_mps)
        starts.add((scene.scenario, len(record["centerline"]) < len(scene.route.xy)))
    # the turns include frames whose starting lane is the turn itself (the centerline starts at the bend)
    assert ("junction_left", True) in starts and ("junction_right", True) in starts
    assert ("junction_left", False) in starts


def test_a_synthetic_map_reads_back_to_its_polygons_and_relations(world):
    from vatools.loaders.nuplan_map import find_map
    from vatools.synthetic.nuplan_gpkg import location, route_baselines, scene_layers

    scenes, direct, _, _ = world
    for scene in scenes:
        m = open_map(find_map(direct.root / "maps", location(scene)))
        layers, route = scene_layers(scene)
        baselines = route_baselines(scene)
        # each lane's polygon and baseline come back through WGS84 degrees to well below a micrometre
        lanes = [lane for lane in scene.lanes if lane.layer == "lane"]
        assert len(m.layer("lane")) == len(lanes)
        for feature, lane in zip(layers["lane"], lanes, strict=True):
            fid = str(feature["fid"])
            back = m.lane(fid)
            assert back["polygon"].equals_exact(feature["geometry"], 1e-9)
            assert back["roadblock"] == str(feature["lane_group_fid"])
            np.testing.assert_allclose(m.baseline_path(fid), baselines[lane.lane_id], atol=1e-9)
        if scene.scenario.startswith("junction"):
            (connector,) = m.layer("lane_connector").ids
            c = m.lane_connector(connector)
            main_fwd, cross_fwd = m.roadblock(route[0]), m.roadblock(route[2])
            assert c["exit_lane"] in main_fwd["lanes"] and c["entry_lane"] in cross_fwd["lanes"]
            assert m.roadblock_connector(route[1])["lane_connectors"] == [connector]
            assert main_fwd["outgoing"] == [route[1]] and cross_fwd["incoming"] == [route[1]]
        else:
            assert route == [str(layers["roadblock"][0]["fid"])] and not len(m.layer("lane_connector"))


def test_score_builds_the_scenes_from_the_maps(world, tmp_path, capsys):
    import json
    import pickle

    import navsim_pickles

    from vatools import score
    from vatools.cli import main

    _, direct, _, _ = world
    root = direct.root
    saved = navsim_pickles.install()      # NAVSIM's class paths, as a submission pickle names them
    try:
        sampling = navsim_pickles.TrajectorySampling()
        plans = {t: navsim_pickles.Trajectory(direct.targets(t).trajectory.astype(np.float32), sampling)
                 for t in direct.tokens()}
        path = tmp_path / "submission.pkl"
        path.write_bytes(pickle.dumps(plans))
    finally:
        navsim_pickles.restore(saved)
    plain = score(path, "navsim", root=root, split="mini", dataset_options={"verify": "none"})
    assert main(["score", str(path), "--dataset", "navsim", "--root", str(root), "--split", "mini",
                 "--maps-root", str(root / "maps"), "--dataset-option", "verify=none", "--out",
                 str(tmp_path / "run")]) == 0
    from_maps = json.loads((tmp_path / "run" / "summary.json").read_text())["metrics"]["pdms"]
    assert from_maps["value"] == pytest.approx(plain.summary["metrics"]["pdms"]["value"], abs=1e-9)
    assert from_maps["n"] == 32
    # `vatools navsim cache --maps-root` writes the same scenes: PDMS from the cache equals PDMS from the maps
    out = tmp_path / "scenes"
    assert main(["navsim", "cache", "--root", str(root), "--split", "mini", "--maps-root", str(root / "maps"),
                 "--executor", "serial", "--out", str(out)]) == 0
    assert len(list(out.glob("*.npz"))) == 32
    cached = score(path, "navsim", root=root, split="mini", dataset_options={"verify": "none", "scene_cache": str(out),
                                                                           "maps_root": str(root / "maps")})
    assert cached.summary["metrics"]["pdms"]["value"] == from_maps["value"]
    # a maps folder without the scenes' locations is named with the token that needed it
    lost = NavsimLoader(root, "mini", verify="none", maps_root=tmp_path / "no-maps")
    with pytest.raises(DatasetError, match=r"token '[0-9a-f]+': no map.gpkg for location 'synthetic-"):
        lost.pdm_scene(lost.tokens()[0])
    assert main(["score", str(path), "--maps-root", str(root / "maps")]) == 2
    assert "--maps-root is a NAVSIM option" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------ a hand-made map
# A road along +x in UTM zone 11. Roadblocks A (1, x 0..100), B (3, x 120..220), C (5, x 240..340), each with
# a right lane (y 0..3.5) and a left lane (y 3.5..7); roadblock connectors 2 (A -> B) and 4 (B -> C). A side
# road D (7, y 20..23.5, one lane) merges into B through connector 6; connector 8 (C -> D) overlaps 2 (a loop).
E0, N0 = 660_000.0, 4_000_000.0


def _poly(*xy):
    return Polygon([(E0 + x, N0 + y) for x, y in xy])


def _box(x0, x1, y0, y1):
    return _poly((x0, y0), (x1, y0), (x1, y1), (x0, y1))


def _line(*xy):
    return LineString([(E0 + x, N0 + y) for x, y in xy])


LANES = {11: (1, 1, 0, 100, 0.0), 12: (1, 0, 0, 100, 3.5), 31: (3, 1, 120, 220, 0.0), 32: (3, 0, 120, 220, 3.5),
         51: (5, 1, 240, 340, 0.0), 52: (5, 0, 240, 340, 3.5), 71: (7, 0, 0, 100, 20.0)}
#: connector: (roadblock connector, exit lane, entry lane, baseline, polygon)
CONNECTORS = {21: (2, 11, 31, ((100, 1.75), (120, 1.75)), ((100, 0), (120, 0), (120, 3.5), (100, 3.5))),
              22: (2, 12, 32, ((100, 5.25), (120, 5.25)), ((100, 3.5), (120, 3.5), (120, 7), (100, 7))),
              23: (2, 12, 31, ((100, 5.25), (120, 1.75)), ((100, 3.5), (120, 0), (120, 3.5), (100, 7))),
              41: (4, 31, 51, ((220, 1.75), (240, 1.75)), ((220, 0), (240, 0), (240, 3.5), (220, 3.5))),
              42: (4, 32, 52, ((220, 5.25), (240, 5.25)), ((220, 3.5), (240, 3.5), (240, 7), (220, 7))),
              61: (6, 71, 32, ((100, 21.75), (120, 5.25)), ((100, 20), (120, 3.5), (120, 7), (100, 23.5))),
              81: (8, 51, 71, ((120, 1.75), (100, 1.75)), ((100, 0), (120, 0), (120, 3.5), (100, 3.5)))}


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    lanes = [{"fid": f, "lane_group_fid": g, "lane_index": i, "speed_limit_mps": 10.0 + f / 100,
              "geometry": _box(x0, x1, y0, y0 + 3.5)} for f, (g, i, x0, x1, y0) in LANES.items()]
    paths = [{"fid": f, "lane_fid": f, "geometry": _line(*[(x, y0 + 1.75) for x in np.linspace(x0, x1, 11)])}
             for f, (_, _, x0, x1, y0) in LANES.items()]
    paths += [{"fid": 100 + f, "lane_connector_fid": f, "geometry": _line(*c[3])} for f, c in CONNECTORS.items()]
    layers = {
        "roadblock": [{"fid": 1, "geometry": _box(0, 100, 0, 7)}, {"fid": 3, "geometry": _box(120, 220, 0, 7)},
                      {"fid": 5, "geometry": _box(240, 340, 0, 7)}, {"fid": 7, "geometry": _box(0, 100, 20, 23.5)}],
        "roadblock_connector": [
            {"fid": 2, "from_lane_group_fid": 1, "to_lane_group_fid": 3, "geometry": _box(100, 120, 0, 7)},
            {"fid": 4, "from_lane_group_fid": 3, "to_lane_group_fid": 5, "geometry": _box(220, 240, 0, 7)},
            {"fid": 6, "from_lane_group_fid": 7, "to_lane_group_fid": 3,
             "geometry": _poly((100, 20), (120, 3.5), (120, 7), (100, 23.5))},
            {"fid": 8, "from_lane_group_fid": 5, "to_lane_group_fid": 7, "geometry": _box(100, 120, 0, 3.5)}],
        "lane": lanes, "baseline_path": paths,
        "lane_connector": [{"fid": f, "lane_group_connector_fid": c[0], "exit_lane_fid": c[1], "entry_lane_fid": c[2],
                            "speed_limit_mps": 8.0, "geometry": _line(*c[3])} for f, c in CONNECTORS.items()],
        "lane_connector_polygon": [{"fid": 200 + f, "lane_connector_fid": f, "geometry": _poly(*c[4])}
                                   for f, c in CONNECTORS.items()],
        "intersection": [{"fid": 90, "geometry": _box(100, 120, -5, 30)}],
        "carpark_area": [{"fid": 95, "geometry": _box(50, 60, -20, -10)},
                         {"fid": 96, "geometry": _box(1000, 1010, 0, 10)}],
    }
    path = write_gpkg(tmp_path_factory.mktemp("map") / "map.gpkg", layers)
    return RoadGraph(open_map(path))


def _pose(x, y, yaw=0.0):
    return np.array([E0 + x, N0 + y, yaw])


def _corrected(graph, pose, route):
    return [b.id for b in route_roadblock_correction(graph, pose, load_route(graph, route))]


def test_route_correction_links_the_route_and_joins_an_off_route_start(graph):
    on_a, on_d = _pose(50, 1.75), _pose(50, 21.75)
    # fix 2: A and B are not neighbours; the forward BFS A -> 2 -> B (depth 3) inserts connector 2, and 4 alike
    assert _corrected(graph, on_a, ["1", "3", "5"]) == ["1", "2", "3", "4", "5"]
    # fix 1, backward: the ego is on A, the route starts at B; the BFS back from B (B <- 2 <- A) prepends A, 2
    assert _corrected(graph, on_a, ["3", "4", "5"]) == ["1", "2", "3", "4", "5"]
    # fix 1, forward: from D nothing leads back to A (A has no incoming roadblock), so the BFS forward from D
    # reaches B (D -> 6 -> B) among the first three route blocks, and the route from B on follows it
    assert _corrected(graph, on_d, ["1", "2", "3", "4", "5"]) == ["7", "6", "3", "4", "5"]
    # fix 3: connector 8 overlaps connector 2 by 20 m x 3.5 m > 1 m^2: the route is cut before it
    assert _corrected(graph, on_a, ["1", "2", "3", "4", "5", "8", "7"]) == ["1", "2", "3", "4", "5"]
    # duplicates go in order; an unknown id is named
    assert _corrected(graph, on_a, ["1", "1", "2", "3"]) == ["1", "2", "3"]
    with pytest.raises(DatasetError, match="route roadblock 999"):
        load_route(graph, ["1", "999"])
    with pytest.raises(DatasetError, match="lane graph edge 998"):
        graph.edge("998")


def test_the_starting_lane_is_the_on_route_lane_under_the_rear_axle_with_the_least_heading_error(graph):
    route = [str(i) for i in (11, 12, 21, 22, 23, 31, 32, 41, 42, 51, 52)]
    drivable = drivable_map(graph, _pose(110, 3.6)[:2])
    # at (110, 3.6) the rear axle is on connectors 22 (heading 0) and 23 (heading atan2(-3.5, 20) = -0.173)
    assert starting_lane(graph, _pose(110, 3.6, -0.17), route, drivable).id == "23"
    assert starting_lane(graph, _pose(110, 3.6, 0.0), route, drivable).id == "22"
    # 1 m right of the road no lane is under the rear axle nor holds the centre; the footprint (y -2.15 ... 0.15)
    # touches lane 11 first (distance 0)
    drivable = drivable_map(graph, _pose(50, -1.0)[:2])
    assert starting_lane(graph, _pose(50, -1.0), route, drivable).id == "11"


def test_the_dijkstra_centerline_and_speed_limit(graph):
    pose = _pose(50, 5.25)
    record = scene_map_record(graph.map, pose, ["1", "2", "3", "4", "5"], graph=graph)
    # from lane 12 the cheapest way into C keeps left: 12 -> 22 (20 m) -> 32 -> 42 -> 52, not 23 (20.3 m) -> 31
    assert record["starting_lane"] == "12" and record["speed_limit_mps"] == pytest.approx(10.12)
    want = np.concatenate([graph.edge(i).baseline for i in ("12", "22", "32", "42", "52")])
    np.testing.assert_array_equal(record["centerline"], want)
    assert record["route_lane_ids"] == ["11", "12", "21", "22", "23", "31", "32", "41", "42", "51", "52"]
    # a start whose lanes never reach the target returns the cheapest deepest path, not found
    path, found = dijkstra(graph, graph.edge("71"), record["route_lane_ids"], "5")
    assert [e.id for e in path] == ["71"] and not found
    route = load_route(graph, ["1", "2", "3", "4", "5"])
    np.testing.assert_array_equal(discrete_centerline(graph, graph.edge("31"), route, record["route_lane_ids"]),
                                  np.concatenate([graph.edge(i).baseline for i in ("31", "41", "51")]))


def test_the_drivable_map_is_typed_and_limited_to_the_100_m_patch(graph):
    drivable = drivable_map(graph, _pose(50, 1.75)[:2])
    # the square x -50 ... 150 reaches roadblocks A, B, D and connectors 2, 6, 8, not C (x >= 240) nor 4
    assert sorted(drivable) == ["carpark_area", "intersection", "lane", "lane_connector", "roadblock"]
    assert list(drivable["roadblock"]) == ["1", "3", "7"]
    assert list(drivable["lane"]) == ["11", "12", "31", "32", "71"]
    assert list(drivable["lane_connector"]) == ["21", "22", "23", "61", "81"]
    assert list(drivable["intersection"]) == ["90"] and list(drivable["carpark_area"]) == ["95"]
    assert drivable["lane"]["11"].equals_exact(graph.map.layer("lane").geometry("11"), 0.0)
