"""CPU monocular visual odometry with OpenCV: SIFT matches, essential matrix, relative scale by triangulation.

Per consecutive frame pair: SIFT features (wide-baseline, so 2 Hz clips work), brute-force k-NN matching
with Lowe's ratio test, a parallax gate (median displacement below ``min_parallax_px`` = no motion: the
step is the identity and flagged), ``findEssentialMat`` (5-point, RANSAC) and ``recoverPose``
(cheirality). The unit-length translation of each step is rescaled to the previous step's scale through
the points seen in three consecutive frames (median ratio of their triangulated depths in the shared
frame); without enough such points the previous step length is kept (flagged in ``diagnostics``).

Output: camera-to-world poses in OpenCV axes, the world is the first camera, the first step has unit
length. A frozen clip gives ``ok=False, reason="no_motion"`` with identity poses, never an exception.
"""

from __future__ import annotations

import numpy as np

from vatools.metrics.errors import MetricError

from .base import VOResult


def _grey(frame) -> np.ndarray:
    import cv2

    f = np.asarray(frame)
    if f.ndim == 3:
        f = cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2GRAY)
    if f.dtype != np.uint8:
        raise MetricError(f"frames must be uint8, got {f.dtype}")
    return f


class OpenCVVO:
    """Monocular SIFT visual odometry (see the module docstring)."""

    name = "opencv"

    def __init__(self, *, n_features: int = 3000, ratio: float = 0.75, min_parallax_px: float = 1.0,
                 min_inliers: int = 15, min_shared: int = 8, ransac_threshold_px: float = 1.0,
                 relative_scale: bool = True):
        self.n_features = n_features
        self.ratio = ratio
        self.min_parallax_px = min_parallax_px
        self.min_inliers = min_inliers
        self.min_shared = min_shared
        self.ransac_threshold_px = ransac_threshold_px
        self.relative_scale = relative_scale

    def _features(self, grey):
        import cv2

        sift = cv2.SIFT.create(self.n_features)
        kp, desc = sift.detectAndCompute(grey, None)
        pts = np.array([k.pt for k in kp], np.float64).reshape(-1, 2)
        return pts, desc

    def _match(self, d1, d2) -> np.ndarray:
        """``(M, 2)`` index pairs of ratio-test matches."""
        import cv2

        if d1 is None or d2 is None or len(d1) < 2 or len(d2) < 2:
            return np.zeros((0, 2), int)
        knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
        good = [(m[0].queryIdx, m[0].trainIdx) for m in knn
                if len(m) == 2 and m[0].distance < self.ratio * m[1].distance]
        return np.array(good, int).reshape(-1, 2)

    def _relative_pose(self, p1, p2, K):
        """(R, t_unit, inlier mask) taking camera-1 coordinates to camera-2, or a reason string."""
        import cv2

        if len(p1) < self.min_inliers:
            return "too_few_matches"
        if np.median(np.hypot(*(p2 - p1).T)) < self.min_parallax_px:
            return "no_motion"
        try:
            E, mask = cv2.findEssentialMat(p1, p2, K, method=cv2.RANSAC, prob=0.999,
                                           threshold=self.ransac_threshold_px)
            if E is None or E.shape[0] < 3 or E.shape[1] != 3:
                return "essential_matrix_failed"
            n_in, R, t, mask = cv2.recoverPose(E[:3], p1, p2, K, mask=mask)
        except cv2.error:  # degenerate configurations (e.g. near-zero parallax) raise inside the solver
            return "essential_matrix_failed"
        if n_in < self.min_inliers:
            return "too_few_inliers"
        return R, t.ravel(), mask.ravel().astype(bool)

    @staticmethod
    def _depths(K, R, t, p1, p2) -> tuple[np.ndarray, np.ndarray]:
        """Depths of triangulated points in camera 1 and camera 2 (translation ``t`` as given)."""
        import cv2

        P1 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
        P2 = K @ np.hstack([R, t[:, None]])
        X = cv2.triangulatePoints(P1, P2, p1.T, p2.T)
        X = (X[:3] / X[3]).T
        return X[:, 2], (X @ R.T + t)[:, 2]

    def estimate(self, frames, K, *, clip_id: str | None = None) -> VOResult:
        """Monocular VO on ``frames``: essential-matrix steps chained with triangulated relative scale."""
        K = np.asarray(K, np.float64)
        greys = [_grey(f) for f in frames]
        n = len(greys)
        T = np.tile(np.eye(4), (n, 1, 1))
        if n < 2:
            return VOResult(T, False, "too_few_frames", np.zeros(0, bool), "opencv-sift")
        feats = [self._features(g) for g in greys]
        step_ok = np.zeros(n - 1, bool)
        reasons: list[str | None] = []
        inliers, scale_from = [], []
        prev = None  # (matches of the previous step restricted to inliers, its R, scaled t)
        last_step = None
        length = 1.0
        for k in range(n - 1):
            (pts1, d1), (pts2, d2) = feats[k], feats[k + 1]
            m = self._match(d1, d2)
            p1, p2 = pts1[m[:, 0]], pts2[m[:, 1]]
            rel = self._relative_pose(p1, p2, K) if len(m) else "too_few_matches"
            if isinstance(rel, str):
                reasons.append(rel)
                inliers.append(0)
                scale_from.append("none")
                # no motion: the camera stays; any other failure: repeat the last estimated step
                T[k + 1] = T[k] if rel == "no_motion" or last_step is None else T[k] @ last_step
                prev = None
                continue
            R, t_unit, mask = rel
            step_ok[k] = True
            inliers.append(int(mask.sum()))
            m_in = m[mask]
            if prev is not None:
                # points seen in frames k-1, k, k+1: depth in frame k from both pairs fixes the scale ratio
                prev_m, prev_R, prev_t = prev
                shared, i_prev, i_now = np.intersect1d(prev_m[:, 1], m_in[:, 0], return_indices=True)
                if len(shared) >= self.min_shared:
                    _, z_prev = self._depths(K, prev_R, prev_t, feats[k - 1][0][prev_m[i_prev, 0]], pts1[shared])
                    z_now, _ = self._depths(K, R, t_unit, pts1[shared], pts2[m_in[i_now, 1]])
                    good = (z_prev > 0) & (z_now > 0)
                    if self.relative_scale and good.sum() >= self.min_shared:
                        length = float(np.median(z_prev[good] / z_now[good]))
                        scale_from.append("triangulation")
                    else:
                        scale_from.append("previous")
                else:
                    scale_from.append("previous")
            else:
                scale_from.append("unit" if k == 0 or not step_ok[:k].any() else "previous")
            t = t_unit * length
            prev = (m_in, R, t)
            step = np.eye(4)
            step[:3, :3] = R.T
            step[:3, 3] = -R.T @ t           # pose of camera k+1 in camera k
            T[k + 1] = T[k] @ step
            last_step = step
            reasons.append(None)
        ok = bool(step_ok.all())
        failures = [r for r in reasons if r]
        reason = None if ok else ("no_motion" if failures and all(r == "no_motion" for r in failures)
                                  else failures[0])
        return VOResult(T, ok, reason, step_ok, "opencv-sift",
                        {"inliers": inliers, "scale_from": scale_from, "step_reasons": reasons})
