"""Exceptions raised by vatools.

Every validation error is a subclass of :class:`ValueError`, so callers who only know the standard library
can still catch it. Messages start with where the problem is: the file, the sample token and the field
(or column) that is wrong, e.g. ``preds.parquet: token 'a1': column 'trajectory': row 3 has 2 values``.
"""

from __future__ import annotations


class VatoolsError(ValueError):
    """Base class of every vatools validation error.

    Args:
        message: what is wrong.
        path: the file concerned, if any.
        token: the sample token concerned, if any.
        field: the field or column concerned, if any.
    """

    _field_word = "field"

    def __init__(self, message: str, *, path: str | None = None, token: str | None = None,
                 field: str | None = None):
        self.path = None if path is None else str(path)
        self.token = token
        self.field = field
        where = []
        if path is not None:
            where.append(str(path))
        if token is not None:
            where.append(f"token {token!r}")
        if field is not None:
            where.append(f"{self._field_word} {field!r}")
        self.reason = message
        super().__init__(": ".join([*where, message]))


class SchemaError(VatoolsError):
    """A ``Sample``, ``Prediction``, ``Camera`` or ``AgentBoxes`` field has the wrong shape, dtype or value."""


class PredictionsFileError(VatoolsError):
    """A predictions file cannot be read or holds an invalid row."""

    _field_word = "column"

    def __init__(self, message: str, *, path: str | None = None, token: str | None = None,
                 column: str | None = None):
        super().__init__(message, path=path, token=token, field=column)

    @property
    def column(self) -> str | None:
        """The column concerned, if any (the ``field`` of the base class)."""
        return self.field


class DatasetError(VatoolsError):
    """A dataset file or record is missing or corrupt."""


class ConfigError(VatoolsError):
    """An option, argument or setting that vatools cannot use (the message names it and what is allowed)."""


class MediaError(VatoolsError):
    """An image or video file that cannot be decoded."""


class MissingFileError(VatoolsError, FileNotFoundError):
    """A file or folder that does not exist (also a :class:`FileNotFoundError`)."""


class RunDirectoryError(VatoolsError):
    """A run directory that is missing, unfinished, or holds another run."""


class OutputExistsError(RunDirectoryError, FileExistsError):
    """An output (a run, a dataset folder) is already there and would be replaced (pass ``overwrite``)."""


class RegistryError(LookupError):
    """An unknown plugin name; the message suggests the closest registered names."""


class MissingExtraError(ImportError):
    """An optional dependency is missing; the message gives the exact install command."""
