"""nuPlan maps (``map.gpkg``) read without GDAL: sqlite3 + GeoPackage blobs + shapely, layer by layer.

Layout: ``maps_root/<location>/<version>/map.gpkg`` for the four locations (:data:`LOCATIONS`; NAVSIM's logs
say ``las_vegas`` for ``us-nv-las-vegas-strip``). A GeoPackage is an SQLite file: each feature table has an
integer ``fid`` and a geometry blob = a GeoPackage header (``GP``, version, flags, SRS id, optional envelope)
followed by WKB. nuPlan stores the geometries in WGS84 degrees and names its metric frame in the ``meta``
table (``projectedCoordSystem``, a UTM zone); as the devkit, every geometry is reprojected into that frame
(:mod:`.utm`), so coordinates are the metres of the OpenScene poses.

Ids are the feature ``fid`` as a string (as the devkit). The layers and relations PDMS and PDM-Closed use
(:data:`LAYERS`): a lane belongs to a roadblock (``lane_group_fid``) and has a ``lane_index`` within it (left
neighbour = index - 1); a lane connector leaves lane ``exit_lane_fid`` and enters lane ``entry_lane_fid``,
belongs to the roadblock connector ``lane_group_connector_fid`` and takes its polygon from
``gen_lane_connectors_scaled_width_polygons``; a roadblock connector joins ``from_lane_group_fid`` to
``to_lane_group_fid``; baseline paths (centerlines) name their ``lane_fid`` or ``lane_connector_fid``; speed
limits are the lanes' and lane connectors' ``speed_limit_mps``.

A layer is read only when first used, and kept (with an STR-tree) for the life of the :class:`NuPlanMap`;
:func:`open_map` keeps one map per file and process.
"""

from __future__ import annotations

import os
import sqlite3
import struct
from collections.abc import Mapping, Sequence
from contextlib import closing
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np
import shapely

from vatools.errors import DatasetError

from .utm import lonlat_to_utm, parse_utm_crs, utm_to_lonlat

LOCATIONS = ("us-nv-las-vegas-strip", "us-ma-boston", "us-pa-pittsburgh-hazelwood", "sg-one-north")
LOCATION_ALIASES = {"las_vegas": "us-nv-las-vegas-strip"}
#: our name -> the nuPlan GPKG table
LAYERS = {"lane": "lanes_polygons", "lane_connector": "lane_connectors",
          "lane_connector_polygon": "gen_lane_connectors_scaled_width_polygons",
          "roadblock": "lane_groups_polygons", "roadblock_connector": "lane_group_connectors",
          "baseline_path": "baseline_paths", "intersection": "intersections", "carpark_area": "carpark_areas",
          "crosswalk": "crosswalks", "walkway": "walkways", "stop_polygon": "stop_polygons",
          "generic_drivable_area": "generic_drivable_areas", "road_segment": "road_segments",
          "boundary": "boundaries"}
_ENVELOPE_BYTES = {0: 0, 1: 32, 2: 48, 3: 48, 4: 64}


def location_name(location: str) -> str:
    """The nuPlan map name of a log's ``map_location`` (``las_vegas`` -> ``us-nv-las-vegas-strip``)."""
    return LOCATION_ALIASES.get(location, location)


def find_map(maps_root, location: str, version: str | None = None) -> Path:
    """``maps_root/<location>/<version>/map.gpkg``; without ``version``, the newest version folder that has one."""
    folder = Path(maps_root) / location_name(location)
    if version is not None:
        path = folder / version / "map.gpkg"
    else:
        found = sorted(folder.glob("*/map.gpkg"))
        if not found:
            raise DatasetError(f"no map.gpkg for location {location!r}", path=str(folder))
        path = found[-1]
    if not path.is_file():
        raise DatasetError(f"no map.gpkg for location {location!r}", path=str(path))
    return path


def geometry_wkb(blob: bytes) -> bytes:
    """The WKB of a GeoPackage geometry blob (its header and envelope stripped)."""
    if len(blob) < 8 or blob[:2] != b"GP":
        raise ValueError("not a GeoPackage geometry (no 'GP' magic)")
    flags = blob[3]
    envelope = (flags >> 1) & 0b111
    if envelope not in _ENVELOPE_BYTES:
        raise ValueError(f"GeoPackage geometry with an invalid envelope code {envelope}")
    return bytes(blob[8 + _ENVELOPE_BYTES[envelope]:])


def geometry_blob(geom, srs_id: int = 4326) -> bytes:
    """A GeoPackage geometry blob (little-endian header with an xy envelope) of a shapely geometry."""
    x0, y0, x1, y1 = geom.bounds
    header = b"GP" + bytes([0, 0b0000_0011]) + struct.pack("<i", srs_id) + struct.pack("<4d", x0, x1, y0, y1)
    return header + shapely.to_wkb(geom, byte_order=1)


@dataclass
class MapLayer:
    """One table: ``ids (N,)`` strings, ``geometries (N,)`` in metres, attribute ``columns``; an STR-tree on demand."""

    name: str
    ids: np.ndarray
    geometries: np.ndarray
    columns: dict[str, np.ndarray]
    _index: dict[str, int] = field(default_factory=dict, repr=False)
    _groups: dict[str, dict[str, list[str]]] = field(default_factory=dict, repr=False)

    def __post_init__(self):
        self._index = {i: k for k, i in enumerate(self.ids)}

    @cached_property
    def tree(self) -> shapely.STRtree:
        """The layer's STR-tree over its geometries."""
        return shapely.STRtree(self.geometries)

    def __len__(self) -> int:
        return len(self.ids)

    def __contains__(self, fid: str) -> bool:
        return str(fid) in self._index

    def row(self, fid) -> int:
        """The row of feature ``fid`` (KeyError naming the layer if absent)."""
        try:
            return self._index[str(fid)]
        except KeyError:
            raise KeyError(f"no feature {str(fid)!r} in layer {self.name!r}") from None

    def geometry(self, fid):
        """The geometry of feature ``fid``."""
        return self.geometries[self.row(fid)]

    def value(self, fid, column: str):
        """Attribute ``column`` of feature ``fid``."""
        return self.columns[column][self.row(fid)]

    def where(self, column: str, value) -> list[str]:
        """Ids of the features whose ``column`` equals ``value`` (compared as strings, as fids are), in row order."""
        if column not in self.columns and not len(self):
            return []                 # an empty table written without its attribute columns
        if column not in self._groups:
            groups: dict[str, list[str]] = {}
            for i, v in zip(self.ids, self.columns[column], strict=True):
                if v is not None:
                    groups.setdefault(str(v), []).append(str(i))
            self._groups[column] = groups
        return list(self._groups[column].get(str(value), ()))

    def within(self, x: float, y: float, radius: float) -> list[str]:
        """Ids of the features intersecting the square of half-side ``radius`` around (x, y) (as the devkit)."""
        patch = shapely.box(x - radius, y - radius, x + radius, y + radius)
        hits = self.tree.query(patch, predicate="intersects")
        return [str(self.ids[k]) for k in np.sort(hits)]

    def containing(self, x: float, y: float) -> list[str]:
        """Ids of the features whose geometry contains the point (x, y)."""
        hits = self.tree.query(shapely.Point(x, y), predicate="intersects")
        return [str(self.ids[k]) for k in np.sort(hits) if shapely.contains_xy(self.geometries[k], x, y)]


class NuPlanMap:
    """A nuPlan ``map.gpkg``, read lazily per layer, in its UTM frame (metres).

    Args:
        path: the ``map.gpkg`` file.
    """

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.is_file():
            raise DatasetError("map file not found", path=str(self.path))
        self._layers: dict[str, MapLayer] = {}

    def _query(self, sql: str, args=(), *, field: str | None = None) -> list:
        """Rows of one read-only query; an unreadable file is a :class:`DatasetError` naming it."""
        try:
            with closing(sqlite3.connect(f"file:{self.path.resolve().as_posix()}?mode=ro", uri=True)) as db:
                return db.execute(sql, args).fetchall()
        except sqlite3.DatabaseError as exc:
            raise DatasetError(f"not a readable nuPlan GeoPackage ({exc})", path=str(self.path),
                               field=field) from None

    @cached_property
    def meta(self) -> dict[str, str]:
        """The ``meta`` table (key -> value)."""
        return {str(k): str(v) for k, v in self._query("SELECT key, value FROM meta", field="meta")}

    @cached_property
    def utm(self) -> tuple[int, bool]:
        """The ``(zone, south)`` of the map's metric frame (``meta.projectedCoordSystem``)."""
        crs = self.meta.get("projectedCoordSystem")
        if not crs:
            raise DatasetError("the meta table has no projectedCoordSystem", path=str(self.path),
                               field="meta.projectedCoordSystem")
        try:
            return parse_utm_crs(crs)
        except ValueError as exc:
            raise DatasetError(str(exc), path=str(self.path), field="meta.projectedCoordSystem") from None

    @cached_property
    def _tables(self) -> list[str]:
        return [r[0] for r in self._query("SELECT table_name FROM gpkg_contents WHERE data_type = 'features'")]

    def tables(self) -> list[str]:
        """The feature tables the file declares (``gpkg_contents``)."""
        return list(self._tables)

    def layer(self, name: str) -> MapLayer:
        """Layer ``name`` (one of :data:`LAYERS`, or a GPKG table name), read on first use."""
        table = LAYERS.get(name, name)
        if table not in self._layers:
            self._layers[table] = self._read(table)
        return self._layers[table]

    def layer_or_none(self, name: str) -> MapLayer | None:
        """Layer ``name``, or None when the file has no such table."""
        table = LAYERS.get(name, name)
        if table not in self._layers and table not in self.tables():
            return None
        return self.layer(name)

    def _read(self, table: str) -> MapLayer:
        where = dict(path=str(self.path), field=table)
        zone, south = self.utm
        found = self._query("SELECT column_name FROM gpkg_geometry_columns WHERE table_name = ?", (table,),
                            field=table)
        if not found:
            raise DatasetError(f"the map has no feature table {table!r}", **where)
        geom_col = found[0][0]
        names = [r[1] for r in self._query(f'PRAGMA table_info("{table}")', field=table)]
        attrs = [c for c in names if c not in ("fid", geom_col)]
        cols = ", ".join(f'"{c}"' for c in ["fid", geom_col, *attrs])
        rows = self._query(f'SELECT {cols} FROM "{table}" ORDER BY fid', field=table)
        ids = np.array([str(r[0]) for r in rows], dtype=object)
        try:
            lonlat = shapely.from_wkb([geometry_wkb(r[1]) for r in rows]) if rows else np.zeros(0, dtype=object)
        except (ValueError, TypeError, shapely.errors.GEOSException) as exc:
            raise DatasetError(f"a geometry of table {table!r} cannot be read ({exc})", **where) from None
        geometries = shapely.transform(lonlat, lambda xy: np.stack(lonlat_to_utm(xy[:, 0], xy[:, 1], zone, south), -1))
        columns = {c: np.array([r[2 + k] for r in rows], dtype=object) for k, c in enumerate(attrs)}
        return MapLayer(table, ids, np.asarray(geometries, dtype=object), columns)

    # ---------------------------------------------------------------------------------------- relations
    def lane(self, fid) -> dict:
        """A lane: its polygon, roadblock, left/right neighbours, incoming/outgoing connectors, speed limit."""
        lanes, conns = self.layer("lane"), self.layer("lane_connector")
        group, index = lanes.value(fid, "lane_group_fid"), int(lanes.value(fid, "lane_index"))
        siblings = {int(lanes.value(i, "lane_index")): i for i in lanes.where("lane_group_fid", group)}
        return {"id": str(fid), "polygon": lanes.geometry(fid), "roadblock": str(group),
                "left": siblings.get(index - 1), "right": siblings.get(index + 1),
                "incoming": conns.where("entry_lane_fid", fid), "outgoing": conns.where("exit_lane_fid", fid),
                "speed_limit_mps": _float_or_none(lanes.value(fid, "speed_limit_mps"))}

    def lane_connector(self, fid) -> dict:
        """A lane connector: its polygon, the lane it leaves and enters, its roadblock connector, speed limit."""
        conns, polys = self.layer("lane_connector"), self.layer("lane_connector_polygon")
        poly_ids = polys.where("lane_connector_fid", fid)
        return {"id": str(fid), "polygon": polys.geometry(poly_ids[0]) if poly_ids else None,
                "exit_lane": str(conns.value(fid, "exit_lane_fid")),
                "entry_lane": str(conns.value(fid, "entry_lane_fid")),
                "roadblock_connector": str(conns.value(fid, "lane_group_connector_fid")),
                "speed_limit_mps": _float_or_none(conns.value(fid, "speed_limit_mps"))}

    def roadblock(self, fid) -> dict:
        """A roadblock: its polygon, interior lanes, incoming/outgoing roadblock connectors."""
        rcs = self.layer("roadblock_connector")
        return {"id": str(fid), "polygon": self.layer("roadblock").geometry(fid),
                "lanes": self.layer("lane").where("lane_group_fid", fid),
                "incoming": rcs.where("to_lane_group_fid", fid), "outgoing": rcs.where("from_lane_group_fid", fid)}

    def roadblock_connector(self, fid) -> dict:
        """A roadblock connector: its polygon, the roadblocks it joins, its lane connectors, its intersection."""
        rcs = self.layer("roadblock_connector")
        inter = rcs.value(fid, "intersection_fid") if "intersection_fid" in rcs.columns else None
        return {"id": str(fid), "polygon": rcs.geometry(fid), "from": str(rcs.value(fid, "from_lane_group_fid")),
                "to": str(rcs.value(fid, "to_lane_group_fid")),
                "lane_connectors": self.layer("lane_connector").where("lane_group_connector_fid", fid),
                "intersection": None if inter is None else str(inter)}

    def baseline_path(self, fid) -> np.ndarray:
        """The centerline ``(P, 2)`` of a lane or lane connector (metres)."""
        paths = self.layer("baseline_path")
        ids = paths.where("lane_fid", fid) or paths.where("lane_connector_fid", fid)
        if not ids:
            raise KeyError(f"no baseline path for lane or lane connector {fid!r}")
        return np.asarray(paths.geometry(ids[0]).coords)[:, :2]


def _float_or_none(value) -> float | None:
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if np.isfinite(out) else None


@lru_cache(maxsize=8)
def _open(path: str, mtime_ns: int) -> NuPlanMap:
    return NuPlanMap(path)


def open_map(path) -> NuPlanMap:
    """The :class:`NuPlanMap` of ``path``, one per file (and modification time) and process."""
    path = Path(path).resolve()
    if not path.is_file():
        raise DatasetError("map file not found", path=str(path))
    return _open(str(path), os.stat(path).st_mtime_ns)


# ------------------------------------------------------------------------------------------------ writer
def write_gpkg(path, layers: Mapping[str, Sequence[Mapping]], *, crs: str = "EPSG:32611") -> Path:
    """Write a nuPlan-schema GeoPackage, its geometries stored in WGS84 degrees as nuPlan does.

    ``layers[name]`` lists feature dicts ``{"fid": int, "geometry": shapely geometry in metres of ``crs``,
    <attribute>: value, ...}``. For tests and the synthetic world; written to a temporary file and renamed into place.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    zone, south = parse_utm_crs(crs)
    tmp = path.with_name(path.name + ".tmp")
    tmp.unlink(missing_ok=True)
    with closing(sqlite3.connect(tmp)) as db, db:
        db.execute("PRAGMA application_id = 1196444487")      # 'GPKG'
        db.execute("CREATE TABLE gpkg_spatial_ref_sys (srs_name TEXT, srs_id INTEGER PRIMARY KEY, organization "
                   "TEXT, organization_coordsys_id INTEGER, definition TEXT, description TEXT)")
        db.execute("INSERT INTO gpkg_spatial_ref_sys VALUES ('WGS 84', 4326, 'EPSG', 4326, 'undefined', NULL)")
        db.execute("CREATE TABLE gpkg_contents (table_name TEXT PRIMARY KEY, data_type TEXT, identifier TEXT, "
                   "description TEXT, last_change TEXT, min_x REAL, min_y REAL, max_x REAL, max_y REAL, "
                   "srs_id INTEGER)")
        db.execute("CREATE TABLE gpkg_geometry_columns (table_name TEXT, column_name TEXT, geometry_type_name "
                   "TEXT, srs_id INTEGER, z TINYINT, m TINYINT)")
        db.execute("CREATE TABLE meta (fid INTEGER PRIMARY KEY, key TEXT, value TEXT)")
        db.executemany("INSERT INTO meta (key, value) VALUES (?, ?)",
                       [("projectedCoordSystem", crs), ("version", "synthetic")])
        for name, features in layers.items():
            table = LAYERS.get(name, name)
            attrs = sorted({k for f in features for k in f} - {"fid", "geometry"})
            db.execute(f'CREATE TABLE "{table}" (fid INTEGER PRIMARY KEY, geom BLOB'
                       + "".join(f', "{a}"' for a in attrs) + ")")
            rows = []
            for f in features:
                degrees = shapely.transform(f["geometry"], lambda xy: np.stack(
                    utm_to_lonlat(xy[:, 0], xy[:, 1], zone, south), -1))
                rows.append([int(f["fid"]), geometry_blob(degrees), *[f.get(a) for a in attrs]])
            marks = ", ".join("?" * (2 + len(attrs)))
            db.executemany(f'INSERT INTO "{table}" VALUES ({marks})', rows)
            kind = features[0]["geometry"].geom_type.upper() if features else "GEOMETRY"
            db.execute("INSERT INTO gpkg_contents (table_name, data_type, identifier, srs_id) VALUES (?, 'features', "
                       "?, 4326)", (table, table))
            db.execute("INSERT INTO gpkg_geometry_columns VALUES (?, 'geom', ?, 4326, 0, 0)", (table, kind))
    os.replace(tmp, path)
    return path
