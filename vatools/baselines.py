"""Baseline model plugins: ``constant_velocity`` (a real baseline) and ``ground_truth`` (an oracle).

Both follow the :class:`vatools.registry.WorldActionModel` protocol and are registered through vatools'
own entry points, exactly as a third-party model would be.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import ConfigError
from .schema import Prediction, Sample


class ConstantVelocityModel:
    """Extrapolates the current ego velocity ``(vx, vy)`` (ego frame) in a straight line, heading kept.

    Args:
        horizon: number of future steps; default: each sample's GT horizon.
        dt_s: step length; default: each sample's ``trajectory_dt_s``.
    """

    name = "constant_velocity"
    modes = ("trajectory",)

    def __init__(self, *, horizon: int | None = None, dt_s: float | None = None):
        self.horizon = horizon
        self.dt_s = dt_s

    def predict(self, samples: Sequence[Sample], mode: str = "trajectory") -> list[Prediction]:
        """Straight-line predictions at each sample's ego velocity (``trajectory`` mode only)."""
        _check_mode(self, mode)
        out = []
        for s in samples:
            T = self.horizon or s.horizon
            dt = self.dt_s or s.trajectory_dt_s
            t = dt * np.arange(1, T + 1)
            traj = np.zeros((T, 3))
            traj[:, :2] = t[:, None] * s.ego_velocity[None, :]
            out.append(Prediction(token=s.token, trajectory=traj, dt_s=dt, mode=mode))
        return out


class GroundTruthModel:
    """An oracle that returns each sample's GT future.

    The trajectory (zero displacement), and in ``video``/``joint`` mode the GT future frames, which makes
    the video-action consistency of this oracle the paper's GT-reference row.
    """

    name = "ground_truth"
    modes = ("trajectory", "video", "joint")
    #: an oracle: it receives the whole Sample, ground truth included, and its runs are marked privileged
    privileged = True

    def predict(self, samples: Sequence[Sample], mode: str = "trajectory") -> list[Prediction]:
        """Each sample's GT future (and in video/joint modes its GT future frames)."""
        _check_mode(self, mode)
        out = []
        for s in samples:
            video = s.future_frames if mode != "trajectory" and s.future_frames else None
            out.append(Prediction(token=s.token, trajectory=s.trajectory, dt_s=s.trajectory_dt_s, video=video,
                                  mode=mode))
        return out


def _check_mode(model, mode: str) -> None:
    if mode not in model.modes:
        raise ConfigError(f"model {model.name!r} supports modes {model.modes}, not {mode!r}")
