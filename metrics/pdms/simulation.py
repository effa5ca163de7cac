"""NAVSIM v1 trajectory simulation without nuplan-devkit: 8-pose plan -> 10 Hz reference -> LQR + bicycle rollout.

Conventions (NAVSIM v1.1, ``navsim/planning/simulation/planner/pdm_planner/simulation``):

* Global (map) frame, metres, radians; the ego pose is its **rear axle**.
* ``initial_state`` is a 7-vector: rear-axle x, y, yaw (global), then vx, vy, ax, ay in the ego frame
  (NAVSIM's ``ego_dynamic_state``).
* A plan is ``(8, 3)`` ego-frame poses (x, y, heading) at 0.5 ... 4.0 s, cast to float32 as NAVSIM does.
* States are ``(..., 41, 11)`` at 0.0 ... 4.0 s (10 Hz) in NAVSIM's column order :data:`STATE_COLUMNS`.

Every function is vectorised over leading batch axes (proposals, scenes): the per-step Python loop runs
40 times per call whatever the batch size, so scoring many scenes at once is what makes it fast.
"""

from __future__ import annotations

import numpy as np

from ..errors import MetricError

#: NAVSIM's ``StateIndex`` order.
STATE_COLUMNS = ("x", "y", "heading", "vx", "vy", "ax", "ay", "steering_angle", "steering_rate",
                 "angular_velocity", "angular_acceleration")
X, Y, HEADING, VX, VY, AX, AY, STEER, STEER_RATE, ANG_VEL, ANG_ACC = range(11)

PLAN_POSES = 8
PLAN_DT_S = 0.5
NUM_STATES = 41
DT_S = 0.1

# nuPlan's Chrysler Pacifica (vehicle_parameters.get_pacifica_parameters)
WHEEL_BASE_M = 3.089
EGO_WIDTH_M = 2.297
EGO_FRONT_M = 4.049   # rear axle to the front bumper
EGO_REAR_M = 1.127    # rear axle to the rear bumper
EGO_LENGTH_M = EGO_FRONT_M + EGO_REAR_M
REAR_AXLE_TO_CENTER_M = EGO_LENGTH_M / 2 - EGO_REAR_M

# batch_lqr.py / batch_lqr_utils.py / batch_kinematic_bicycle.py defaults
TRACKING_HORIZON = 10
Q_LONGITUDINAL, R_LONGITUDINAL = 10.0, 1.0
Q_LATERAL = (1.0, 10.0, 0.0)
R_LATERAL = 1.0
JERK_PENALTY = 1e-4
CURVATURE_RATE_PENALTY = 1e-2
INITIAL_CURVATURE_PENALTY = 1e-10
STOPPING_GAIN = 0.5
STOPPING_VELOCITY = 0.2
ACCEL_TIME_CONSTANT_S = 0.2
STEERING_TIME_CONSTANT_S = 0.05
MAX_STEERING_RAD = np.pi / 3


def wrap(angle):
    """Angles to (-pi, pi]."""
    return np.angle(np.exp(1j * np.asarray(angle, np.float64)))


def check_plan(poses, token: str | None = None) -> np.ndarray:
    """``poses`` as a float32 ``(..., 8, 3)`` array, or a ValueError naming ``token``."""
    arr = np.asarray(poses)
    where = f"scene {token!r}: " if token is not None else ""
    if arr.ndim < 2 or arr.shape[-2:] != (PLAN_POSES, 3):
        raise MetricError(f"{where}a NAVSIM plan is {PLAN_POSES} poses (x, y, heading) at 0.5 s steps, "
                         f"got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise MetricError(f"{where}the plan has non-finite values")
    return arr.astype(np.float32)


def check_initial_state(initial_state, token: str | None = None) -> np.ndarray:
    """The initial state as a finite float64 7-vector, or an error naming ``token``."""
    arr = np.asarray(initial_state, np.float64)
    where = f"scene {token!r}: " if token is not None else ""
    if arr.shape[-1:] != (7,):
        raise MetricError(f"{where}initial_state is (x, y, yaw, vx, vy, ax, ay), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise MetricError(f"{where}initial_state has non-finite values")
    return arr


def initial_state_row(initial_state) -> np.ndarray:
    """The 11-column state of the logged ego at t = 0 (steering and angular terms 0, as NavSimScenario)."""
    s = np.asarray(initial_state, np.float64)
    row = np.zeros(s.shape[:-1] + (11,))
    row[..., :7] = s
    return row


def relative_to_absolute(initial_state, poses) -> np.ndarray:
    """Compose ego-frame ``(..., N, 3)`` poses onto the rear-axle pose of ``initial_state`` (float64)."""
    s = np.asarray(initial_state, np.float64)
    p = np.asarray(poses).astype(np.float64)
    x0, y0, h0 = s[..., 0:1], s[..., 1:2], s[..., 2:3]
    c, sn = np.cos(h0), np.sin(h0)
    gx = x0 + c * p[..., 0] - sn * p[..., 1]
    gy = y0 + sn * p[..., 0] + c * p[..., 1]
    return np.stack([gx, gy, h0 + p[..., 2]], -1)


def interpolate_trajectory(initial_state, poses) -> np.ndarray:
    """The 41 reference states (0 ... 4 s at 10 Hz) NAVSIM builds from an 8-pose plan.

    The logged state at t = 0 is prepended to the plan's knots, which carry zero velocity and acceleration;
    x, y, vx, vy, ax, ay are interpolated linearly and the heading by unwrap -> linear -> wrap. Columns 7-10
    are 0. Returns ``(..., 41, 11)``.
    """
    s = check_initial_state(initial_state)
    plan = check_plan(poses)
    knots = np.zeros(np.broadcast_shapes(s.shape[:-1], plan.shape[:-2]) + (PLAN_POSES + 1, 11))
    knots[..., 0, :] = initial_state_row(s)
    knots[..., 1:, :3] = relative_to_absolute(s, plan)
    knots[..., :, HEADING] = np.unwrap(knots[..., :, HEADING], axis=-1)
    # 41 samples between 9 knots: sample k lies in knot interval k // 5 at fraction (k % 5) / 5
    steps = int(round(PLAN_DT_S / DT_S))
    k = np.arange(NUM_STATES)
    lo = np.minimum(k // steps, PLAN_POSES - 1)
    frac = ((k - lo * steps) / steps)[:, None]
    out = knots[..., lo, :] * (1.0 - frac) + knots[..., lo + 1, :] * frac
    out[..., HEADING] = wrap(out[..., HEADING])
    out[..., 7:] = 0.0
    return out


def _cumulative_design(n: int, dt: float) -> np.ndarray:
    """``(n, n)`` map from (initial value, n-1 rates) to the n values ``v_k = v0 + dt * sum_{j<k} rate_j``."""
    m = np.zeros((n, n))
    m[:, 0] = 1.0
    m[:, 1:] = dt * np.tril(np.ones((n, n - 1)), -1)
    return m


def fit_velocity_curvature(reference_poses, dt_s: float = DT_S) -> tuple[np.ndarray, np.ndarray]:
    """Regularised least-squares velocity and curvature profiles of ``(..., 41, 3)`` reference poses.

    Returns ``(velocity, curvature)``, each ``(..., 40)``: one value per displacement between poses.
    Velocity: ``dxy_k = dt v_k (cos h_k, sin h_k)`` with h_k the heading at the displacement's start and
    ``v_k = v0 + dt * sum_{j<k} a_j``; penalty ``1e-4 (sum_{k<=36} a_k^2 + (a_38 - a_37)^2)``, v0 free.
    Curvature: ``wrap(h_{k+1} - h_k) = dt v_k kappa_k``; penalty ``1e-2 sum kappa_rate^2 + 1e-10 kappa0^2``.
    """
    poses = np.asarray(reference_poses, np.float64)
    n = poses.shape[-2] - 1
    design = _cumulative_design(n, dt_s)                                   # (40, 40)
    heading = poses[..., :-1, 2]
    dxy = np.diff(poses[..., :2], axis=-2)                                 # (..., 40, 2)
    # rows: x displacements then y displacements
    a_x = dt_s * np.cos(heading)[..., :, None] * design
    a_y = dt_s * np.sin(heading)[..., :, None] * design
    a_mat = np.concatenate([a_x, a_y], axis=-2)                            # (..., 80, 40)
    y_vec = np.concatenate([dxy[..., 0], dxy[..., 1]], axis=-1)            # (..., 80)
    penalty = np.zeros((n, n))
    idx = np.arange(1, n - 2)                                              # a_0 ... a_36
    penalty[idx, idx] = JERK_PENALTY
    penalty[n - 2:, n - 2:] += JERK_PENALTY * np.array([[1.0, -1.0], [-1.0, 1.0]])
    at = np.swapaxes(a_mat, -1, -2)
    sol = np.linalg.solve(at @ a_mat + penalty, (at @ y_vec[..., None]))[..., 0]
    velocity = sol @ design.T                                              # (..., 40)

    dh = wrap(np.diff(poses[..., 2], axis=-1))                             # (..., 40)
    c_mat = dt_s * velocity[..., :, None] * design                          # (..., 40, 40)
    c_pen = np.zeros((n, n))
    c_pen[0, 0] = INITIAL_CURVATURE_PENALTY
    c_pen[np.arange(1, n), np.arange(1, n)] = CURVATURE_RATE_PENALTY
    ct = np.swapaxes(c_mat, -1, -2)
    csol = np.linalg.solve(ct @ c_mat + c_pen, (ct @ dh[..., None]))[..., 0]
    curvature = csol @ design.T
    return velocity, curvature


def _lateral_command(error, v, a_cmd, curvature_profile, dt_s: float):
    """One-step LQR steering rate held over the horizon, cost on the terminal error only (R = 1).

    ``error (..., 3)`` = (lateral error, heading error, steering angle); ``curvature_profile (..., H)``.
    Forward-Euler model ``e_{j+1} = A_j e_j + B u + g_j`` with ``A_j = [[1, v_j dt, 0], [0, 1, v_j dt / L],
    [0, 0, 1]]``, ``B = (0, 0, dt)``, ``g_j = (0, -v_j kappa_j dt, 0)`` and ``v_j = v + a_cmd dt j``.
    """
    horizon = curvature_profile.shape[-1]
    free = error.copy()                           # Phi e0 + G: the response to u = 0
    gamma = np.zeros_like(error)                  # Gamma: the response to u = 1 from a zero error
    for j in range(horizon):
        vj = v + a_cmd * dt_s * j
        a01, a12 = vj * dt_s, vj * dt_s / WHEEL_BASE_M
        free = np.stack([free[..., 0] + a01 * free[..., 1],
                         free[..., 1] + a12 * free[..., 2] - vj * curvature_profile[..., j] * dt_s,
                         free[..., 2]], -1)
        gamma = np.stack([gamma[..., 0] + a01 * gamma[..., 1],
                          gamma[..., 1] + a12 * gamma[..., 2],
                          gamma[..., 2] + dt_s], -1)
    q = np.asarray(Q_LATERAL)
    return -(gamma * q * free).sum(-1) / ((gamma * q * gamma).sum(-1) + R_LATERAL)


def simulate(reference_states, initial_state, dt_s: float = DT_S) -> np.ndarray:
    """Track ``(..., 41, 11)`` reference states from ``initial_state`` with NAVSIM's LQR + kinematic bicycle.

    Only x, y, heading of the reference are used. Returns the ``(..., 41, 11)`` simulated states; row 0 is the
    logged initial state (its vy, ay kept), later rows have vy = ay = 0 as in NAVSIM's bicycle model.
    """
    ref = np.asarray(reference_states, np.float64)
    init = check_initial_state(initial_state)
    batch = np.broadcast_shapes(ref.shape[:-2], init.shape[:-1])
    ref = np.broadcast_to(ref, batch + ref.shape[-2:])
    n = ref.shape[-2]
    v_fit, k_fit = fit_velocity_curvature(ref[..., :3], dt_s)
    n_fit = v_fit.shape[-1]
    states = np.zeros(batch + (n, 11))
    states[..., 0, :] = initial_state_row(np.broadcast_to(init, batch + (7,)))
    # one-step longitudinal LQR over the horizon (B = 10 x 0.1 s = 1 s): a = q B / (q B^2 + r) (v_ref - v)
    b_lon = TRACKING_HORIZON * dt_s
    long_gain = Q_LONGITUDINAL * b_lon / (Q_LONGITUDINAL * b_lon ** 2 + R_LONGITUDINAL)
    for k in range(n - 1):
        cur = states[..., k, :]
        ref_idx = min(k + TRACKING_HORIZON, n_fit - 1)
        v_ref = v_fit[..., ref_idx]
        # curvatures k .. ref_idx - 1, padded with the value at the reference index
        cols = np.minimum(np.arange(k, k + TRACKING_HORIZON), ref_idx)
        kappa = k_fit[..., cols]
        v = cur[..., VX]
        a_track = long_gain * (v_ref - v)
        r = ref[..., k, :]
        dx, dy = cur[..., X] - r[..., X], cur[..., Y] - r[..., Y]
        error = np.stack([-np.sin(r[..., HEADING]) * dx + np.cos(r[..., HEADING]) * dy,
                          wrap(cur[..., HEADING] - r[..., HEADING]), cur[..., STEER]], -1)
        u_track = _lateral_command(error, v, a_track, kappa, dt_s)
        stopping = (v_ref <= STOPPING_VELOCITY) & (v <= STOPPING_VELOCITY)
        a_cmd = np.where(stopping, -STOPPING_GAIN * (v - v_ref), a_track)
        u_cmd = np.where(stopping, 0.0, u_track)
        states[..., k + 1, :] = _bicycle_step(cur, a_cmd, u_cmd, dt_s)
    return states


def _bicycle_step(cur, a_cmd, u_cmd, dt_s: float) -> np.ndarray:
    """One forward-Euler step of NAVSIM's kinematic bicycle (rear axle) with first-order command lags."""
    nxt = np.zeros_like(cur)
    delta = cur[..., STEER]
    accel = cur[..., AX] + dt_s / (dt_s + ACCEL_TIME_CONSTANT_S) * (a_cmd - cur[..., AX])
    ideal = delta + dt_s * u_cmd
    lagged = delta + dt_s / (dt_s + STEERING_TIME_CONSTANT_S) * (ideal - delta)
    rate = (lagged - delta) / dt_s
    v, h = cur[..., VX], cur[..., HEADING]
    nxt[..., X] = cur[..., X] + dt_s * v * np.cos(h)
    nxt[..., Y] = cur[..., Y] + dt_s * v * np.sin(h)
    nxt[..., HEADING] = wrap(h + dt_s * v * np.tan(delta) / WHEEL_BASE_M)
    nxt[..., VX] = v + dt_s * accel
    nxt[..., AX] = accel
    nxt[..., STEER_RATE] = rate
    nxt[..., STEER] = np.clip(delta + dt_s * rate, -MAX_STEERING_RAD, MAX_STEERING_RAD)
    nxt[..., ANG_VEL] = nxt[..., VX] * np.tan(nxt[..., STEER]) / WHEEL_BASE_M
    nxt[..., ANG_ACC] = (nxt[..., ANG_VEL] - cur[..., ANG_VEL]) / dt_s
    return nxt


def ego_corners(states) -> np.ndarray:
    """``(..., 5, 2)`` Pacifica box points per state: front-left, rear-left, rear-right, front-right, centre."""
    s = np.asarray(states, np.float64)
    x, y, h = s[..., X], s[..., Y], s[..., HEADING]
    c, sn = np.cos(h), np.sin(h)
    cx, cy = x + REAR_AXLE_TO_CENTER_M * c, y + REAR_AXLE_TO_CENTER_M * sn
    half_l, half_w = EGO_LENGTH_M / 2, EGO_WIDTH_M / 2
    local = np.array([[half_l, half_w], [-half_l, half_w], [-half_l, -half_w], [half_l, -half_w], [0.0, 0.0]])
    px = cx[..., None] + c[..., None] * local[:, 0] - sn[..., None] * local[:, 1]
    py = cy[..., None] + sn[..., None] * local[:, 0] + c[..., None] * local[:, 1]
    return np.stack([px, py], -1)
