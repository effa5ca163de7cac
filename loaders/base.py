"""The interface every loader implements: a token-indexed collection of samples.

Subclasses provide ``_all_tokens()`` and ``_load(token)``. ``get`` raises
:class:`vatools.errors.DatasetError` naming the token for an unknown token, and for missing or corrupt
files; iteration with ``on_error="skip"`` skips such samples and records each one in ``failures`` (token,
file and reason), so nothing is dropped silently.

Optional capabilities a loader may have, declared as protocols the runner checks with ``isinstance``:
:class:`SupportsPDMScenes` (``pdm_scene(token)``: the raw PDMS record of a sample, or None) and
:class:`DeclaresEgoBox` (``ego_box``: the dataset's ego footprint for the ``vatools`` planning preset).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from vatools.errors import ConfigError, DatasetError, SchemaError, VatoolsError
from vatools.schema import ModelInput, Sample, Targets

ON_ERROR = ("raise", "skip")


@runtime_checkable
class SupportsPDMScenes(Protocol):
    """A dataset with NAVSIM PDMS inputs.

    ``pdm_scene(token)`` returns a mapping with the fields of :class:`vatools.metrics.pdms.PDMScene`
    (global frame; see that class), or None when the sample has no scene (e.g. less than 5 s of future).
    Loaders return raw records and never import the scorer. A loader whose records are costly to read may
    also offer ``has_pdm_scene(token) -> bool``, which the PDMS family uses to check plans without reading.
    """

    def pdm_scene(self, token: str) -> Mapping | None:
        """The PDMS record of ``token`` (fields of ``PDMScene``, global frame), or None."""


@runtime_checkable
class DeclaresEgoBox(Protocol):
    """A dataset that states its ego footprint.

    ``ego_box = {"length_m", "width_m", "offset_m"}`` (offset: box centre ahead of the trajectory point),
    or None when the dataset does not know it.
    """

    ego_box: Mapping | None


@dataclass(frozen=True)
class LoadFailure:
    """A sample that could not be loaded."""

    token: str
    path: str | None
    reason: str


class SampleIndex(ABC):
    """Base class of loaders: ``tokens()``, ``get(token)``, ``len()``, iteration, ``failures``."""

    name = "dataset"
    splits: tuple[str, ...] = ()
    on_error = "raise"

    @abstractmethod
    def _all_tokens(self) -> list[str]:
        """Every token of the dataset (split), in order."""

    @abstractmethod
    def _load(self, token: str) -> Sample:
        """The :class:`~vatools.schema.Sample` of a known token (raises DatasetError for bad files)."""

    @property
    def failures(self) -> list[LoadFailure]:
        """Samples that could not be loaded with ``on_error="skip"``: token, file and reason."""
        if not hasattr(self, "_failures"):
            self._failures: list[LoadFailure] = []
        return self._failures

    def tokens(self, require_history: bool = False, require_future: bool = False) -> list[str]:
        """Tokens in dataset order; optionally only those with full history frames / a full future."""
        tokens = self._all_tokens()
        if not (require_history or require_future):
            return tokens
        keep = []
        for t in tokens:
            s = self._load(t)
            history = np.asarray(s.history_valid, bool)
            if require_history and not (len(history) and history.all()):
                continue
            if require_future and not s.trajectory_valid.all():
                continue
            keep.append(t)
        return keep

    def inputs(self, token: str) -> ModelInput:
        """What a model may see of ``token`` (:meth:`vatools.schema.Sample.model_input`)."""
        return self.get(token).model_input()

    def targets(self, token: str) -> Targets:
        """What ``token`` is scored against (:meth:`vatools.schema.Sample.targets`)."""
        return self.get(token).targets()

    def get(self, token: str) -> Sample:
        """The sample of ``token``.

        A malformed record (a missing field, a wrong shape, a value the data model refuses) is a
        :class:`DatasetError` naming the token, never a traceback.
        """
        if token not in self._token_set():
            raise DatasetError(f"unknown token in {self.name} (split {getattr(self, 'split', None)!r})",
                               token=token)
        try:
            return self._load(token)
        except DatasetError as exc:
            if exc.token is None:
                raise DatasetError(exc.reason, path=exc.path, token=token, field=exc.field) from exc
            raise
        except SchemaError as exc:
            raise DatasetError(f"invalid sample: {exc.reason}", token=token, field=exc.field) from exc
        except VatoolsError:
            raise
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise DatasetError(f"malformed record ({type(exc).__name__}: {exc})", token=token) from exc

    def _token_set(self) -> set[str]:
        if getattr(self, "_token_set_cache", None) is None:
            self._token_set_cache = set(self._all_tokens())
        return self._token_set_cache

    def __len__(self) -> int:
        return len(self._all_tokens())

    def __contains__(self, token: str) -> bool:
        return token in self._token_set()

    def iter_samples(self, tokens: Iterable[str] | None = None) -> Iterator[Sample]:
        """Samples of ``tokens`` (default all); failures are raised or recorded per ``on_error``."""
        if self.on_error not in ON_ERROR:
            raise ConfigError(f"on_error must be one of {ON_ERROR}, got {self.on_error!r}")
        for token in self._all_tokens() if tokens is None else tokens:
            try:
                yield self.get(token)
            except DatasetError as exc:
                if self.on_error == "raise" or exc.token is None:
                    raise
                self.failures.append(LoadFailure(token, exc.path, exc.reason))

    def __iter__(self) -> Iterator[Sample]:
        return self.iter_samples()
