"""Writing a run directory: an exclusive lock, verified prediction shards, lossless videos, summary last.

Layout (see :mod:`vatools.results`): ``summary.json``, ``per_sample.parquet``, ``predictions.parquet``,
``config.json``, the families' files (``tables/pdms_navsim.csv``), ``tables/``, ``plots/``, ``report.html``,
and ``videos/<token>/<k>.png`` for videos a model returned as arrays (PNG: lossless, so scoring the
interchange file gives the numbers ``evaluate`` gave). ``summary.json`` is written last: a run is finished
only when everything else is there.

While a run writes, ``.lock`` holds an exclusive lock (a second writer fails at once, naming the holder).
``evaluate`` writes each prediction batch to ``.partial/predictions-<first index>-<count>.parquet`` and
records it, with the sha256 of the shard and of its video frames, in ``.partial/manifest.json`` beside the
run's fingerprint (model, checkpoint, dataset, tokens, mode). A rerun with the same fingerprint resumes from
the recorded shards after verifying every hash; a shard that is altered, or shards without a manifest, are
refused by name, and a shard written but not recorded (the run died in between) is predicted again.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import re
import shutil
import socket
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .atomic import atomic_write, atomic_write_json
from .errors import OutputExistsError, PredictionsFileError, RunDirectoryError
from .io import read_predictions, write_predictions
from .progress import progress
from .results import PREDICTIONS, SUMMARY, RunResult, file_sha256, write_run
from .schema import Prediction, Sample

log = logging.getLogger("vatools.runner")

PARTIAL = ".partial"
LOCK = ".lock"
MANIFEST = "manifest.json"
VIDEOS = "videos"
#: what a run writes (removed by ``overwrite``; anything else in the folder is left alone)
RUN_FILES = ("summary.json", "per_sample.parquet", "predictions.parquet", "config.json", "report.html", "tables",
             "plots", VIDEOS, "scenes", PARTIAL)


def json_options(options) -> dict | None:
    """Options as JSON-safe values (tuples become lists) for the run's records."""
    return None if options is None else json.loads(json.dumps(options, default=str))


def peak_rss_mb() -> float | None:
    """The process's peak resident memory so far (Linux/macOS ``getrusage``), in MB."""
    try:
        import resource
        import sys
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / (1024 * 1024 if sys.platform == "darwin" else 1024)
    except (ImportError, OSError):
        return None


def safe_name(token: str) -> str:
    """A file name for ``token``: every character but letters, digits, ``_ . -`` replaced, never ``.``/``..``."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", token)
    return name if name.strip(".") else name.replace(".", "_") or "_"


# ------------------------------------------------------------------------------------------------- lock
@contextmanager
def run_lock(out: Path | None) -> Iterator[None]:
    """Hold the exclusive lock of run directory ``out`` (created if needed) while the block runs."""
    if out is None:
        yield
        return
    import fcntl

    out.mkdir(parents=True, exist_ok=True)
    path = out / LOCK
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.read(fd, 4096).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise RunDirectoryError(f"in use by another vatools run ({holder}); wait for it to finish or choose "
                                "another --out", path=str(out)) from None
    try:
        os.ftruncate(fd, 0)
        started = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        os.write(fd, f"pid {os.getpid()} on {socket.gethostname()}, started {started}\n".encode())
        yield
    finally:
        try:
            os.unlink(path)
        except FileNotFoundError:
            pass
        os.close(fd)   # releases the lock


def check_out(out, overwrite: bool) -> Path | None:
    """The run directory ``out``, refusing a finished run there unless ``overwrite``.

    ``overwrite`` removes what a run writes there (:data:`RUN_FILES`, the unfinished run's shards included)
    and nothing else. Call it while holding :func:`run_lock`.
    """
    if out is None:
        return None
    out = Path(out)
    if (out / SUMMARY).exists() and not overwrite:
        raise OutputExistsError("a finished run is already there; pass overwrite=True (--overwrite) to replace it",
                                path=str(out))
    if overwrite:
        for name in RUN_FILES:
            target = out / name
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            elif target.exists() or target.is_symlink():
                target.unlink()
    return out


# ------------------------------------------------------------------------------------------------ videos
def _write_frames(video: np.ndarray, folder: Path) -> tuple[str, ...]:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, frame in enumerate(video):
        path = folder / f"{k:04d}.png"
        tmp = folder / f".{k:04d}.tmp.png"
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(frame[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 1]):
            raise RunDirectoryError("cannot write a video frame", path=str(path))
        os.replace(tmp, path)
        paths.append(str(path))
    return tuple(paths)


def videos_to_files(predictions: Mapping[str, Prediction], out: Path) -> dict:
    """Predictions whose video is an array, with it written losslessly to ``videos/<token>/<k>.png``.

    The interchange file holds paths, not pixels; PNG keeps the pixels exact, so ``score`` of the file and a
    resumed run see what ``evaluate`` saw. Frames already written (with their prediction shard) are reused;
    the other predictions are returned unchanged.
    """
    result = {}
    for token, p in predictions.items():
        if isinstance(p.video, np.ndarray):
            folder = out / VIDEOS / safe_name(token)
            existing = [folder / f"{k:04d}.png" for k in range(len(p.video))]
            frames = (tuple(map(str, existing)) if all(f.exists() for f in existing)
                      else _write_frames(p.video, folder))
            p = Prediction(p.token, p.trajectory, p.dt_s, video=frames, mode=p.mode, meta=p.meta)
        result[token] = p
    return result


# ------------------------------------------------------------------------------------------------ shards
class ShardStore:
    """The prediction shards of an unfinished ``evaluate`` run, recorded with their sha256 in a manifest."""

    def __init__(self, out: Path, fingerprint: dict):
        self.out, self.folder, self.fingerprint = out, out / PARTIAL, json_options(fingerprint)
        manifest = self.folder / MANIFEST
        shards = sorted(self.folder.glob("predictions-*.parquet")) if self.folder.exists() else []
        if manifest.exists():
            try:
                self.manifest = json.loads(manifest.read_text())
            except json.JSONDecodeError as exc:
                raise RunDirectoryError(f"the unfinished run's manifest is not valid JSON ({exc.msg}); pass "
                                        "overwrite=True (--overwrite) to start afresh", path=str(manifest)) from None
            if self.manifest.get("fingerprint") != self.fingerprint:
                raise OutputExistsError("an unfinished run with another configuration is there; pass overwrite=True "
                                        "(--overwrite) to start afresh", path=str(out))
            log.info("resuming the unfinished run in %s", out)
        elif shards:
            raise RunDirectoryError(f"{len(shards)} prediction shards without a manifest (e.g. {shards[0].name}): "
                                    "their origin cannot be checked; pass overwrite=True (--overwrite) to start "
                                    "afresh", path=str(self.folder))
        else:
            self.manifest = {"fingerprint": self.fingerprint, "shards": {}}
            self._save()

    @property
    def resumed(self) -> int:
        """How many shards the run starts with (recorded by an earlier, interrupted run)."""
        return len(self.manifest["shards"])

    def _save(self) -> None:
        atomic_write_json(self.folder / MANIFEST, self.manifest)

    def _refuse(self, path: Path, why: str):
        raise RunDirectoryError(f"{why}; it was not written by this run as it is now: remove it or pass "
                                "overwrite=True (--overwrite) to start afresh", path=str(path))

    def read(self, name: str, tokens: Sequence[str]) -> dict | None:
        """The verified predictions of shard ``name`` (None when it was never recorded)."""
        path = self.folder / name
        entry = self.manifest["shards"].get(name)
        if entry is None:
            if path.exists():   # written, but the run died before recording it: predict the batch again
                path.unlink()
            return None
        if not path.exists():
            self._refuse(path, "a recorded prediction shard is missing")
        if file_sha256(path) != entry["sha256"]:
            self._refuse(path, "the prediction shard's sha256 differs from the one recorded")
        for rel, digest in entry["videos"].items():
            frame = self.out / rel
            if not frame.exists() or file_sha256(frame) != digest:
                self._refuse(frame, "a video frame of the shard is missing or altered")
        # the shard is this run's own, hash-verified file: its video paths may point anywhere (e.g. GT frames)
        done = read_predictions(path, video_roots=[os.sep])
        if list(done) != list(tokens):
            self._refuse(path, "the shard does not hold this batch's tokens")
        return done

    def write(self, name: str, predictions: Mapping[str, Prediction]) -> None:
        """Write shard ``name`` (videos as PNG frames) and record it with its hashes."""
        stored = videos_to_files(predictions, self.out)
        path = self.folder / name
        write_predictions(path, stored)
        videos = {}
        for p in stored.values():
            if isinstance(p.video, tuple) and p.video and Path(p.video[0]).is_relative_to(self.out):
                for f in p.video:
                    videos[Path(f).relative_to(self.out).as_posix()] = file_sha256(f)
        self.manifest["shards"][name] = {"sha256": file_sha256(path), "videos": videos}
        self._save()


def predict_all(model, samples: Sequence[Sample], *, mode: str = "trajectory", batch_size: int = 64,
                shards: ShardStore | None = None, timing: dict | None = None) -> dict:
    """``{token: Prediction}`` for every sample, in batches, checking the model answers every token.

    The model gets each sample's :class:`~vatools.schema.ModelInput` (the past only); a privileged oracle
    (:func:`is_privileged`) gets the samples. With ``shards``, each batch is recorded as it completes and
    batches recorded before are read back (verified) instead of predicted: an interrupted run resumes.
    ``timing["predict_s"]`` accumulates the time spent in ``model.predict`` (not in storing its outputs).
    """
    privileged = is_privileged(model)
    out: dict[str, Prediction] = {}
    batches = range(0, len(samples), batch_size)
    for i in progress(batches, desc=f"predict {getattr(model, 'name', '')}", unit="batch"):
        batch = samples[i:i + batch_size]
        name = f"predictions-{i:08d}-{len(batch):05d}.parquet"
        done = None if shards is None else shards.read(name, [s.token for s in batch])
        if done is not None:
            out.update(done)
            continue
        started = time.perf_counter()
        preds = model.predict(batch if privileged else [s.model_input() for s in batch], mode=mode)
        if timing is not None:
            timing["predict_s"] = timing.get("predict_s", 0.0) + time.perf_counter() - started
        if len(preds) != len(batch):
            raise PredictionsFileError(f"model {model.name!r} returned {len(preds)} predictions for {len(batch)} "
                                       "samples")
        for s, p in zip(batch, preds, strict=True):
            if p.token != s.token:
                raise PredictionsFileError(f"model {model.name!r} returned token {p.token!r} for this sample",
                                           token=s.token)
            out[p.token] = p
        if shards is not None:
            shards.write(name, {p.token: p for p in preds})
    return out


def is_privileged(model) -> bool:
    """Whether ``model`` declares itself an oracle that sees the ground truth (``privileged = True``)."""
    from .registry import PrivilegedModel

    return isinstance(model, PrivilegedModel) and model.privileged is True


def finish(summary: dict, rows: list, predictions: Mapping[str, Prediction], out: Path | None, *,
           files: Mapping[str, str] = (), samples: Sequence[Sample] = ()) -> RunResult:
    """The run's result; with ``out``, its directory, ``summary.json`` last.

    Writes the predictions (videos as PNG frames), the families' files, ``config.json``,
    ``per_sample.parquet``, the report (tables, plots, ``report.html``), then ``summary.json``; then removes
    the unfinished run's shards. A failure before the summary leaves an unfinished run that resumes.
    """
    result = RunResult(summary, rows)
    if out is None:
        return result
    out.mkdir(parents=True, exist_ok=True)
    write_predictions(out / PREDICTIONS, videos_to_files(predictions, out))
    for rel, text in dict(files).items():
        atomic_write(out / rel, text)
    write_run(out, result, summary=False)
    try:
        from .report import write_report
        write_report(out, result, {s.token: s for s in samples}, predictions)
    except ImportError as exc:  # matplotlib (the plot extra) absent: the run itself is complete
        log.warning("report.html skipped: %s", exc)
    write_run(out, result, summary=True)
    if (out / PARTIAL).exists():
        shutil.rmtree(out / PARTIAL)
    return result
