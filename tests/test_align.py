"""Umeyama alignment: recovery of random similarities, degenerate cases, batching."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vatools.dpvo_bridge.align import AlignFlag, AlignmentError, apply, fit, rotation_angle, umeyama
from vatools.dpvo_bridge.consistency import consistency_error


def random_rotation(rng, d):
    q, r = np.linalg.qr(rng.normal(size=(d, d)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([2, 3]), st.integers(3, 12))
def test_recovers_random_similarity(seed, d, n):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(n, d)) * rng.uniform(0.1, 50)
    s, R, t = rng.uniform(0.01, 100), random_rotation(rng, d), rng.normal(size=d) * 20
    dst = s * src @ R.T + t
    r = umeyama(src, dst)
    assert r.flags == 0
    assert np.isclose(r.s, s, rtol=1e-9)
    assert np.allclose(r.R, R, atol=1e-9)
    assert np.allclose(r.t, t, atol=1e-9 * max(1.0, np.abs(t).max(), s * np.abs(src).max()))
    assert np.allclose(apply(src, r.s, r.R, r.t), dst, atol=1e-8 * max(1.0, np.abs(dst).max()))


def test_se_alignment_keeps_scale_one():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(8, 3))
    R = random_rotation(rng, 3)
    r = umeyama(src, src @ R.T + 1.0, with_scale=False)
    assert r.s == 1.0 and np.allclose(r.R, R)


def test_mirrored_trajectory_keeps_its_error_under_sim2():
    # a left turn and its mirror image (a right turn): a proper rotation cannot map one onto the other
    k = np.linspace(0, np.pi / 2, 8)
    left = np.stack([10 * np.sin(k), 10 * (1 - np.cos(k))], -1)
    right = left * [1, -1]
    r = consistency_error(right, left)
    assert r.per_sample[0] > 1.0
    assert np.linalg.det(fit(right, left).R) == pytest.approx(1.0)


def test_batched_equals_loop():
    rng = np.random.default_rng(1)
    for d in (2, 3):
        src = rng.normal(size=(5, 7, 9, d))
        dst = rng.normal(size=(5, 7, 9, d))
        w = (rng.random((5, 7, 9)) > 0.2).astype(float)
        batched = umeyama(src, dst, weights=w)
        for i in range(5):
            for j in range(7):
                one = umeyama(src[i, j], dst[i, j], weights=w[i, j])
                assert np.isclose(batched.s[i, j], one.s) and np.allclose(batched.R[i, j], one.R)
                assert np.allclose(batched.t[i, j], one.t)


@pytest.mark.parametrize("alignment", ["sim", "se", "scale_only", "origin_sim", "translation"])
def test_passes_over_the_batch_equal_one_pass(monkeypatch, alignment):
    # the fit runs in passes of at most CHUNK trajectories: 13 trajectories in passes of 5 (an uneven split,
    # with degenerate and masked ones in different passes) give the one-pass result to round-off (the Jacobi
    # sweeps stop on the pass's worst matrix, so a pass may take one more rotation of round-off size)
    import vatools.dpvo_bridge.align as align

    rng = np.random.default_rng(4)
    for d in (2, 3):
        src, dst = rng.normal(size=(13, 6, d)), rng.normal(size=(13, 6, d))
        src[2] = src[2, :1]                      # no motion in the estimate (one point for the anchored fits)
        w = np.ones((13, 6))
        w[np.arange(13), rng.integers(0, 6, 13)] = 0.0
        w[7, 1:] = 0.0                           # too few points
        src[9, w[9] == 0] = np.nan               # NaN filler at masked points
        one = fit(src, dst, alignment, weights=w)
        monkeypatch.setattr(align, "CHUNK", 5)
        passes = fit(src, dst, alignment, weights=w)
        monkeypatch.undo()
        assert np.array_equal(one.flags, passes.flags)
        assert np.allclose(one.s, passes.s, rtol=0, atol=1e-13, equal_nan=True)
        # 2 and 7 have rank-deficient C in 3-D: the maximising rotation is not unique, any proper one will do
        unique = np.ones(13, bool)
        unique[[2, 7]] = d == 2
        for a, b in ((one.R, passes.R), (one.t, passes.t)):
            assert np.allclose(a[unique], b[unique], rtol=0, atol=1e-13, equal_nan=True)
        R = passes.R[~unique & np.isfinite(passes.s)]
        assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(d), atol=1e-12) and np.allclose(np.linalg.det(R), 1)


def test_2d_closed_form_equals_svd_recipe():
    # the 2-D closed form and the SVD recipe (written out here) agree: tr(D S) = hypot(a, b)
    rng = np.random.default_rng(2)
    src, dst = rng.normal(size=(100, 8, 2)), rng.normal(size=(100, 8, 2))
    r = umeyama(src, dst)
    xc, yc = src - src.mean(1, keepdims=True), dst - dst.mean(1, keepdims=True)
    U, d, Vt = np.linalg.svd(np.einsum("bti,btj->bij", yc, xc))
    S = np.ones((100, 2))
    S[:, 1] = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    R = np.einsum("bij,bj,bjk->bik", U, S, Vt)
    assert np.allclose(r.R, R, atol=1e-12)
    assert np.allclose(r.s, (d * S).sum(1) / (xc ** 2).sum((1, 2)), rtol=1e-12)


def test_estimate_without_motion():
    # a frozen clip: every VO point identical -> s = 0, t = mean(dst), flagged; error = spread of the reference
    dst = np.stack([np.arange(1.0, 9.0) * 2, np.zeros(8)], -1)
    src = np.full((8, 2), 3.0)
    r = umeyama(src, dst)
    assert r.s == 0.0 and np.allclose(r.t, dst.mean(0)) and r.flags == AlignFlag.ESTIMATE_DEGENERATE
    c = consistency_error(src, dst)
    assert np.isclose(c.per_sample[0], np.abs(dst[:, 0] - 9.0).mean())


def test_relative_tolerance():
    # tiny but genuine motion (VO units are arbitrary) is not degenerate; jitter at 1e-13 of the values is
    rng = np.random.default_rng(3)
    dst = rng.normal(size=(8, 2))
    assert umeyama(dst * 1e-9, dst).flags == 0 and np.isclose(umeyama(dst * 1e-9, dst).s, 1e9)
    jitter = 1e6 + rng.normal(size=(8, 2)) * 1e-8
    assert umeyama(jitter, dst).flags & AlignFlag.ESTIMATE_DEGENERATE


def test_reference_without_spread_is_flagged_and_excluded():
    src = np.random.default_rng(4).normal(size=(2, 8, 2))
    ref = np.zeros((2, 8, 2))
    ref[1] = src[1] * 2.0
    c = consistency_error(src, ref)
    assert c.flags[0] & AlignFlag.REFERENCE_DEGENERATE and np.isnan(c.per_sample[0])
    assert c.flags[1] == 0 and c.per_sample[1] < 1e-12
    assert c.mean == pytest.approx(c.per_sample[1])


def test_too_few_points():
    src = np.zeros((2, 5, 2))
    valid = np.zeros((2, 5), bool)
    valid[0, :1] = True   # one point: Sim(2) needs two
    valid[1, :3] = True
    src[1, :3] = [[1, 0], [2, 0.5], [3, 0]]
    r = fit(src, src * 2, "sim", weights=valid.astype(float))
    assert r.flags[0] == AlignFlag.TOO_FEW_POINTS and np.isnan(r.s[0])
    assert r.flags[1] == 0 and np.isclose(r.s[1], 2.0)


def test_nan_names_the_batch_index_and_shape_mismatch():
    src = np.zeros((3, 4, 6, 2))
    src[2, 1, 3, 0] = np.nan
    with pytest.raises(AlignmentError, match=r"batch index \(2, 1\), point 3"):
        umeyama(src, np.ones_like(src))
    # masked NaN is fine
    w = np.ones((3, 4, 6))
    w[2, 1, 3] = 0
    umeyama(src + np.arange(6)[:, None], np.ones_like(src) + np.arange(6)[:, None] * [1, 2], weights=w)
    with pytest.raises(ValueError, match="same shape"):
        umeyama(np.zeros((4, 2)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="D = 2 or 3"):
        umeyama(np.zeros((4, 4)), np.zeros((4, 4)))


def test_non_finite_values_are_found_in_any_pass(monkeypatch):
    # without weights the finite check rides on each pass's largest norms: a NaN or an infinity in the last
    # of several passes still names its batch index, and finite values whose squares overflow (1e200) are
    # not mistaken for non-finite ones
    import vatools.dpvo_bridge.align as align

    monkeypatch.setattr(align, "CHUNK", 4)
    rng = np.random.default_rng(8)
    src, dst = rng.normal(size=(3, 5, 6, 3)), rng.normal(size=(3, 5, 6, 3))
    for bad, where in ((np.nan, (2, 4, 5, 1)), (-np.inf, (1, 0, 0, 2)), (np.inf, (0, 3, 2, 0))):
        for a, b in ((src.copy(), dst), (src, dst.copy())):
            (a if b is dst else b)[where] = bad
            with pytest.raises(AlignmentError, match=rf"batch index \({where[0]}, {where[1]}\), point {where[2]}"):
                umeyama(a, b)
    huge = umeyama(src * 1e200, dst * 1e200)
    assert huge.s.shape == (3, 5)


def test_other_alignments():
    rng = np.random.default_rng(5)
    x = rng.normal(size=(8, 2))
    assert np.allclose(fit(x, x + [3, 4], "translation").t, [3, 4])
    none = fit(x, x * 5, "none")
    assert none.s == 1 and np.allclose(none.R, np.eye(2)) and np.allclose(none.t, 0)
    # scale_only is clamped at 0: a reversed track cannot be flipped back
    assert fit(x, -x, "scale_only").s == 0.0 and np.isclose(fit(x, 3 * x, "scale_only").s, 3.0)
    # origin_sim fits rotation and scale about the origin, no translation
    R = random_rotation(rng, 2)
    o = fit(x, 2 * x @ R.T, "origin_sim")
    assert np.isclose(o.s, 2) and np.allclose(o.R, R) and np.allclose(o.t, 0)
    assert np.isclose(rotation_angle(o.R), np.arctan2(R[1, 0], R[0, 0]))
    with pytest.raises(ValueError, match="unknown alignment"):
        fit(x, x, "affine")


def test_straight_line_and_reversed_track_need_the_origin_figure():
    # Sim(2) forgives a reversed track on a straight road (a rotation by pi); the origin-anchored fit does not
    ref = np.stack([np.arange(1.0, 9.0) * 5, np.zeros(8)], -1)
    reversed_track = -ref
    assert consistency_error(reversed_track, ref, "sim2").per_sample[0] < 1e-9
    assert consistency_error(reversed_track, ref, "origin_sim").per_sample[0] < 1e-9  # rotation by pi about 0
    # but with the heading fixed (scale only) the reversed track is caught
    assert consistency_error(reversed_track, ref, "scale_only").per_sample[0] > 10


def _svd_recipe(C):
    """Umeyama's (and evo's) rotation written out with LAPACK: R = U S Vᵀ, trace tr(D S)."""
    U, d, Vt = np.linalg.svd(C)
    S = np.ones(d.shape)
    S[..., -1] = np.where(np.linalg.det(U) * np.linalg.det(Vt) < 0, -1.0, 1.0)
    return np.einsum("...ij,...j,...jk->...ik", U, S, Vt), (d * S).sum(-1)


@pytest.mark.parametrize("kind", ["random", "reflection", "planar", "rotation", "near_collinear"])
def test_batched_3d_rotation_equals_the_svd_recipe(kind):
    from vatools.dpvo_bridge.align import proper_rotation_3d

    rng = np.random.default_rng(11)
    C = rng.normal(size=(500, 3, 3))
    if kind == "reflection":          # det C < 0 everywhere: S flips the smallest singular direction
        C[np.linalg.det(C) > 0, :, 0] *= -1
    elif kind == "planar":            # rank 2: points on a plane, d3 = 0
        C = rng.normal(size=(500, 3, 2)) @ rng.normal(size=(500, 2, 3))
    elif kind == "rotation":          # C itself a rotation: R = C, trace 3
        C = np.stack([random_rotation(rng, 3) for _ in range(500)])
    elif kind == "near_collinear":    # a road-like covariance: one direction dominates by 1e4
        C = C * np.array([1e4, 1.0, 1e-2])[None, :, None]
    R, trace = proper_rotation_3d(C)
    R0, trace0 = _svd_recipe(C)
    scale = np.abs(C).max((-1, -2))
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-12)
    assert np.allclose(np.swapaxes(R, -1, -2) @ R, np.eye(3), atol=1e-12)
    assert np.all(np.abs(trace - trace0) <= 1e-12 * scale)
    assert np.abs(R - R0).max() < (1e-9 if kind != "near_collinear" else 1e-6)


def test_closed_form_3d_rotation_serves_regular_matrices_to_reference_accuracy():
    # the closed form (δ R = (λ² − e) C + λ cof C − C CᵀC, and a Newton step where δ is small) must take every
    # regular matrix — a regression there would hand them all to the slower Jacobi path unseen — and leave the
    # degenerate ones
    import mpmath

    from vatools.dpvo_bridge.align import _rotation_in_closed_form

    rng = np.random.default_rng(14)
    grades = np.array([1e4, 1.0, 1e-2])       # road-like: σ2 / σ1 ~ 1e-4, graded rows (a flat reference) or columns
    road = np.concatenate([rng.normal(size=(300, 3, 3)) * grades[:, None], rng.normal(size=(300, 3, 3)) * grades])
    regular = np.concatenate([rng.normal(size=(1000, 3, 3)), road,
                              rng.normal(size=(300, 3, 2)) @ rng.normal(size=(300, 2, 3))])   # planar: σ3 = 0
    Q = np.stack([random_rotation(rng, 3) for _ in range(200)])
    degenerate = np.concatenate([
        rng.normal(size=(100, 3, 1)) @ rng.normal(size=(100, 1, 3)),            # collinear: σ2 = σ3 = 0
        Q[:100] @ np.diag([1.0, 0.5, -0.5]) @ Q[100:],                          # a reflection with σ2 = σ3
        np.zeros((1, 3, 3))])
    C = np.concatenate([regular, degenerate])
    c = np.moveaxis(C, 0, -1) / np.maximum(np.abs(C).max((1, 2)), 1.0)    # of order 1, as the caller scales it
    R, trace, ok = _rotation_in_closed_form(np.ascontiguousarray(c))
    assert ok[:len(regular)].all() and not ok[len(regular):].any()
    # the road-like matrices (a quarter of this batch) take the Newton step gathered; alone, every lane takes it:
    # the same rotations either way
    R_road, _, ok_road = _rotation_in_closed_form(np.ascontiguousarray(c[..., 1000:1600]))
    assert ok_road.all() and np.abs(R_road - R[..., 1000:1600]).max() < 1e-15
    R, trace = np.moveaxis(R, -1, 0)[:len(regular)], trace[:len(regular)]
    R0, trace0 = _svd_recipe(np.moveaxis(c, -1, 0)[:len(regular)])
    assert np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max() < 1e-14
    assert np.abs(trace - trace0).max() < 1e-14
    assert np.abs(R - R0).max() < 1e-11
    # where the closed form is least accurate, and where LAPACK is, within 1e-13 of a 40-digit SVD (a graded row
    # or column keeps its digits only if the Newton step runs on the side that does not mix it with the others)
    mpmath.mp.dps = 40
    for i in np.concatenate([np.argsort(-np.abs(R - R0).max((1, 2)))[:10], 1000 + np.arange(0, 600, 60)]):
        U, _, V = mpmath.svd_r(mpmath.matrix(np.moveaxis(c, -1, 0)[i].tolist()))
        S = mpmath.diag([1, 1, mpmath.sign(mpmath.det(U) * mpmath.det(V))])
        assert np.abs(R[i] - np.array((U * S * V).tolist(), dtype=float)).max() < 1e-13


def test_collinear_3d_rotation_is_a_maximiser():
    # rank 1 (collinear points): the rotation about the line is free; any R reaching tr(D S) = d1 is optimal
    from vatools.dpvo_bridge.align import proper_rotation_3d

    rng = np.random.default_rng(12)
    # real and small-integer factors: the second column of C V is round-off, whose direction may lie along u1
    # (U then had two equal columns and det R = 0 in about 3 % of these matrices)
    many = np.concatenate([rng.normal(size=(2000, 3, 1)) @ rng.normal(size=(2000, 1, 3)),
                           rng.integers(-3, 4, (2000, 3, 1)).astype(float) @ rng.integers(-3, 4, (2000, 1, 3))])
    # thousands of them take the batched Jacobi; a few among regular matrices take LAPACK's SVD
    few = np.concatenate([rng.normal(size=(500, 3, 3)), many[::100], many[1::100]])
    for C in (many, few):
        R, trace = proper_rotation_3d(C)
        _, trace0 = _svd_recipe(C)
        assert np.allclose(np.linalg.det(R), 1.0, atol=1e-12)
        assert np.allclose(np.swapaxes(R, -1, -2) @ R, np.eye(3), atol=1e-12)
        assert np.allclose(trace, trace0, rtol=1e-12)
        assert np.allclose(np.einsum("nij,nij->n", R, C), trace0, rtol=1e-12)   # tr(Rᵀ C) reaches the maximum
    R0, _ = proper_rotation_3d(np.zeros((1, 3, 3)))
    assert np.array_equal(R0[0], np.eye(3))                                 # nothing to align: identity


def test_3d_rotation_at_extreme_scales_and_on_special_matrices():
    # C between 1e-150 and 1e150, and subnormal (K = CᵀC would under- or overflow: C is scaled to order 1 first),
    # diagonal and permuted matrices with repeated, zero and negative entries, small integer matrices (exact
    # ties): every rotation is proper and reaches the maximum tr(D S) of the SVD recipe
    import itertools

    from vatools.dpvo_bridge.align import proper_rotation_3d

    rng = np.random.default_rng(13)
    cycle = np.eye(3)[[2, 0, 1]]
    special = [m for d in itertools.product([0.0, 1.0, 2.0, -1.0, 1e-8, 1e8], repeat=3)
               for m in (np.diag(d), cycle @ np.diag(d), np.diag(d) @ cycle.T)]
    C = np.concatenate([np.stack(special), rng.integers(-2, 3, size=(2000, 3, 3)).astype(float),
                        rng.normal(size=(300, 3, 3)) * 1e-150, rng.normal(size=(300, 3, 3)) * 1e150,
                        rng.normal(size=(100, 3, 3)) * 1e-310])          # subnormal: 1 / scale overflows
    R, trace = proper_rotation_3d(C)
    _, trace0 = _svd_recipe(C)
    scale = np.maximum(np.linalg.svd(C, compute_uv=False)[:, 0], np.finfo(float).tiny)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-12)
    assert np.allclose(np.swapaxes(R, -1, -2) @ R, np.eye(3), atol=1e-12)
    assert np.all(np.abs(trace - trace0) <= 1e-13 * scale)
    assert np.all(np.abs(np.einsum("nij,nij->n", R, C) - trace0) <= 1e-13 * scale)
