"""NAVSIM comfort checks on simulated ego states (``pdm_comfort_metrics.py``), v1 and v2, and v2's two-frame EC.

Signals come from ``(..., n, 11)`` states (columns as :mod:`.simulation`) sampled every
``dt_s``. Every signal is Savitzky-Golay filtered along time (scipy, ``mode="interp"``) and rounded to 8
decimals; a check passes when **every** sample lies strictly inside its bound. The windows are NAVSIM's
effective ones (clamped to ``n``):

* v1 (tag v1.1): 41 for accelerations; 8 (smoothing) then 41 (derivative) for jerks; 5 for yaw rate and yaw
  acceleration (NAVSIM's caller's window is not forwarded there). Accelerations are the rear axle's.
* v2 (main): 8 for accelerations; 8 then 15 for jerks; 5 for the yaw terms. The longitudinal and lateral
  accelerations (and the longitudinal jerk) are taken at the vehicle centre through
  ``get_acceleration_shifted``, which adds ``d * (omega^2 + alpha)`` to ``ax`` only (``d`` = rear axle to
  centre; the lateral term of a displacement along x is 0 there), so ``ay`` is unchanged; the jerk magnitude
  still uses the rear axle's ``hypot(ax, ay)``, as NAVSIM does.

Two-frame extended comfort (:func:`extended_comfort`, v2's EC): the RMS of the differences of acceleration
magnitude, jerk magnitude, yaw rate and yaw acceleration between the overlapping parts of two consecutive
frames' simulated trajectories must be <= 0.7 m/s², 0.5 m/s³, 0.1 rad/s, 0.1 rad/s² (its yaw acceleration is
fitted with order 2, not 3: ``extract_features`` does not pass the order).
"""

from __future__ import annotations

import numpy as np

from ..errors import MetricError
from .simulation import ANG_ACC, ANG_VEL, AX, AY, HEADING, REAR_AXLE_TO_CENTER_M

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
#: (acceleration window, jerk derivative window) per NAVSIM version; the jerk smoothing and yaw windows agree
WINDOWS = {1: (ACCEL_WINDOW, ACCEL_WINDOW), 2: (8, 15)}
DECIMALS = 8
#: v2's two-frame extended comfort: RMS bounds (inclusive) on the differences of these signals
EXTENDED_COMFORT_BOUNDS = {"acceleration": 0.7, "jerk": 0.5, "yaw_rate": 0.1, "yaw_acceleration": 0.1}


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


def _delta(n: int, dt_s: float) -> float:
    return float(np.mean(np.diff(np.arange(n) * dt_s)))


def comfort_signals(states, dt_s: float = 0.1, version: int = 1) -> dict[str, np.ndarray]:
    """The six filtered signals ``(..., n)`` NAVSIM bounds, keyed by :data:`COMFORT_CHECKS`."""
    s = np.asarray(states, np.float64)
    n = s.shape[-2]
    if n < 2:
        raise MetricError("comfort needs at least two states")
    if version not in WINDOWS:
        raise MetricError(f"comfort: unknown NAVSIM version {version!r}; expected one of {sorted(WINDOWS)}")
    accel_window, jerk_window = WINDOWS[version]
    delta = _delta(n, dt_s)
    ax, ay = s[..., AX], s[..., AY]
    heading = unwrap_heading(s[..., HEADING])
    # v2 reads x/y accelerations at the vehicle centre (see the module docstring); the magnitude stays rear-axle
    ax_xy = ax + REAR_AXLE_TO_CENTER_M * (s[..., ANG_VEL] ** 2 + s[..., ANG_ACC]) if version == 2 else ax

    def jerk(signal):
        return _sg(_sg(signal, JERK_SMOOTH_WINDOW, 2), jerk_window, 2, deriv=1, delta=delta)

    return {
        "lon_acceleration": _sg(ax_xy, accel_window, 2),
        "lat_acceleration": _sg(ay, accel_window, 2),
        "jerk_magnitude": jerk(np.hypot(ax, ay)),
        "lon_jerk": jerk(ax_xy),
        "yaw_acceleration": _sg(heading, YAW_WINDOW, 3, deriv=2, delta=delta),
        "yaw_rate": _sg(heading, YAW_WINDOW, 2, deriv=1, delta=delta),
    }


def comfort_checks(states, dt_s: float = 0.1, version: int = 1) -> np.ndarray:
    """``(..., 6)`` booleans, True where the check passes, in the order of :data:`COMFORT_CHECKS`."""
    sig = comfort_signals(states, dt_s, version)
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


def extended_comfort_rms(current, previous, overlap_shift: int, dt_s: float = 0.1) -> dict[str, np.ndarray]:
    """RMS differences ``(...)`` between two consecutive frames' simulated states (NAVSIM v2's EC signals).

    ``current`` and ``previous`` are ``(..., n, 11)``; the previous frame started ``overlap_shift`` steps
    earlier, so ``current[:-shift]`` and ``previous[shift:]`` cover the same times.
    """
    cur, prev = np.asarray(current, np.float64), np.asarray(previous, np.float64)
    if cur.shape != prev.shape or not 0 < overlap_shift < cur.shape[-2] - 1:
        raise MetricError(f"extended comfort: states {cur.shape} and {prev.shape} with overlap shift "
                          f"{overlap_shift} do not overlap")
    pair = np.stack([cur[..., :-overlap_shift, :], prev[..., overlap_shift:, :]])
    n = pair.shape[-2]
    delta = _delta(n, dt_s)
    accel = _sg(np.hypot(pair[..., AX], pair[..., AY]), WINDOWS[2][0], 2)
    heading = unwrap_heading(pair[..., HEADING])
    features = {"acceleration": accel,
                "jerk": _sg(accel, WINDOWS[2][1], 2, deriv=1, delta=delta),
                "yaw_rate": _sg(heading, YAW_WINDOW, 2, deriv=1, delta=delta),
                "yaw_acceleration": _sg(heading, YAW_WINDOW, 2, deriv=2, delta=delta)}
    return {k: np.sqrt(np.mean((v[0] - v[1]) ** 2, axis=-1)) for k, v in features.items()}


def extended_comfort(current, previous, overlap_shift: int, dt_s: float = 0.1) -> np.ndarray:
    """NAVSIM v2's two-frame extended comfort ``(...)``: every RMS difference within its bound (inclusive)."""
    rms = extended_comfort_rms(current, previous, overlap_shift, dt_s)
    return np.logical_and.reduce([rms[k] <= bound for k, bound in EXTENDED_COMFORT_BOUNDS.items()])
