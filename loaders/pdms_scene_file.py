"""One PDMS scene per file: an NPZ of plain arrays (no pickles), map polygons as WKB, read back exactly.

A file holds the raw record :meth:`vatools.loaders.navsim.NavsimLoader.pdm_scene` returns (the fields of
:class:`vatools.metrics.pdms.PDMScene`, global frame): ``initial_state (7,)``; the 11 agent frames
concatenated, with ``agent_offsets (12,)`` giving each frame's rows; the map polygons as WKB bytes with their
layers and ids; the route lane ids; the centerline; the PDM-Closed ``reference`` ``(41, 11)`` when it was
computed (with the protocol it was computed under); the speed limit. NAVSIM v2's inputs, when the record has
them: ``human_trajectory (8, 3)``, ``human_past (4, 7)``, ``previous_token``, ``scene_type`` and the traffic
lights as ``tl_offsets (10,)`` into ``tl_ids`` / ``tl_red``. Doubles are stored as they are, so a scene read
back scores bit-identically to the scene that was written. Version 2 packs these arrays into one byte blob
with a JSON index of names, dtypes, shapes and offsets (object dtypes refused); version-1 files (one NPZ member
per array) are still read.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np
import shapely

from vatools.errors import DatasetError

FORMAT = "vatools-pdms-scene"
VERSION = 2
#: readable versions: 1 stored one NPZ member per array; 2 packs them into one blob with a JSON index (a
#: NPZ member costs ~0.1 ms to open, and a scene has ~30 arrays)
READABLE = (1, 2)
AGENT_FIELDS = ("track_ids", "types", "x", "y", "yaw", "length", "width", "vx", "vy")
_TEXT_FIELDS = ("track_ids", "types")


def write_scene_file(path, record: dict, *, reference_protocol: str | None = None) -> Path:
    """Write one scene record atomically (a temporary file renamed into place)."""
    path = Path(path)
    frames = list(record["agents"])
    counts = [len(f["track_ids"]) for f in frames]
    arrays = {"format": np.array(FORMAT), "version": np.array(VERSION), "token": np.array(str(record["token"])),
              "initial_state": np.asarray(record["initial_state"], np.float64),
              "agent_offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
              "centerline": np.asarray(record["centerline"], np.float64),
              "route_lane_ids": np.array([str(i) for i in record["route_lane_ids"]], dtype=str),
              "speed_limit_mps": np.array(np.nan if record.get("speed_limit_mps") is None
                                          else float(record["speed_limit_mps"]))}
    for name in AGENT_FIELDS:
        values = [np.asarray(f[name]).reshape(-1) for f in frames]
        joined = np.concatenate(values) if values else np.zeros(0)
        arrays[f"agents_{name}"] = joined.astype(str) if name in _TEXT_FIELDS else joined.astype(np.float64)
    layers, ids, blobs = [], [], []
    for layer, items in record["map_polygons"].items():
        pairs = items.items() if isinstance(items, dict) else ((f"{layer}:{i}", p) for i, p in enumerate(items))
        for pid, poly in pairs:
            geom = shapely.from_wkt(poly) if isinstance(poly, str) else poly
            layers.append(layer)
            ids.append(str(pid))
            blobs.append(shapely.to_wkb(geom))
    arrays["map_layers"] = np.array(layers, dtype=str)
    arrays["map_ids"] = np.array(ids, dtype=str)
    arrays["map_wkb_offsets"] = np.concatenate([[0], np.cumsum([len(b) for b in blobs])]).astype(np.int64)
    arrays["map_wkb"] = np.frombuffer(b"".join(blobs), np.uint8)
    if record.get("reference") is not None:
        arrays["reference"] = np.asarray(record["reference"], np.float64)
        arrays["reference_protocol"] = np.array(reference_protocol or "")
    for name in ("human_trajectory", "human_past"):
        if record.get(name) is not None:
            arrays[name] = np.asarray(record[name], np.float64)
    for name in ("previous_token", "scene_type"):
        if record.get(name) is not None:
            arrays[name] = np.array(str(record[name]))
    if record.get("traffic_lights") is not None:
        frames = [dict(f) if isinstance(f, dict) else {i: True for i in f} for f in record["traffic_lights"]]
        arrays["tl_offsets"] = np.concatenate([[0], np.cumsum([len(f) for f in frames])]).astype(np.int64)
        arrays["tl_ids"] = np.array([str(i) for f in frames for i in f], dtype=str)
        arrays["tl_red"] = np.array([bool(v) for f in frames for v in f.values()], dtype=bool)
    index, chunks, offset = {}, [], 0
    for name, value in arrays.items():
        value = np.asarray(value)
        index[name] = [value.dtype.str, list(value.shape), offset]
        chunks.append(value.tobytes())          # C order, whatever the array's layout
        offset += value.nbytes
    buffer = io.BytesIO()
    np.savez(buffer, format=np.array(FORMAT), index=np.array(json.dumps(index)),
             blob=np.frombuffer(b"".join(chunks), np.uint8))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(buffer.getvalue())
    os.replace(tmp, path)
    return path


def _unpack(index: dict, blob: np.ndarray) -> dict:
    """The arrays of a version-2 file from its JSON index ``{name: [dtype, shape, offset]}`` and byte blob."""
    raw = blob.tobytes()
    out = {}
    for name, (dtype, shape, offset) in index.items():
        dt = np.dtype(dtype)
        if dt.hasobject:
            raise ValueError(f"array {name!r} has an object dtype")
        count = int(np.prod(shape, dtype=np.int64))
        out[name] = np.frombuffer(raw, dt, count, int(offset)).reshape(shape).copy()
    return out


def read_scene_file(path, token: str | None = None) -> dict:
    """The raw scene record of a file written by :func:`write_scene_file`.

    Raises:
        DatasetError: naming the file (and token) for a file that is not a scene file, of another format
            version, or of another token.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        if "index" in data:
            data = _unpack(json.loads(str(data["index"])), data["blob"])
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile, EOFError) as exc:
        raise DatasetError(f"not a readable PDMS scene file ({exc})", path=str(path), token=token) from None
    if str(data.get("format", "")) != FORMAT or int(data.get("version", -1)) not in READABLE:
        raise DatasetError(f"not a {FORMAT} file of version {READABLE}", path=str(path), token=token)
    if token is not None and str(data["token"]) != token:
        raise DatasetError(f"the file holds scene {str(data['token'])!r}", path=str(path), token=token)
    offsets = data["agent_offsets"]
    agents = []
    for k in range(len(offsets) - 1):
        rows = slice(int(offsets[k]), int(offsets[k + 1]))
        frame = {}
        for name in AGENT_FIELDS:
            values = data[f"agents_{name}"][rows]
            frame[name] = values.astype(object) if name in _TEXT_FIELDS else values
        agents.append(frame)
    wkb, cuts = data["map_wkb"].tobytes(), data["map_wkb_offsets"]
    geoms = shapely.from_wkb([wkb[cuts[i]:cuts[i + 1]] for i in range(len(cuts) - 1)])
    polygons: dict[str, dict] = {}
    for layer, pid, geom in zip(data["map_layers"], data["map_ids"], geoms, strict=True):
        polygons.setdefault(str(layer), {})[str(pid)] = geom
    limit = float(data["speed_limit_mps"])
    lights = None
    if "tl_offsets" in data:
        cuts = data["tl_offsets"]
        lights = [{str(i): bool(r) for i, r in zip(data["tl_ids"][cuts[k]:cuts[k + 1]],
                                                    data["tl_red"][cuts[k]:cuts[k + 1]], strict=True)}
                  for k in range(len(cuts) - 1)]
    v2 = {name: data.get(name) for name in ("human_trajectory", "human_past")}
    v2["previous_token"] = str(data["previous_token"]) if "previous_token" in data else None
    if "scene_type" in data:
        v2["scene_type"] = str(data["scene_type"])
    return {"token": str(data["token"]), "initial_state": data["initial_state"], "agents": agents,
            "map_polygons": polygons, "route_lane_ids": [str(i) for i in data["route_lane_ids"]],
            "centerline": data["centerline"], "reference": data.get("reference"),
            "speed_limit_mps": None if np.isnan(limit) else limit, "traffic_lights": lights, **v2}
