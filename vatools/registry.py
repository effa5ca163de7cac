"""Plugin registries backed by Python entry points.

Groups: ``vatools.models`` (world-action models), ``vatools.loaders`` (datasets), ``vatools.features``
(feature extractors for FID/FVD) and ``vatools.metric_families`` (:class:`vatools.families.MetricFamily`
subclasses). vatools registers its own built-ins through its ``pyproject.toml`` in
the same groups, so a third-party package is found exactly the way the built-ins are::

    [project.entry-points."vatools.models"]
    my_model = "my_package.model:MyModel"

Entry points are only imported when a name is looked up. A model entry point is a class or factory
called with keyword options (``create_model("constant_velocity")``); it returns an object with ``name``,
``modes`` and ``predict(samples, mode) -> list[Prediction]`` (:class:`WorldActionModel`).
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Protocol, runtime_checkable

from .errors import RegistryError


@runtime_checkable
class WorldActionModel(Protocol):
    """What a model plugin returns: see DESIGN §7."""

    name: str
    modes: tuple[str, ...]

    def predict(self, samples: Sequence[Any], mode: str = "trajectory") -> list[Any]:
        """One prediction per sample, in order, for ``mode``."""


@runtime_checkable
class LabelledModel(Protocol):
    """Optional: ``label`` is the name tables print for the model (e.g. a paper's ablation name)."""

    label: str


@runtime_checkable
class PrivilegedModel(Protocol):
    """Optional: ``privileged = True`` for an oracle that must see the ground truth.

    Such a model gets the whole :class:`~vatools.schema.Sample`; every other model gets a
    :class:`~vatools.schema.ModelInput`. Its runs are marked privileged in the summary and tables, and never
    marked best.
    """

    privileged: bool


@runtime_checkable
class CheckpointedModel(Protocol):
    """Optional: the weights in use (``checkpoint`` path and its ``checkpoint_sha256``) for the run record."""

    checkpoint: str | None
    checkpoint_sha256: str | None


@runtime_checkable
class TrainableModel(Protocol):
    """Optional, on the registered class or factory: a trainer for ``vatools train MODEL``.

    ``train(config, samples, out, *, resume, **overrides)`` trains the model and returns a record with
    ``checkpoint``, ``sha256`` and ``final_loss``.
    """

    def train(self, config: str, samples: Sequence[Any], out: Any, *, resume: bool = False,
              **overrides: Any) -> dict:
        """Train ``config`` on ``samples`` into ``out``; returns the training record."""


@dataclass(frozen=True)
class PluginInfo:
    """One registered plugin."""

    kind: str
    name: str
    target: str
    distribution: str
    version: str


class Registry:
    """Lazy name -> object lookup over one entry-point group, plus in-process registrations."""

    def __init__(self, kind: str, group: str):
        self.kind = kind
        self.group = group
        self._entry_points: dict[str, metadata.EntryPoint] | None = None
        self._local: dict[str, tuple[Any, str]] = {}
        self._loaded: dict[str, Any] = {}

    def refresh(self) -> None:
        """Forget the cached entry points (after installing a plugin in a running process)."""
        self._entry_points = None
        self._loaded.clear()

    def _scan(self) -> dict[str, metadata.EntryPoint]:
        if self._entry_points is None:
            found: dict[str, metadata.EntryPoint] = {}
            for ep in metadata.entry_points(group=self.group):
                previous = found.get(ep.name)
                if previous is not None and previous.value != ep.value:
                    raise RegistryError(
                        f"{self.kind} {ep.name!r} is registered twice in {self.group!r}: "
                        f"{previous.value} ({_dist_name(previous)}) and {ep.value} ({_dist_name(ep)})")
                found[ep.name] = ep
            self._entry_points = found
        return self._entry_points

    def register(self, name: str, obj: Any, *, source: str = "(in-process)") -> None:
        """Register ``obj`` under ``name`` for this process only (notebooks, tests)."""
        self._local[name] = (obj, source)
        self._loaded.pop(name, None)

    def unregister(self, name: str) -> None:
        """Remove an in-process registration."""
        self._local.pop(name, None)
        self._loaded.pop(name, None)

    def names(self) -> list[str]:
        """Every registered name (entry points and in-process)."""
        return sorted(set(self._scan()) | set(self._local))

    def __contains__(self, name: str) -> bool:
        return name in self._local or name in self._scan()

    def get(self, name: str) -> Any:
        """The registered object (class or factory) for ``name``; unknown names raise :class:`RegistryError`."""
        if name in self._local:
            return self._local[name][0]
        if name in self._loaded:
            return self._loaded[name]
        eps = self._scan()
        if name not in eps:
            known = self.names()
            close = difflib.get_close_matches(name, known, n=3, cutoff=0.5)
            hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            raise RegistryError(f"unknown {self.kind} {name!r}.{hint} Registered {self.kind}s: "
                                f"{', '.join(known) or '(none)'} (`vatools ls` lists them).")
        try:
            obj = eps[name].load()
        except Exception as exc:  # a broken plugin must not look like an unknown one
            raise RegistryError(f"{self.kind} {name!r} ({eps[name].value}) failed to import: {exc}") from exc
        self._loaded[name] = obj
        return obj

    def info(self) -> list[PluginInfo]:
        """Every registered plugin with the distribution and version that provides it."""
        rows = []
        for name, ep in self._scan().items():
            dist = ep.dist
            rows.append(PluginInfo(self.kind, name, ep.value, _dist_name(ep),
                                   dist.version if dist is not None else "?"))
        for name, (obj, source) in self._local.items():
            target = f"{getattr(obj, '__module__', '?')}:{getattr(obj, '__qualname__', repr(obj))}"
            rows.append(PluginInfo(self.kind, name, target, source, "-"))
        return sorted(rows, key=lambda r: r.name)


def _dist_name(ep: metadata.EntryPoint) -> str:
    return ep.dist.metadata["Name"] if ep.dist is not None else "?"


models = Registry("model", "vatools.models")
loaders = Registry("loader", "vatools.loaders")
features = Registry("feature", "vatools.features")
metric_families = Registry("metric family", "vatools.metric_families")
REGISTRIES = {"models": models, "loaders": loaders, "features": features, "metric_families": metric_families}


def create_model(name: str, **options: Any) -> WorldActionModel:
    """Instantiate the model plugin ``name`` with keyword ``options``."""
    factory: Callable[..., Any] = models.get(name)
    model = factory(**options)
    for attr in ("name", "modes", "predict"):
        if not hasattr(model, attr):
            raise RegistryError(f"model {name!r} ({factory!r}) has no {attr!r}: it does not implement "
                                "the WorldActionModel protocol")
    return model


def model_takes(name: str, option: str) -> bool:
    """Whether the model plugin ``name``'s factory has a keyword parameter ``option`` (e.g. ``device``)."""
    import inspect

    try:
        params = inspect.signature(models.get(name)).parameters
    except (TypeError, ValueError):
        return False
    return option in params and params[option].kind in (inspect.Parameter.KEYWORD_ONLY,
                                                        inspect.Parameter.POSITIONAL_OR_KEYWORD)


def open_dataset(name: str, **options: Any):
    """Instantiate the loader plugin ``name`` with keyword ``options`` (``root``, ``split`` …)."""
    return loaders.get(name)(**options)
