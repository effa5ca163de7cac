"""nuPlan GeoPackage maps without GDAL: the UTM projection, the GPKG blobs, layers, relations and queries."""

import sqlite3
import struct

import numpy as np
import pytest
import shapely
from pyproj import Transformer
from shapely.geometry import LineString, Polygon

from vatools.errors import DatasetError
from vatools.loaders import nuplan_map
from vatools.loaders.nuplan_map import NuPlanMap, find_map, geometry_blob, geometry_wkb, open_map, write_gpkg
from vatools.loaders.utm import lonlat_to_utm, parse_utm_crs, utm_to_lonlat

# the four nuPlan cities, with the UTM zone each map's meta table names
CITIES = [(-115.17, 36.12, "EPSG:32611"), (-71.06, 42.35, "EPSG:32619"), (-79.96, 40.42, "EPSG:32617"),
          (103.79, 1.30, "EPSG:32648")]


@pytest.mark.parametrize("lon0, lat0, crs", CITIES)
def test_the_projection_agrees_with_proj_to_nanometres(lon0, lat0, crs):
    rng = np.random.default_rng(0)
    lon, lat = lon0 + rng.uniform(-0.5, 0.5, 2000), lat0 + rng.uniform(-0.5, 0.5, 2000)
    zone, south = parse_utm_crs(crs)
    easting, northing = Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(lon, lat)
    e, n = lonlat_to_utm(lon, lat, zone, south)
    assert np.abs(e - easting).max() < 1e-7 and np.abs(n - northing).max() < 1e-7
    back_lon, back_lat = utm_to_lonlat(e, n, zone, south)
    # 1e-12 degrees is ~0.1 micrometre
    assert np.abs(back_lon - lon).max() < 1e-12 and np.abs(back_lat - lat).max() < 1e-12


def test_the_projection_on_its_own_axes():
    # on the central meridian, easting is the false easting; on the equator there, northing is 0
    e, n = lonlat_to_utm(np.array([-117.0, -117.0]), np.array([0.0, 30.0]), 11)
    assert e[0] == pytest.approx(500000.0, abs=1e-9) and n[0] == pytest.approx(0.0, abs=1e-9)
    assert e[1] == pytest.approx(500000.0, abs=1e-9)
    # northing on the central meridian = 0.9996 x the meridian arc: 3,320,113.398 m to 30 degrees on WGS84
    assert n[1] == pytest.approx(0.9996 * 3_320_113.398, abs=1e-3)
    assert parse_utm_crs("+proj=utm +zone=48 +south +datum=WGS84") == (48, True)
    with pytest.raises(ValueError, match="not a WGS84 UTM"):
        parse_utm_crs("EPSG:3857")


def test_geopackage_blobs_with_every_envelope():
    geom = Polygon([(0, 0), (1, 0), (1, 1)])
    wkb = shapely.to_wkb(geom)
    for code, size in ((0, 0), (1, 32), (2, 48), (3, 48), (4, 64)):
        blob = b"GP" + bytes([0, code << 1 | 1]) + struct.pack("<i", 4326) + bytes(size) + wkb
        assert shapely.from_wkb(geometry_wkb(blob)).equals(geom)
    assert shapely.from_wkb(geometry_wkb(geometry_blob(geom))).equals(geom)
    with pytest.raises(ValueError, match="GP"):
        geometry_wkb(wkb)


def _box(x0, x1, y0, y1):
    return Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])


# A road near Las Vegas (UTM zone 11): roadblock 10 (x 0..100) with lanes 1 (index 0, y 3.5..7, the left
# lane) and 2 (index 1, y 0..3.5); roadblock connector 30 (x 100..120, in intersection 50) to roadblock 20
# (x 120..220) with lanes 3 and 4; lane connectors 40 (lane 2 -> lane 4) and 41 (lane 1 -> lane 3).
E0, N0 = 660_000.0, 4_000_000.0


def _map_layers():
    def lane(fid, group, index, x0, x1, y0):
        return {"fid": fid, "lane_fid": fid, "lane_group_fid": group, "lane_index": index,
                "speed_limit_mps": 13.4, "geometry": _box(E0 + x0, E0 + x1, N0 + y0, N0 + y0 + 3.5)}

    def path(fid, x0, x1, y, lane=None, conn=None):
        return {"fid": fid, "lane_fid": lane, "lane_connector_fid": conn,
                "geometry": LineString([(E0 + x, N0 + y) for x in np.linspace(x0, x1, 11)])}

    return {
        "roadblock": [{"fid": 10, "geometry": _box(E0, E0 + 100, N0, N0 + 7)},
                      {"fid": 20, "geometry": _box(E0 + 120, E0 + 220, N0, N0 + 7)}],
        "roadblock_connector": [{"fid": 30, "from_lane_group_fid": 10, "to_lane_group_fid": 20,
                                 "intersection_fid": 50, "geometry": _box(E0 + 100, E0 + 120, N0, N0 + 7)}],
        "lane": [lane(1, 10, 0, 0, 100, 3.5), lane(2, 10, 1, 0, 100, 0.0), lane(3, 20, 0, 120, 220, 3.5),
                 lane(4, 20, 1, 120, 220, 0.0)],
        "lane_connector": [{"fid": 40, "exit_lane_fid": 2, "entry_lane_fid": 4, "lane_group_connector_fid": 30,
                            "speed_limit_mps": 8.0, "traffic_light_stop_line_fids": "",
                            "geometry": LineString([(E0 + 100, N0 + 1.75), (E0 + 120, N0 + 1.75)])},
                           {"fid": 41, "exit_lane_fid": 1, "entry_lane_fid": 3, "lane_group_connector_fid": 30,
                            "speed_limit_mps": None, "traffic_light_stop_line_fids": "",
                            "geometry": LineString([(E0 + 100, N0 + 5.25), (E0 + 120, N0 + 5.25)])}],
        "lane_connector_polygon": [
            {"fid": 1, "lane_connector_fid": 40, "geometry": _box(E0 + 100, E0 + 120, N0, N0 + 3.5)},
            {"fid": 2, "lane_connector_fid": 41, "geometry": _box(E0 + 100, E0 + 120, N0 + 3.5, N0 + 7)}],
        "baseline_path": [path(1, 0, 100, 5.25, lane=1), path(2, 0, 100, 1.75, lane=2),
                          path(3, 100, 120, 1.75, conn=40)],
        "intersection": [{"fid": 50, "geometry": _box(E0 + 100, E0 + 120, N0 - 5, N0 + 12)}],
    }


@pytest.fixture(scope="module")
def gpkg(tmp_path_factory):
    return write_gpkg(tmp_path_factory.mktemp("maps") / "us-nv-las-vegas-strip" / "9.15.1915" / "map.gpkg",
                      _map_layers(), crs="EPSG:32611")


def test_a_written_map_reads_back_to_the_same_polygons_ids_and_relations(gpkg):
    m = NuPlanMap(gpkg)
    assert m.utm == (11, False)
    for name, features in _map_layers().items():
        layer = m.layer(name)
        assert list(layer.ids) == [str(f["fid"]) for f in features]
        for f, g in zip(features, layer.geometries, strict=True):
            # the WGS84 round trip moves a vertex by nanometres
            assert shapely.hausdorff_distance(f["geometry"], g) < 1e-6
    assert m.lane(1) == {"id": "1", "polygon": m.layer("lane").geometry(1), "roadblock": "10", "left": None,
                         "right": "2", "incoming": [], "outgoing": ["41"], "speed_limit_mps": 13.4}
    assert m.lane(4)["left"] == "3" and m.lane(4)["incoming"] == ["40"]
    conn = m.lane_connector(40)
    assert (conn["exit_lane"], conn["entry_lane"], conn["roadblock_connector"]) == ("2", "4", "30")
    assert conn["polygon"].area == pytest.approx(70.0, abs=1e-4) and m.lane_connector(41)["speed_limit_mps"] is None
    assert m.roadblock(10) == {"id": "10", "polygon": m.layer("roadblock").geometry(10), "lanes": ["1", "2"],
                               "incoming": [], "outgoing": ["30"]}
    rc = m.roadblock_connector(30)
    assert (rc["from"], rc["to"], rc["lane_connectors"], rc["intersection"]) == ("10", "20", ["40", "41"], "50")
    np.testing.assert_allclose(m.baseline_path(40), [(E0 + x, N0 + 1.75) for x in np.linspace(100, 120, 11)],
                               atol=1e-6)


def test_spatial_queries_and_lazy_layers(gpkg):
    m = NuPlanMap(gpkg)
    # a point in lane 2 near the connector: within 30 m of it lie lanes 1, 2 (x <= 100) and 3, 4 (x >= 120)
    assert m.layer("lane").containing(E0 + 90, N0 + 1.0) == ["2"]
    assert m.layer("lane").within(E0 + 90, N0 + 1.0, 5.0) == ["1", "2"]
    assert m.layer("lane").within(E0 + 90, N0 + 1.0, 30.0) == ["1", "2", "3", "4"]
    assert m.layer("roadblock").containing(E0 + 110, N0 + 1.0) == []
    # only the layers asked for were read
    assert set(m._layers) == {"lanes_polygons", "lane_groups_polygons"}
    assert open_map(gpkg) is open_map(gpkg)
    assert find_map(gpkg.parents[2], "las_vegas") == gpkg


def test_bad_map_files_are_named(tmp_path, gpkg):
    with pytest.raises(DatasetError, match="map file not found"):
        NuPlanMap(tmp_path / "none.gpkg")
    junk = tmp_path / "junk.gpkg"
    junk.write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(DatasetError, match="junk.gpkg"):
        NuPlanMap(junk).layer("lane")
    with pytest.raises(DatasetError, match="no map.gpkg for location 'sg-one-north'"):
        find_map(gpkg.parents[2], "sg-one-north")
    copy = tmp_path / "nometa.gpkg"
    copy.write_bytes(gpkg.read_bytes())
    with sqlite3.connect(copy) as db:
        db.execute("DELETE FROM meta WHERE key = 'projectedCoordSystem'")
    db.close()
    with pytest.raises(DatasetError, match="projectedCoordSystem"):
        NuPlanMap(copy).layer("lane")
    with pytest.raises(DatasetError, match="no feature table 'nope'"):
        NuPlanMap(gpkg).layer("nope")
    with pytest.raises(KeyError, match="no feature '99' in layer 'lanes_polygons'"):
        NuPlanMap(gpkg).lane(99)
    assert nuplan_map.location_name("las_vegas") == "us-nv-las-vegas-strip"
