"""NAVSIM submission pickles, read as they are, without NAVSIM or nuplan-devkit installed.

NAVSIM's ``run_create_submission_pickle.py`` writes ``{"team_name", "authors", "email", "institution",
"country / region", "predictions": [{token: Trajectory}]}``, where ``Trajectory`` is the dataclass
``navsim.common.dataclasses.Trajectory`` (``poses``: ``(8, 3)`` float32 (x, y, heading) in the ego rear-axle
frame of the current frame at 0.5 s ... 4.0 s, and ``trajectory_sampling``: nuPlan's ``TrajectorySampling``
with ``num_poses``, ``time_horizon``, ``interval_length``). A plain pickle ``{token: Trajectory}`` or
``{token: (8, 3) array}`` (0.5 s spacing) is read too.

The pickle goes through the restricted unpickler: the two classes above become :class:`StandIn` objects
holding their pickled fields, and any other class is refused by name, so nothing runs. Every problem is
reported with its token (a wrong shape, a sampling that is not 8 poses at 0.5 s, a non-finite pose).
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vatools.errors import DatasetError

from .common import StandIn, load_pickle

NAVSIM_DT_S = 0.5
NAVSIM_POSES = 8
META_KEYS = ("team_name", "authors", "email", "institution", "country / region")


class Trajectory(StandIn):
    """Stands in for ``navsim.common.dataclasses.Trajectory`` (``poses``, ``trajectory_sampling``)."""

    foreign = "navsim.common.dataclasses.Trajectory"


class TrajectorySampling(StandIn):
    """Stands in for nuPlan's ``TrajectorySampling`` (``num_poses``, ``time_horizon``, ``interval_length``)."""

    foreign = "nuplan.planning.simulation.trajectory.trajectory_sampling.TrajectorySampling"


STAND_INS = {("navsim.common.dataclasses", "Trajectory"): Trajectory,
             ("nuplan.planning.simulation.trajectory.trajectory_sampling", "TrajectorySampling"): TrajectorySampling}


@dataclass
class Submission:
    """A submission's metadata, its trajectories ``{token: (poses (N, 3), dt_s)}`` and its problems."""

    path: str
    meta: dict
    trajectories: dict[str, tuple[np.ndarray, float]] = field(default_factory=dict)
    problems: list[tuple[str | None, str]] = field(default_factory=list)


def read_submission(path) -> Submission:
    """Read a NAVSIM submission pickle (or a ``{token: trajectory}`` pickle); see the module docstring.

    Raises:
        DatasetError: the file is missing, not a pickle, names a class outside the stand-ins, or is not shaped
            like a submission. Per-token problems are collected in ``Submission.problems`` instead.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError("submission file not found", path=str(path))
    try:
        data = load_pickle(path, stand_ins=STAND_INS)
    except pickle.UnpicklingError as exc:
        message = str(exc) if str(exc).startswith("refusing") else f"not a readable pickle ({exc})"
        raise DatasetError(message, path=str(path)) from None
    except (EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError) as exc:
        raise DatasetError(f"not a readable pickle ({type(exc).__name__}: {exc})"[:300], path=str(path)) from None
    if isinstance(data, dict) and "predictions" in data:
        parts = data["predictions"]
        if not isinstance(parts, list) or not all(isinstance(p, dict) for p in parts):
            raise DatasetError("'predictions' must be a list of {token: Trajectory} dicts", path=str(path),
                               field="predictions")
        meta = {k: data[k] for k in META_KEYS if k in data}
    elif isinstance(data, dict):
        parts, meta = [data], {}
    else:
        raise DatasetError(f"a submission is a dict, got {type(data).__name__}", path=str(path))
    sub = Submission(str(path), meta)
    for part in parts:
        for token, value in part.items():
            if not isinstance(token, str):
                sub.problems.append((None, f"a prediction key is not a token string: {token!r}"[:200]))
                continue
            if token in sub.trajectories:
                sub.problems.append((token, "predicted twice"))
                continue
            poses, dt, problem = _trajectory(value)
            if problem is not None:
                sub.problems.append((token, problem))
            else:
                sub.trajectories[token] = (poses, dt)
    return sub


def _trajectory(value) -> tuple[np.ndarray, float, str | None]:
    dt = NAVSIM_DT_S
    if isinstance(value, Trajectory):
        sampling = getattr(value, "trajectory_sampling", None)
        if sampling is not None:
            interval = getattr(sampling, "interval_length", None)
            n = getattr(sampling, "num_poses", None)
            if interval is None or n is None:
                return np.zeros(0), 0.0, "trajectory_sampling lacks interval_length or num_poses"
            if n != NAVSIM_POSES or abs(float(interval) - NAVSIM_DT_S) > 1e-9:
                return np.zeros(0), 0.0, (f"trajectory_sampling is {n} poses at {interval} s; NAVSIM scores "
                                          f"{NAVSIM_POSES} poses at {NAVSIM_DT_S} s")
            dt = float(interval)
        value = getattr(value, "poses", None)
    if not isinstance(value, np.ndarray) or value.dtype.kind not in "fiu":
        return np.zeros(0), 0.0, f"poses must be a numeric array, got {type(value).__name__}"
    if value.shape != (NAVSIM_POSES, 3):
        return np.zeros(0), 0.0, f"poses have shape {value.shape}, expected ({NAVSIM_POSES}, 3) (x, y, heading)"
    poses = value.astype(np.float64)
    if not np.isfinite(poses).all():
        return np.zeros(0), 0.0, f"poses hold a non-finite value at pose {int(np.argmin(np.isfinite(poses).all(1)))}"
    return poses, float(dt), None
