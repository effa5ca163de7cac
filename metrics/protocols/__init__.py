"""Named, versioned protocol files: the single source of every convention a metric number depends on.

Layout: ``protocols/<family>/<name>.json`` for the families :data:`FAMILIES`. Each file holds at least
``name`` (equal to the file name), an integer ``version`` and a ``description``; the other fields are the
constants the family's code reads (planning conventions, PDMS weights and thresholds, FID/FVD resize and
size, consistency alignment). Exactly one file per family carries ``"default": true``.

>>> names("fvd")
('fvd_tfhub', 'fvd_tfhub_8f', 'fvd_tfhub_pool1024')
>>> load("fid", "fid_clean")["resize"]
'bicubic_pil'
>>> identity(load("pdms", "navsim_v1.1"))
{'name': 'navsim_v1.1', 'version': 1}
"""

from __future__ import annotations

import copy
import difflib
import json
from functools import cache
from importlib import resources

from ..errors import MetricError

FAMILIES = ("planning", "pdms", "fid", "fvd", "consistency")


class ProtocolError(MetricError):
    """An unknown protocol family or name, or a malformed protocol file."""


def _check_family(family: str) -> None:
    if family not in FAMILIES:
        raise ProtocolError(f"unknown protocol family {family!r}; expected one of {FAMILIES}")


@cache
def _records(family: str) -> dict[str, dict]:
    folder = resources.files(__name__).joinpath(family)
    out = {}
    for entry in folder.iterdir():
        if not entry.name.endswith(".json"):
            continue
        stem = entry.name[:-len(".json")]
        try:
            record = json.loads(entry.read_text())
        except json.JSONDecodeError as exc:
            raise ProtocolError(f"protocols/{family}/{entry.name}: invalid JSON ({exc.msg})") from None
        if record.get("name") != stem or not isinstance(record.get("version"), int):
            raise ProtocolError(f"protocols/{family}/{entry.name}: needs 'name' = {stem!r} and an integer "
                                "'version'")
        out[stem] = record
    defaults = [n for n, r in out.items() if r.get("default")]
    if len(defaults) != 1:
        raise ProtocolError(f"protocols/{family}: exactly one file must be the default, found {defaults}")
    return out


def names(family: str) -> tuple[str, ...]:
    """The protocol names of ``family``: its default first, then the others in alphabetical order."""
    _check_family(family)
    records = _records(family)
    first = default(family)
    return (first, *sorted(n for n in records if n != first))


def default(family: str) -> str:
    """The name of ``family``'s default protocol."""
    _check_family(family)
    return next(n for n, r in _records(family).items() if r.get("default"))


def load(family: str, name: str) -> dict:
    """A copy of the JSON record of protocol ``name`` of ``family`` (unknown names suggest the closest)."""
    _check_family(family)
    records = _records(family)
    if name not in records:
        close = difflib.get_close_matches(str(name), list(records), n=2, cutoff=0.5)
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        raise ProtocolError(f"unknown {family} protocol {name!r}{hint} (known: {', '.join(names(family))})")
    return copy.deepcopy(records[name])


def identity(record: dict) -> dict:
    """``{"name", "version"}`` of a protocol record: what every metric record and summary carries."""
    return {"name": record["name"], "version": record["version"]}
