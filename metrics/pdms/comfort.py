"""NAVSIM v1 comfort checks on simulated ego states (``pdm_comfort_metrics.py``).

Signals come from ``(..., n, 11)`` states (columns as :mod:`.simulation`) sampled every
``dt_s``. Every signal is Savitzky-Golay filtered along time (scipy, ``mode="interp"``) and rounded to 8
decimals; a check passes when **every** sample lies strictly inside its bound. The windows are NAVSIM's
effective ones: 41 for accelerations; 8 (smoothing) then 41 (derivative) for jerks; 5 for yaw rate and yaw
acceleration (NAVSIM's caller's window is not forwarded there). Windows are clamped to ``n``.
"""

from __future__ import annotations

import numpy as np

from ..errors import MetricError
from .simulation import AX, AY, HEADING

#: Check names in the order of :func:`comfort_checks`' last axis.
COMFORT_CHECKS = ("lon_acceleration", "lat_acceleration", "jerk_magnitude", "lon_jerk", "yaw_acceleration",
                  "yaw_rate")
MIN_LON_ACCEL, MAX_LON_ACCEL = -4.05, 2.40
MAX_ABS_LAT_ACCEL = 4.89
MAX_ABS_JERK = 8.37
MAX_ABS_LON_JERK = 4.13
MAX_ABS_YAW_ACCEL = 1.93
MAX_ABS_YAW_RATE = 0.95
ACCEL_WINDOW, JERK_SMOOTH_WINDOW, YAW_WINDOW = 41, 8, 5
DECIMALS = 8


def _sg(y, window: int, order: int, deriv: int = 0, delta: float = 1.0):
    window = min(window, y.shape[-1])
    if order >= window:
        raise MetricError(f"comfort: {y.shape[-1]} samples are too few for a polynomial of order {order}")
    from scipy.signal import savgol_filter  # deferred: scipy.signal takes ~0.8 s to import

    return np.round(savgol_filter(y, window, order, deriv=deriv, delta=delta, axis=-1), DECIMALS)


def unwrap_heading(heading) -> np.ndarray:
    """NAVSIM's phase unwrap: ``u_k = h_k - 2 pi * sum_{j<k} round((h_{j+1} - h_j) / 2 pi)``."""
    h = np.asarray(heading, np.float64)
    turns = np.round(np.diff(h, axis=-1) / (2 * np.pi))
    adjust = np.concatenate([np.zeros(h.shape[:-1] + (1,)), np.cumsum(turns, axis=-1)], axis=-1)
    return h - 2 * np.pi * adjust


def comfort_signals(states, dt_s: float = 0.1) -> dict[str, np.ndarray]:
    """The six filtered signals ``(..., n)`` NAVSIM bounds, keyed by :data:`COMFORT_CHECKS`."""
    s = np.asarray(states, np.float64)
    n = s.shape[-2]
    if n < 2:
        raise MetricError("comfort needs at least two states")
    delta = float(np.mean(np.diff(np.arange(n) * dt_s)))
    ax, ay = s[..., AX], s[..., AY]
    heading = unwrap_heading(s[..., HEADING])

    def jerk(signal):
        return _sg(_sg(signal, JERK_SMOOTH_WINDOW, 2), ACCEL_WINDOW, 2, deriv=1, delta=delta)

    return {
        "lon_acceleration": _sg(ax, ACCEL_WINDOW, 2),
        "lat_acceleration": _sg(ay, ACCEL_WINDOW, 2),
        "jerk_magnitude": jerk(np.hypot(ax, ay)),
        "lon_jerk": jerk(ax),
        "yaw_acceleration": _sg(heading, YAW_WINDOW, 3, deriv=2, delta=delta),
        "yaw_rate": _sg(heading, YAW_WINDOW, 2, deriv=1, delta=delta),
    }


def comfort_checks(states, dt_s: float = 0.1) -> np.ndarray:
    """``(..., 6)`` booleans, True where the check passes, in the order of :data:`COMFORT_CHECKS`."""
    sig = comfort_signals(states, dt_s)
    bounds = {
        "lon_acceleration": (MIN_LON_ACCEL, MAX_LON_ACCEL),
        "lat_acceleration": (-MAX_ABS_LAT_ACCEL, MAX_ABS_LAT_ACCEL),
        "jerk_magnitude": (-MAX_ABS_JERK, MAX_ABS_JERK),
        "lon_jerk": (-MAX_ABS_LON_JERK, MAX_ABS_LON_JERK),
        "yaw_acceleration": (-MAX_ABS_YAW_ACCEL, MAX_ABS_YAW_ACCEL),
        "yaw_rate": (-MAX_ABS_YAW_RATE, MAX_ABS_YAW_RATE),
    }
    return np.stack([((sig[name] > lo) & (sig[name] < hi)).all(-1) for name, (lo, hi) in
                     ((k, bounds[k]) for k in COMFORT_CHECKS)], -1)
