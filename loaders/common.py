"""Helpers the dataset loaders share: quaternions and yaw conventions, flat SE(2) frames, safe pickles.

Quaternions are ``(w, x, y, z)``. Two yaw formulas are in use by the anchors and differ when roll or pitch
are large (they agree to ~0.002° on real, nearly flat data):

* :func:`yaw_zyx` = ``atan2(2(wz + xy), 1 - 2(y² + z²))``: the heading of the rotated x axis (nuScenes
  devkit ``quaternion_yaw``, UniAD, VAD); :func:`vatools.frames.yaw_from_quaternion` is the same formula.
* :func:`yaw_pyquaternion` = ``atan2(2(wz - xy), 1 - 2(y² + z²))``: pyquaternion's ``yaw_pitch_roll[0]``
  (NAVSIM's ``_build_ego_status`` and OpenScene).
"""

from __future__ import annotations

import importlib
import pickle

import numpy as np

from vatools.errors import ConfigError, DatasetError
from vatools.frames import yaw_from_quaternion

yaw_zyx = yaw_from_quaternion


def choice(name: str, value, allowed) -> None:
    """Refuse a loader option outside ``allowed`` with a :class:`ConfigError` naming it."""
    if value not in allowed:
        raise ConfigError(f"{name} must be one of {tuple(allowed)}, got {value!r}")


def numbers(record, key: str, length: int, *, token: str | None, path=None, table: str = "record") -> np.ndarray:
    """``record[key]`` as ``length`` finite floats, or a :class:`DatasetError` naming the file, token and field."""
    where = dict(token=token, path=None if path is None else str(path), field=f"{table}.{key}")
    if not isinstance(record, dict) or key not in record or record[key] is None:
        raise DatasetError(f"the {table} has no {key!r}", **where)
    try:
        value = np.asarray(record[key], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise DatasetError(f"{key!r} is not a list of numbers: {record[key]!r}"[:200], **where) from None
    if value.shape != (length,):
        raise DatasetError(f"{key!r} has {value.size} values, expected {length}", **where)
    if not np.isfinite(value).all():
        raise DatasetError(f"{key!r} holds a non-finite value: {value.tolist()}", **where)
    return value


def quaternion(record, key: str, *, token: str | None, path=None, table: str = "record") -> np.ndarray:
    """``record[key]`` as a finite, non-zero ``(w, x, y, z)`` quaternion (a :class:`DatasetError` otherwise)."""
    q = numbers(record, key, 4, token=token, path=path, table=table)
    if np.linalg.norm(q) < 1e-9:
        raise DatasetError(f"{key!r} is a zero quaternion", token=token, path=None if path is None else str(path),
                           field=f"{table}.{key}")
    return q


def yaw_pyquaternion(q) -> np.ndarray:
    """Yaw of ``(..., 4)`` (w, x, y, z) quaternions by pyquaternion's ``yaw_pitch_roll[0]`` formula."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z - x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_matrix(q) -> np.ndarray:
    """``(3, 3)`` rotation of a unit ``(w, x, y, z)`` quaternion (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def transform(rotation_q, translation) -> np.ndarray:
    """``(4, 4)`` homogeneous transform from a quaternion and a translation."""
    T = np.eye(4)
    T[:3, :3] = quaternion_matrix(rotation_q)
    T[:3, 3] = np.asarray(translation, np.float64)[:3]
    return T


def command_from_future(xy_end, valid: bool, threshold_m: float = 2.0) -> str:
    """UniAD/VAD's command from the last valid GT future point (ego frame, y left): privileged information."""
    if not valid:
        return "straight"
    y = float(xy_end[1])
    return "left" if y >= threshold_m else ("right" if y <= -threshold_m else "straight")


def on_grid(timestamps_us, dt_s: float, tolerance_s: float) -> np.ndarray:
    """Whether each timestamp lies on ``t0 + k dt`` (k = its index) within ``tolerance_s``; the first is t0.

    A False entry marks a dropped or inserted frame: steps from there on are not at the nominal spacing.
    """
    t = np.asarray(timestamps_us, np.float64) * 1e-6
    expected = t[0] + dt_s * np.arange(len(t))
    ok = np.abs(t - expected) <= tolerance_s
    return np.logical_and.accumulate(ok)


# ------------------------------------------------------------------------------------------ safe pickles
class StandIn:
    """A light stand-in for a foreign class met in a pickle (a NAVSIM or nuPlan dataclass).

    Unpickling creates it with ``object.__new__`` and sets its attributes from the pickled state (a dict, or
    a ``(dict, slots)`` pair); nothing of the foreign class is imported or run. ``foreign`` names the class.
    """

    foreign = "?"

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 2:
            state = {**(state[0] or {}), **(state[1] or {})}
        if not isinstance(state, dict) or not all(isinstance(k, str) for k in state):
            raise pickle.UnpicklingError(f"unexpected pickled state for {self.foreign}")
        self.__dict__.update(state)

    def __repr__(self) -> str:
        return f"<stand-in for {self.foreign}: {sorted(self.__dict__)}>"


class RestrictedUnpickler(pickle.Unpickler):
    """Loads builtin containers, numpy arrays, dtypes and scalars; refuses every other global by name.

    Nothing outside the allow-list is imported or called, so a pickle whose ``__reduce__`` names
    ``os.system`` (or anything else) raises before it can run. ``stand_ins`` maps ``(module, qualname)`` of
    allowed foreign classes to :class:`StandIn` subclasses that take their place.
    """

    def __init__(self, file, *, stand_ins=None):
        super().__init__(file)
        self.stand_ins = dict(stand_ins or {})

    ALLOWED = {
        ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
        ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),   # pickle protocol 5
        ("numpy", "ndarray"), ("numpy", "dtype"), ("_codecs", "encode"),
        ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "complex"),
        ("collections", "OrderedDict"),
    }

    def find_class(self, module, name):
        """Resolve a global the pickle names, refusing everything outside the allowed set."""
        if (module, name) in self.stand_ins:
            return self.stand_ins[(module, name)]
        if (module, name) not in self.ALLOWED:
            raise pickle.UnpicklingError(f"refusing to load global {module}.{name}: only builtin containers and "
                                         "numpy arrays are allowed in dataset pickles")
        if module.startswith("numpy"):
            try:
                multiarray = importlib.import_module("numpy._core.multiarray")
            except ImportError:  # numpy < 2
                multiarray = importlib.import_module("numpy.core.multiarray")
            if name == "_frombuffer":
                return _frombuffer
            return getattr(multiarray, name) if name in ("_reconstruct", "scalar") else getattr(np, name)
        if module == "_codecs":
            import codecs
            return codecs.encode
        if module == "collections":
            import collections
            return collections.OrderedDict
        import builtins
        return getattr(builtins, name)


def _frombuffer(buffer, dtype, shape, order):
    """Numpy's protocol-5 array reconstruction (a copy of the bytes, never an object array)."""
    dtype = np.dtype(dtype)
    if dtype.hasobject:
        raise pickle.UnpicklingError("refusing an object array packed as raw bytes")
    return np.frombuffer(buffer, dtype=dtype).reshape(shape, order=order).copy()


def load_pickle(path, *, stand_ins=None):
    """Unpickle ``path`` with :class:`RestrictedUnpickler` (and its ``stand_ins``)."""
    with open(path, "rb") as f:
        return RestrictedUnpickler(f, stand_ins=stand_ins).load()
