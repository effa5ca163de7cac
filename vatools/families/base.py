"""The metric-family interface: one shape for every metric area between predictions and a run summary.

A family (planning, PDMS, consistency, video quality, or a third party's) declares what it needs and how it
is tabulated, and computes in two steps that an executor can split:

1. ``select(context, samples, predictions)`` picks the samples it scores (or returns a reason to skip);
2. ``shard(context, samples, predictions) -> state`` runs on any part of them, on any worker; the state is
   small and picklable (accumulator states, per-token rows);
3. ``merge(states) -> FamilyResult`` combines the shards' states in order into metric records, per-token
   rows, protocol records and skip reasons.

Families register in the entry-point group ``vatools.metric_families`` (the built-ins too), each under its
``name``; the runner loops over them on one executor. Metric records carry their protocol as
``{"name", "version"}`` and the unit and direction the family's accumulator declares.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

from vatools.errors import ConfigError, PredictionsFileError


@dataclass
class ScoringContext:
    """What every shard may read besides its samples and predictions: the dataset's loader (picklable)."""

    loader: Any

    @property
    def dataset_name(self) -> str:
        """The loader's ``name`` (or its class name)."""
        return getattr(self.loader, "name", type(self.loader).__name__)


@dataclass
class FamilyResult:
    """What a family adds to a run.

    Attributes:
        metrics: ``summary.json`` metric records by name.
        rows: per-token values to add to ``per_sample.parquet`` (``{token: {column: value}}``).
        protocols: ``summary.protocols`` entries (each with ``name`` and ``version``).
        skipped: metric name -> why it was not computed.
        files: run-directory relative path -> text written beside the summary (e.g. NAVSIM's CSV).
    """

    metrics: dict = field(default_factory=dict)
    rows: dict = field(default_factory=dict)
    protocols: dict = field(default_factory=dict)
    skipped: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Column:
    """One column of a paper table.

    The metric ``key``, its ``title``, a ``scale`` (100 for percent) and ``digits``. An ``optional`` column
    is left out of a table none of whose runs has its metric (e.g. v1's comfort in an EPDMS table).
    """

    key: str
    title: str
    scale: float = 1.0
    digits: int = 2
    optional: bool = False


@dataclass(frozen=True)
class TableLayout:
    """A paper table of runs.

    ``columns`` of metric keys (``style="columns"``), or one metric per dataset column plus their
    average (``style="per_dataset"``, the consistency table).
    """

    name: str
    caption: str
    columns: tuple[Column, ...]
    style: str = "columns"


class MetricFamily(ABC):
    """Base class of metric families (see the module docstring).

    Class attributes:
        name: the family's registered name (``--metrics`` choices, ``summary.protocols`` key).
        requires: what a prediction must carry to be scored: ``{"trajectory"}``, ``{"video"}`` or both.
        Options: a dataclass of the family's settings (``family_options={name: {...}}`` in the Python API,
            ``--metric-option NAME.KEY=VALUE`` on the command line).
        layouts: the paper tables the family's metrics appear in.
        metric_names: the keys its skip reasons use (default: ``(name,)``).
        in_process: shards run in the calling process (families that load large networks).
        max_shards: the most shards to split into (None: as many as the executor has workers for).
    """

    name: ClassVar[str] = ""
    requires: ClassVar[frozenset] = frozenset({"trajectory"})
    Options: ClassVar[type] = type(None)
    layouts: ClassVar[tuple[TableLayout, ...]] = ()
    metric_names: ClassVar[tuple[str, ...]] = ()
    in_process: ClassVar[bool] = False
    max_shards: ClassVar[int | None] = None

    def __init__(self, options: Any = None):
        self.options = self.make_options(options)

    @classmethod
    def make_options(cls, options: Any = None):
        """The family's ``Options`` from None, an ``Options`` instance or a mapping of its fields."""
        if cls.Options is type(None):
            if options:
                raise ConfigError(f"metric family {cls.name!r} takes no options, got {options!r}")
            return None
        if options is None:
            return cls.Options()
        if isinstance(options, cls.Options):
            return options
        if not isinstance(options, Mapping):
            raise ConfigError(f"metric family {cls.name!r}: options must be a mapping, got {options!r}")
        known = {f.name for f in dataclasses.fields(cls.Options)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ConfigError(f"metric family {cls.name!r}: unknown options {unknown}; known: {sorted(known)}")
        return cls.Options(**options)

    def prepare(self, context: ScoringContext) -> None:  # noqa: B027 - an optional hook, empty by default
        """Resolve settings that depend on the dataset (called once, before :meth:`select`)."""

    def skip_keys(self) -> tuple[str, ...]:
        """The ``skipped`` keys this family reports under."""
        return self.metric_names or (self.name,)

    def select(self, context: ScoringContext, samples: Sequence, predictions: Mapping):
        """The samples to score, or a ``str`` saying why the family is skipped.

        The default keeps the samples whose prediction has everything in :attr:`requires`; a run where some
        predictions have a trajectory and others not is an error for a family that needs trajectories.
        """
        if "trajectory" in self.requires:
            missing = [s.token for s in samples if predictions[s.token].trajectory is None]
            if missing and len(missing) < len(samples):
                raise PredictionsFileError("some predictions have a trajectory and others not", token=missing[0],
                                           column="trajectory")
            if missing:
                return "the model returned no trajectories (video mode)"
        if "video" in self.requires:
            samples = [s for s in samples if predictions[s.token].video is not None]
            if not samples:
                return "the model returned no video (use --mode joint or --mode video)"
        return list(samples)

    def check(self, context: ScoringContext, samples: Sequence, predictions: Mapping) -> list:
        """Problems (:class:`vatools.io.Problem`) that would stop :meth:`shard` on these selected samples.

        ``vatools validate`` and ``vatools score`` both run this, so a file one accepts the other scores.
        """
        return []

    @abstractmethod
    def shard(self, context: ScoringContext, samples: Sequence, predictions: Mapping) -> dict:
        """The state of one part of the selected samples (picklable; runs on an executor worker)."""

    @abstractmethod
    def merge(self, states: Sequence[dict]) -> FamilyResult:
        """The family's result from the states of every shard, in sample order."""

    def config(self) -> dict:
        """The family's settings as JSON-safe values (recorded in ``summary.config``)."""
        if self.options is None:
            return {}
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self.options).items()}


def video_file_problems(prediction) -> list:
    """Problems of a prediction's video files (a file or folder that does not exist)."""
    import os

    from vatools.io import Problem

    video = prediction.video
    if isinstance(video, (str, os.PathLike)) and not os.path.exists(video):
        return [Problem(f"video not found: {video}", token=prediction.token, column="video_path")]
    if isinstance(video, tuple):
        missing = [f for f in video if isinstance(f, (str, os.PathLike)) and not os.path.exists(f)]
        if missing:
            return [Problem(f"{len(missing)} video frame file(s) not found, e.g. {missing[0]}",
                            token=prediction.token, column="video_frames")]
    return []


def metric_info(accumulator: Any, key: str) -> tuple[str | None, bool]:
    """``(unit, higher_is_better)`` of metric ``key`` as ``accumulator`` declares it.

    ``accumulator`` is a class or an instance with ``METRIC_INFO``; the longest matching key prefix wins.
    """
    table = getattr(accumulator, "METRIC_INFO", {})
    best = max((p for p in table if key.startswith(p)), key=len, default=None)
    if best is None:
        raise KeyError(f"{type(accumulator).__name__} declares no unit/direction for metric {key!r}")
    return table[best]
