"""Fréchet distance, mergeable statistics and KID against closed forms and the pytorch-fid formula."""

import numpy as np
import pytest
import scipy.linalg

from vatools.metrics.frechet import GaussianStats, frechet_distance, frechet_distance_from_moments, kid


def pytorch_fid_formula(mu1, s1, mu2, s2, eps=1e-6):
    """pytorch-fid's calculate_frechet_distance, written out: scipy sqrtm of the product, eps retry, real part."""
    diff = mu1 - mu2
    covmean = scipy.linalg.sqrtm(s1.dot(s2))
    if not np.isfinite(covmean).all():
        offset = np.eye(s1.shape[0]) * eps
        covmean = scipy.linalg.sqrtm((s1 + offset).dot(s2 + offset))
    covmean = covmean.real
    return diff.dot(diff) + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean)


def test_diagonal_closed_form():
    # diagonal covariances commute: d = |mu1 - mu2|^2 + sum_i (sqrt(a_i) - sqrt(b_i))^2
    a, b = np.array([1.0, 4.0, 9.0]), np.array([4.0, 1.0, 16.0])
    mu1, mu2 = np.array([0.0, 1.0, 2.0]), np.array([1.0, 1.0, 0.0])
    expected = 1 + 0 + 4 + (1 - 2) ** 2 + (2 - 1) ** 2 + (3 - 4) ** 2
    assert frechet_distance_from_moments(mu1, np.diag(a), mu2, np.diag(b)) == pytest.approx(expected, rel=1e-12)


def test_commuting_covariances():
    # same eigenvectors, eigenvalues l1, l2: the trace term is sum sqrt(l1 l2)
    q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(5, 5)))
    l1, l2 = np.array([1, 2, 3, 4, 5.0]), np.array([5, 1, 0.5, 2, 3.0])
    s1, s2 = q @ np.diag(l1) @ q.T, q @ np.diag(l2) @ q.T
    expected = l1.sum() + l2.sum() - 2 * np.sqrt(l1 * l2).sum()
    assert frechet_distance_from_moments(np.zeros(5), s1, np.zeros(5), s2) == pytest.approx(expected, rel=1e-10)


def test_identical_and_symmetric():
    x = np.random.default_rng(1).normal(size=(300, 16))
    a = GaussianStats().update(x)
    assert abs(frechet_distance(a, a)) < 1e-9
    b = GaussianStats().update(x * 1.3 + 0.2)
    assert frechet_distance(a, b) == pytest.approx(frechet_distance(b, a), rel=1e-10)


@pytest.mark.parametrize("n, d", [(50, 8), (200, 64), (40, 64)])  # the last has n < d
def test_matches_the_pytorch_fid_formula(n, d):
    rng = np.random.default_rng(n + d)
    x, y = rng.normal(size=(n, d)), rng.normal(size=(n, d)) * 1.2 + 0.3
    mu1, s1, mu2, s2 = x.mean(0), np.cov(x, rowvar=False), y.mean(0), np.cov(y, rowvar=False)
    ours = frechet_distance_from_moments(mu1, s1, mu2, s2)
    assert ours == pytest.approx(pytorch_fid_formula(mu1, s1, mu2, s2), rel=1e-6)


def test_streaming_and_merging_equal_one_shot():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(1000, 32)) * 50 + 1e4  # a large offset: naive sums of squares would lose digits
    one = GaussianStats().update(x)
    shards = [GaussianStats().update(x[i:i + 137]) for i in range(0, 1000, 137)]
    merged = shards[0]
    for s in shards[1:]:
        assert merged.merge(s) is merged
    assert merged.n == 1000
    assert np.allclose(merged.mean, one.mean, rtol=1e-12)
    assert np.allclose(merged.cov, np.cov(x, rowvar=False), rtol=1e-10)
    assert np.allclose(merged.cov, one.cov, rtol=1e-10)


def test_save_load_round_trip(tmp_path):
    s = GaussianStats(protocol={"name": "fid_tf1_bilinear", "weights_sha256": "abc"})
    s.update(np.random.default_rng(3).normal(size=(20, 4)))
    s.save(tmp_path / "ref.npz")
    back = GaussianStats.load(tmp_path / "ref.npz")
    assert back.n == 20 and np.array_equal(back.mean, s.mean) and np.array_equal(back.m2, s.m2)
    assert back.protocol == s.protocol


def test_warns_when_n_not_above_d():
    rng = np.random.default_rng(4)
    a, b = GaussianStats().update(rng.normal(size=(10, 16))), GaussianStats().update(rng.normal(size=(10, 16)))
    with pytest.warns(RuntimeWarning, match="n = 10 <= d = 16"):
        frechet_distance(a, b)


def test_identical_statistics_are_exactly_zero_and_no_distance_is_negative():
    # identical sets: 0 exactly (the square roots of the eigenvalues would leave round-off of either sign)
    x = np.random.default_rng(6).normal(size=(12, 40))          # n < d: rank-deficient, the noisy case
    a, b = GaussianStats().update(x), GaussianStats().update(x)
    assert frechet_distance(a, b) == 0.0
    # equal moments computed another way (two halves merged) are not bit-identical: the raw value may go below
    # 0 by round-off, the reported one never does
    c = GaussianStats().update(x[:5]).merge(GaussianStats().update(x[5:]))
    with pytest.warns(RuntimeWarning):
        raw, value = frechet_distance(a, c, clip=False), frechet_distance(a, c)
    assert abs(raw) < 1e-5 and value == max(raw, 0.0) >= 0.0


def test_kid():
    rng = np.random.default_rng(5)
    x, y = rng.normal(size=(400, 16)), rng.normal(size=(400, 16))
    same, _ = kid(x, y, subsets=20, subset_size=200)
    shifted, _ = kid(x, y + 1.0, subsets=20, subset_size=200)
    assert abs(same) < 0.02 and shifted > 10 * max(abs(same), 1e-3)
    # one subset equal to the whole set reproduces the unbiased MMD^2 written out
    k = lambda a, b: (a @ b.T / 16 + 1) ** 3  # noqa: E731
    m = 50
    xs, ys = x[:m], y[:m]
    kxx, kyy, kxy = k(xs, xs), k(ys, ys), k(xs, ys)
    expect = (kxx.sum() - np.trace(kxx) + kyy.sum() - np.trace(kyy)) / (m * (m - 1)) - 2 * kxy.mean()
    assert kid(xs, ys, subsets=1, subset_size=m)[0] == pytest.approx(expect, rel=1e-12)


def _closed_form_eigh(s1, s2):
    """The previous closed form: eigh square root of Σ1, then the square roots of the eigenvalues of Σ1^½ Σ2 Σ1^½."""
    w, v = np.linalg.eigh(s1)
    root = (v * np.sqrt(np.clip(w, 0, None))) @ v.T
    return np.sqrt(np.clip(np.linalg.eigvalsh(root @ s2 @ root), 0, None)).sum()


def _mp_trace_sqrt(x, y):
    """tr (Σx^½ Σy^½ ...)^½ at 50 digits: the nuclear norm of Byᵀ Ax, with Ax = (x - mean)ᵀ / √(n-1) the exact
    factor of the sample covariance (so rank-deficient cases need no square root of a singular matrix)."""
    import mpmath

    mpmath.mp.dps = 50

    def factor(z):
        n = len(z)
        zm = mpmath.matrix([[mpmath.mpf(float(v)) for v in row] for row in z])
        means = [sum(zm[i, j] for i in range(n)) / n for j in range(zm.cols)]
        return mpmath.matrix([[(zm[i, j] - means[j]) / mpmath.sqrt(n - 1) for i in range(n)]
                              for j in range(zm.cols)])
    ax, by = factor(x), factor(y)
    return float(sum(mpmath.svd_r(by.T * ax, compute_uv=False)))


@pytest.mark.parametrize("n, d, scale", [
    (2, 256, 1.0),     # rank 1 each: the closed form's 255 noisy eigenvalues each add ~1e-8
    (20, 64, 1.0),     # rank 19 of 64
    (30, 8, 1.0),      # full rank
    (30, 8, 1e-6),     # full rank, three features 1e6 smaller: ill-conditioned (cond ~1e12)
])
def test_trace_term_against_50_digit_reference(n, d, scale):
    from vatools.metrics.frechet import trace_sqrt_product

    rng = np.random.default_rng(n * d)
    x, y = rng.normal(size=(n, d)), rng.normal(size=(n, d)) * 1.3 + 0.5
    x[:, :3] *= scale
    y[:, :3] *= scale
    exact = _mp_trace_sqrt(x, y)
    ours = trace_sqrt_product(np.cov(x, rowvar=False), np.cov(y, rowvar=False))
    assert abs(ours - exact) <= 1e-11 * max(exact, 1.0)
    if n <= d:   # the fix: the closed form with eigenvalue square roots misses the rank-deficient cases by far more
        closed_form = _closed_form_eigh(np.cov(x, rowvar=False), np.cov(y, rowvar=False))
        assert abs(closed_form - exact) > 100 * abs(ours - exact)


def _ill_conditioned(d, n, decades, seed):
    """Covariances on a random basis with scales over ``decades`` orders: condition numbers ~1e9-1e10."""
    rng = np.random.default_rng(seed)
    basis = rng.normal(size=(d, d)) / np.sqrt(d)
    scales = 10.0 ** -np.linspace(0, decades, d)
    x = (rng.normal(size=(n, d)) * scales) @ basis
    y = (rng.normal(size=(n, d)) * scales * 1.05) @ basis + 0.01
    return x, y


def _refuse_svd(monkeypatch):
    from vatools.metrics import frechet

    def refuse(*args, **kwargs):
        raise AssertionError("the singular-value fallback ran")
    monkeypatch.setattr(frechet.scipy.linalg, "svdvals", refuse)


def _spy_paths(monkeypatch):
    """Record which path decides: "refined" / "refused" (Rayleigh-Ritz on M) and "svdvals" (all of M)."""
    import scipy.linalg

    from vatools.metrics import frechet

    calls = []
    refine, svdvals = frechet._refined_smallest, scipy.linalg.svdvals

    def spy_refine(*args, **kwargs):
        out = refine(*args, **kwargs)
        calls.append("refused" if out is None else "refined")
        return out
    monkeypatch.setattr(frechet, "_refined_smallest", spy_refine)
    monkeypatch.setattr(frechet.scipy.linalg, "svdvals",
                        lambda *args, **kwargs: calls.append("svdvals") or svdvals(*args, **kwargs))
    return calls


def _implementation_m(s1, s2):
    import scipy.linalg

    f1, f2 = scipy.linalg.cholesky(s1, lower=True), scipy.linalg.cholesky(s2, lower=True)
    return scipy.linalg.blas.dtrmm(1.0, f2, f1, lower=1, trans_a=1)        # the implementation's M = F2ᵀ F1


def test_ill_conditioned_trace_term_recomputes_its_small_roots_from_m(monkeypatch):
    # d = 64, scales over 4 decades (condition ~1e10): the roots of MᵀM's eigenvalues carry ε‖MᵀM‖ each and
    # their bound (~5e-8 of the sum) exceeds TRACE_RTOL; Rayleigh-Ritz on M for the small ones brings the sum
    # to round-off of the singular-value reference, without computing it
    import scipy.linalg

    from vatools.metrics import frechet

    x, y = _ill_conditioned(64, 192, 4, seed=3)
    s1, s2 = np.cov(x, rowvar=False), np.cov(y, rowvar=False)
    reference = scipy.linalg.svdvals(_implementation_m(s1, s2)).sum()
    calls = _spy_paths(monkeypatch)
    _refuse_svd(monkeypatch)
    assert abs(frechet.trace_sqrt_product(s1, s2) - reference) <= 1e-12 * reference
    assert calls == ["refined"]


def test_refined_roots_come_from_m_not_from_the_eigenvalues(monkeypatch):
    # the forward eigenvalues may be off by ε‖G‖ each (here they happen to be better): the small ones moved by
    # that much, their roots miss the sum by > 1e-9, and the refinement, which recomputes the small σ from M
    # and uses the eigenvalues only to choose the split and bound the gap, still meets the reference to 1e-12
    import scipy.linalg

    from vatools.metrics import frechet

    x, y = _ill_conditioned(64, 192, 4, seed=3)
    m = _implementation_m(np.cov(x, rowvar=False), np.cov(y, rowvar=False))
    reference = scipy.linalg.svdvals(m).sum()
    reflectors, diag, off, tau, _ = scipy.linalg.lapack.dsytrd(
        scipy.linalg.blas.dsyrk(1.0, m, trans=1, lower=1), lower=1, lwork=64 * 64)
    lam = scipy.linalg.eigvalsh_tridiagonal(diag, off, lapack_driver="sterf")
    eps_g = np.finfo(np.float64).eps * lam[-1]
    tiny = lam < 1e4 * eps_g                          # the ones a split must recompute: moved by up to ε‖G‖
    noisy = lam + np.where(tiny, eps_g * np.random.default_rng(0).uniform(0, 1, lam.size), 0.0)
    root, bound = frechet._roots_with_bounds(noisy)
    assert abs(root.sum() - reference) > 1e-9 * reference
    refined = frechet._refined_smallest(m, (reflectors, diag, off, tau), noisy, root, bound, frechet.TRACE_RTOL)
    assert refined == pytest.approx(reference, rel=1e-12)
    # eigenvectors of another matrix (the reduction of M with its diagonal moved by 1e-6 or 1e-9 relative):
    # the residual leaves no gap, or its bound exceeds the budget, and the sum is refused
    for moved in (1e-6, 1e-9):
        other = scipy.linalg.lapack.dsytrd(scipy.linalg.blas.dsyrk(1.0, m * (1 + moved * np.eye(64)), trans=1,
                                                                   lower=1), lower=1, lwork=64 * 64)
        assert frechet._refined_smallest(m, other[:4], noisy, root, bound, frechet.TRACE_RTOL) is None


def test_refined_path_against_50_digit_reference(monkeypatch):
    # d = 16, condition ~1e10 (scales over 4 decades on a random basis): the forward bound fails, the
    # refinement decides, and it meets the 50-digit value to round-off
    from vatools.metrics.frechet import trace_sqrt_product

    x, y = _ill_conditioned(16, 48, 4, seed=16)
    exact = _mp_trace_sqrt(x, y)
    calls = _spy_paths(monkeypatch)
    _refuse_svd(monkeypatch)
    assert trace_sqrt_product(np.cov(x, rowvar=False), np.cov(y, rowvar=False)) == pytest.approx(exact, rel=1e-13)
    assert calls == ["refined"]


def test_a_looser_rtol_accepts_the_forward_roots(monkeypatch):
    # rtol = 1e-6: the forward bound (~5e-8 of the sum here, above the default 1e-9) is accepted, nothing is
    # recomputed, and the value stays within the bound of the singular-value reference
    import scipy.linalg

    from vatools.metrics import frechet
    from vatools.metrics.errors import MetricError

    x, y = _ill_conditioned(64, 192, 4, seed=3)
    s1, s2 = np.cov(x, rowvar=False), np.cov(y, rowvar=False)
    reference = scipy.linalg.svdvals(_implementation_m(s1, s2)).sum()
    calls = _spy_paths(monkeypatch)
    ours = frechet.trace_sqrt_product(s1, s2, rtol=1e-6)
    assert abs(ours - reference) <= 1e-6 * reference and calls == []
    frechet.trace_sqrt_product(s1, s2)
    assert calls == ["refined"]                       # the default bound is not met by the same roots
    with pytest.raises(MetricError, match="rtol"):
        frechet.trace_sqrt_product(s1, s2, rtol=float("nan"))


_PADDING = [1.0, 0.5, 2.0, 3.0, 1.5, 0.7]   # well-scaled features: the refined roots stay under half the size


@pytest.mark.parametrize("a, b, decisions", [
    ([1.0, 1e-300, 2.0, 1e-200] + _PADDING, [3.0, 1e-10, 1.0, 4.0] + _PADDING[::-1], ["refined"]),   # subnormal λ
    ([1.0, 1e-30, 2.0, 1e-20] + _PADDING, [3.0, 1e-10, 1.0, 4.0] + _PADDING[::-1], ["refined"]),     # condition 1e30
    ([1.0, 1e-150, 2.0] + _PADDING, [1e-160, 1.0, 3.0] + _PADDING[::-1], ["refined"]),               # λ near 1e-310
    ([1.0, 1e-30, 2.0, 1e-20], [3.0, 1e-10, 1.0, 4.0], ["refused", "svdvals"]),   # half the size: all of M
])
def test_diagonal_covariances_with_extreme_pivots(monkeypatch, a, b, decisions):
    # diagonal Σ1, Σ2 commute: (Σ1^½ Σ2 Σ1^½)^½ = diag(√(a_i b_i)), so the trace term is Σ √(a_i b_i)
    from vatools.metrics import frechet

    calls = _spy_paths(monkeypatch)
    a, b = np.array(a), np.array(b)
    assert frechet.trace_sqrt_product(np.diag(a), np.diag(b)) == pytest.approx(np.sqrt(a * b).sum(), rel=1e-14)
    assert calls == decisions


@pytest.mark.parametrize("magnitude", [1e-200, 1e-30, 1e30, 1e200])
def test_trace_term_of_covariances_far_from_unit_scale(magnitude):
    # the trace term is homogeneous: t(c1 Σ1, c2 Σ2) = √(c1 c2) t(Σ1, Σ2); at 1e±200 the Gram of M = F2ᵀ F1 would
    # leave the float range without the exact power-of-two scaling
    from vatools.metrics.frechet import trace_sqrt_product

    x, y = _ill_conditioned(8, 40, 1, seed=2)
    s1, s2 = np.cov(x, rowvar=False), np.cov(y, rowvar=False)
    unit = trace_sqrt_product(s1, s2)
    assert trace_sqrt_product(s1 * magnitude, s2 * magnitude) == pytest.approx(unit * magnitude, rel=1e-13)
    assert trace_sqrt_product(s1 * magnitude, s2) == pytest.approx(unit * np.sqrt(magnitude), rel=1e-13)


def test_singular_values_decide_when_no_eigenvalue_bound_holds(monkeypatch):
    # with rtol = 0 neither eigenvalue path is accepted: the singular values of M give the sum
    import scipy.linalg

    from vatools.metrics import frechet

    x, y = _ill_conditioned(16, 48, 4, seed=16)
    s1, s2 = np.cov(x, rowvar=False), np.cov(y, rowvar=False)
    calls = []
    svdvals = scipy.linalg.svdvals
    monkeypatch.setattr(frechet.scipy.linalg, "svdvals", lambda m, **kw: calls.append(m.shape) or svdvals(m, **kw))
    f1, f2 = scipy.linalg.cholesky(s1, lower=True), scipy.linalg.cholesky(s2, lower=True)
    assert frechet.trace_sqrt_product(s1, s2, rtol=0.0) == pytest.approx(svdvals(f2.T @ f1).sum(), rel=1e-14)
    assert calls == [(16, 16)]


def test_rank_one_trace_term_is_the_inner_product():
    # n = 2: Σx = u uᵀ and Σy = v vᵀ with u = (x1 - x0)/√2; Σx Σy = u (uᵀv) vᵀ has the one non-zero
    # eigenvalue (uᵀv)², so the trace term is |uᵀv|
    from vatools.metrics.frechet import trace_sqrt_product

    rng = np.random.default_rng(7)
    x, y = rng.normal(size=(2, 256)), rng.normal(size=(2, 256))
    u, v = (x[1] - x[0]) / np.sqrt(2), (y[1] - y[0]) / np.sqrt(2)
    ours = trace_sqrt_product(np.cov(x, rowvar=False), np.cov(y, rowvar=False))
    assert ours == pytest.approx(abs(u @ v), rel=1e-12, abs=1e-12)


def test_constant_features_and_zero_covariance():
    from vatools.metrics.frechet import trace_sqrt_product

    rng = np.random.default_rng(8)
    x, y = rng.normal(size=(40, 6)), rng.normal(size=(40, 6))
    x[:, 2] = 3.0                       # a constant feature: Σx singular, no Cholesky factor
    s1, s2 = np.cov(x, rowvar=False), np.cov(y, rowvar=False)
    assert trace_sqrt_product(s1, s2) == pytest.approx(_mp_trace_sqrt(x, y), rel=1e-12)
    assert trace_sqrt_product(np.zeros((6, 6)), s2) == 0.0   # all features constant: Σx = 0, no trace term


def test_pytorch_fid_statistics_files_read_and_write(tmp_path, caplog):
    # pytorch-fid and clean-fid save mu and sigma only: read as foreign statistics (compare, never merge)
    from vatools.distributed import folder_stats
    from vatools.metrics.errors import MetricError

    rng = np.random.default_rng(9)
    x, y = rng.normal(size=(300, 6)), rng.normal(size=(300, 6)) * 1.1 + 0.2
    ours = GaussianStats(protocol={"name": "fid_tf1_bilinear", "version": 1, "weights_sha256": "ab"}).update(x)
    ours.save(tmp_path / "ours_pytorch_fid.npz", format="pytorch-fid")
    with np.load(tmp_path / "ours_pytorch_fid.npz") as z:
        assert sorted(z.files) == ["mu", "sigma"]
        assert np.array_equal(z["mu"], ours.mean) and np.array_equal(z["sigma"], ours.cov)
        assert np.allclose(z["sigma"], np.cov(x, rowvar=False), rtol=1e-12)
    np.savez(tmp_path / "theirs.npz", mu=y.mean(0), sigma=np.cov(y, rowvar=False))
    theirs = GaussianStats.load(tmp_path / "theirs.npz")
    assert theirs.foreign and theirs.n == 0 and np.array_equal(theirs.cov, np.cov(y, rowvar=False))
    with pytest.raises(MetricError, match="no sample count"):
        GaussianStats().update(y).merge(theirs)
    plain = GaussianStats().update(y)
    expect = frechet_distance_from_moments(x.mean(0), np.cov(x, rowvar=False), y.mean(0), np.cov(y, rowvar=False))
    assert frechet_distance(GaussianStats().update(x), theirs) == pytest.approx(expect, rel=1e-12)
    assert frechet_distance(plain, theirs) == pytest.approx(0.0, abs=1e-10)   # the same moments

    class Extractor:   # folder_stats gives a foreign file the run's feature identity, with a warning
        def identity(self):
            return {"name": "fid_tf1_bilinear", "version": 1, "weights_sha256": "ab"}
    loaded = folder_stats(tmp_path / "theirs.npz", Extractor(), clips=False)
    assert loaded.identity == ours.identity and loaded.protocol["assumed"] is True
    assert "carry no protocol" in caplog.text
    assert frechet_distance(ours, loaded) == pytest.approx(expect, rel=1e-12)
    with pytest.raises(MetricError, match="neither a vatools statistics file"):
        np.savez(tmp_path / "other.npz", a=np.zeros(3))
        GaussianStats.load(tmp_path / "other.npz")


def test_reflector_block_moved_in_place_equals_the_slice():
    # LAPACK's dormqr needs reflectors[1:, :-1] contiguous; the block is moved within the array's own memory
    from vatools.metrics.frechet import _below_subdiagonal

    a = np.asfortranarray(np.random.default_rng(5).normal(size=(9, 9)))
    expected = a[1:, :-1].copy()
    block = _below_subdiagonal(a)
    assert np.array_equal(block, expected) and block.flags.f_contiguous and np.shares_memory(block, a)


def test_random_spectra_stay_within_rtol_of_the_exact_factors():
    # 40 random cases (d 4-60, n from 2 to 3d: rank-deficient ones included, spectra over 0-6 decades on
    # random, orthogonal and permuted bases, some with a constant feature): the trace term is the nuclear norm
    # of Ax Byᵀ for the exact sample factors A = (x - mean) / √(n-1); every path must stay within rtol
    import scipy.linalg

    from vatools.metrics.frechet import TRACE_RTOL, trace_sqrt_product

    rng = np.random.default_rng(123)
    for _ in range(40):
        d = int(rng.integers(4, 61))
        n = int(rng.integers(2, 3 * d + 10))
        basis = rng.normal(size=(d, d)) / np.sqrt(d)
        kind = rng.integers(0, 3)
        if kind == 1:
            basis = np.linalg.qr(basis)[0]
        scales = 10.0 ** -np.linspace(0, rng.uniform(0, 6), d)
        if kind == 2:
            scales = rng.permutation(scales)
        x = (rng.normal(size=(n, d)) * scales) @ basis
        y = (rng.normal(size=(n, d)) * scales * rng.uniform(0.5, 2.0, d)) @ basis + 0.01
        if rng.random() < 0.1:
            x[:, 0] = 1.0
        ax, by = ((z - z.mean(0)) / np.sqrt(n - 1) for z in (x, y))
        exact = scipy.linalg.svdvals(ax @ by.T).sum()
        ours = trace_sqrt_product(np.cov(x, rowvar=False), np.cov(y, rowvar=False))
        assert abs(ours - exact) <= TRACE_RTOL * exact, (d, n)
