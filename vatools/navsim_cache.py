"""Precomputed NAVSIM PDMS scenes: built once from the logs and map records, scored again in seconds.

``build_scene_cache`` writes one :mod:`vatools.loaders.pdms_scene_file` per token, with the PDM-Closed
reference computed (the costly part of a PDMS scene), then ``manifest.json`` (the split, the tokens, those
without a scene, the PDMS protocol the references were computed under). Work runs in chunks on an executor
(``serial``, ``local``, ``ray``); a token whose file exists is not recomputed, so an interrupted build resumes.
:class:`~vatools.loaders.navsim.NavsimLoader` reads the files through ``scene_cache`` (by default
``root/pdms_scenes/<split>``).
"""

from __future__ import annotations

import json
import multiprocessing as mp
from dataclasses import dataclass, field
from pathlib import Path

from .atomic import atomic_write
from .executors import get_executor
from .loaders.pdms_scene_file import read_scene_file, write_scene_file
from .metrics import pdms, protocols
from .metrics.pdms.reference import pdm_closed_reference
from .progress import progress

MANIFEST = "manifest.json"
CHUNK = 64


@dataclass
class CacheReport:
    """What a build did: files written now, files found from before, tokens without a PDMS scene."""

    out: Path
    written: int = 0
    reused: int = 0
    not_eligible: list[str] = field(default_factory=list)


#: loaders of running builds, inherited by forked workers (a job names its loader instead of carrying it: a
#: NAVSIM loader holds every frame of its split, which should not be pickled once per chunk)
_LOADERS: dict[int, object] = {}


def _build_chunk(job) -> tuple[int, int, list[str]]:
    loader, tokens, out, protocol = job
    if isinstance(loader, int):
        loader = _LOADERS[loader]
    config = protocols.load("pdms", protocol)
    written, reused, not_eligible = 0, 0, []
    for token in tokens:
        path = out / f"{token}.npz"
        if path.is_file():
            read_scene_file(path, token)          # a damaged file is an error, not a silent reuse
            reused += 1
            continue
        record = loader.pdm_scene_from_logs(token)
        if record is None:
            not_eligible.append(token)
            continue
        scene = pdms.PDMScene.coerce(record)
        if scene.reference is None:
            record = {**record, "reference": pdm_closed_reference(scene, protocol=config)}
        write_scene_file(path, record, reference_protocol=protocol)
        written += 1
    return written, reused, not_eligible


def build_scene_cache(loader, out=None, *, protocol: str = pdms.DEFAULT_PROTOCOL, tokens=None,
                      executor="local", workers: int | None = None) -> CacheReport:
    """Write the PDMS scene files of ``loader``'s tokens (a :class:`NavsimLoader`) into ``out``.

    ``out`` defaults to ``root/pdms_scenes/<split>``. Existing files are checked and kept; ``manifest.json``
    is written last.
    """
    out = Path(out) if out is not None else loader.root / "pdms_scenes" / loader.split
    out.mkdir(parents=True, exist_ok=True)
    protocols.load("pdms", protocol)
    tokens = list(tokens) if tokens is not None else loader.tokens()
    runner = get_executor(executor, workers=workers)
    report = CacheReport(out)
    inherited = runner.name == "serial" or (runner.name == "local" and "fork" in mp.get_all_start_methods())
    key = id(loader)
    _LOADERS[key] = loader
    job_loader = key if inherited else loader
    try:
        chunks = [tokens[i:i + CHUNK] for i in range(0, len(tokens), CHUNK)]
        per_group = 2 * max(1, int(getattr(runner, "workers", 1) or 1))    # a progress step every few chunks
        groups = [chunks[i:i + per_group] for i in range(0, len(chunks), per_group)]
        for group in progress(groups, desc=f"navsim cache ({CHUNK} tokens a chunk)", unit="group"):
            for written, reused, not_eligible in runner.map(_build_chunk, [(job_loader, c, out, protocol)
                                                                            for c in group]):
                report.written += written
                report.reused += reused
                report.not_eligible += not_eligible
    finally:
        runner.close()
        _LOADERS.pop(key, None)
    manifest = {"format": "vatools-pdms-scene-cache", "version": 1, "dataset": loader.name, "split": loader.split,
                "num_tokens": len(tokens), "num_scenes": len(tokens) - len(report.not_eligible),
                "not_eligible": sorted(report.not_eligible),
                "reference": {"planner": "PDM-Closed (vatools re-implementation)",
                              "protocol": protocols.identity(protocols.load("pdms", protocol))}}
    atomic_write(out / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    return report
