"""The coloured-residual covariance (estimator/coloured.py): its pieces against dense
constructions, and its sigmas against the Monte Carlo scatter on a short window."""

import numpy as np
import pytest
from helpers import table1_flight
from scipy.linalg import toeplitz

from estimator.fitting import coloured


def ar_noise(shape, sigma, a, seed, burn=300):
    """Stationary ``AR(p)`` noise ``e_t = sum a_i e_(t-i) + w_t``, scaled to ``sigma``."""
    rng = np.random.default_rng(seed)
    n = shape[0] + burn
    e = np.zeros((n,) + shape[1:])
    w = rng.standard_normal(e.shape)
    for k in range(n):
        e[k] = w[k] + sum(a[i] * e[k - 1 - i] for i in range(len(a)) if k - 1 - i >= 0)
    r = theoretical(a, 1.0, 1)[0]
    return e[burn:] * (np.asarray(sigma) / np.sqrt(r))


def theoretical(a, v, lags):
    """Autocovariance of ``AR(p)`` with innovation variance ``v``, lags ``0..lags-1`` (by the
    Yule-Walker equations for the first ``p + 1`` lags, then the recursion)."""
    p = len(a)
    M = np.zeros((p + 1, p + 1))
    for k in range(p + 1):
        M[k, k] += 1.0
        for i, ai in enumerate(a, start=1):
            M[k, abs(k - i)] -= ai
    rhs = np.zeros(p + 1)
    rhs[0] = v
    r = list(np.linalg.solve(M, rhs))
    while len(r) < lags:
        r.append(sum(ai * r[-i] for i, ai in enumerate(a, start=1)))
    return np.array(r[:lags])


def test_levinson_recovers_an_oscillatory_ar2_and_stops_at_a_non_stationary_sequence():
    a = (1.2, -0.6)
    r = theoretical(a, 0.7, 5)
    coefs, variances = coloured.levinson(r, 4)
    np.testing.assert_allclose(coefs[2], a, atol=1e-12)
    np.testing.assert_allclose(variances[2], 0.7, rtol=1e-12)
    np.testing.assert_allclose(coefs[4], list(a) + [0.0, 0.0], atol=1e-10)   # higher orders add nothing
    # a lag-1 "autocovariance" above the variance is no stationary process: it stops at order 0
    coefs, variances = coloured.levinson(np.array([1.0, 1.2, 0.5]), 2)
    assert len(coefs) == 1 and len(variances) == 1


def test_the_autocovariance_extends_by_the_ar_recursion():
    a = np.array([1.2, -0.6])
    r = theoretical(a, 1.0, 50)
    np.testing.assert_allclose(coloured.ar_autocovariance(r[:3], a, 50), r, atol=1e-12)
    white = coloured.ar_autocovariance(np.array([2.0]), np.zeros(0), 7)
    np.testing.assert_array_equal(white, [2.0, 0, 0, 0, 0, 0, 0])


@pytest.mark.parametrize("n", [100, 700])
def test_toeplitz_products_dense_and_by_fft_match_the_matrix(n):
    rng = np.random.default_rng(n)
    R = 0.8 ** np.arange(n) * np.cos(0.3 * np.arange(n))
    X = rng.normal(size=(n, 4))
    np.testing.assert_allclose(coloured.toeplitz_times(R, X), toeplitz(R) @ X, atol=1e-12)


@pytest.mark.parametrize("a, order", [((), 0), ((0.8,), 1), ((1.2, -0.6), 2)])
def test_bic_picks_the_order_of_a_long_record(a, order):
    e = ar_noise((4000, 1), [1.0], a, seed=7)[:, 0]
    r = coloured.autocovariances(e[:, None], coloured.MAX_ORDER + 1)[:, 0]
    assert coloured.ar_order(r, e.size) == order


def _expected_residual_autocovariance(J, w, S, lags):
    """Dense: the residuals' autocovariance when noise of covariance ``S`` (block diagonal,
    ``S[c]`` per channel) goes through the weighted fit's projection and the mean removal."""
    N, C, P = J.shape
    Jf = J.transpose(1, 0, 2).reshape(C * N, P)
    W = np.repeat(w, N)
    A = Jf.T @ (W[:, None] * Jf)
    H = Jf @ np.linalg.solve(A, Jf.T * W[None, :])
    Sig = np.zeros((C * N, C * N))
    for c in range(C):
        Sig[c * N:(c + 1) * N, c * N:(c + 1) * N] = S[c]
    I = np.eye(C * N)
    X = (I - H) @ Sig @ (I - H).T
    Pi = np.eye(N) - 1.0 / N
    out = np.zeros((lags, C))
    for c in range(C):
        Xc = Pi @ X[c * N:(c + 1) * N, c * N:(c + 1) * N] @ Pi
        out[:, c] = [np.trace(Xc, offset=k) / N for k in range(lags)]
    return out


def test_the_noise_model_leaves_residuals_with_the_autocovariances_observed():
    # what the fixed point claims, checked with the dense projection: white and AR(1) channels
    rng = np.random.default_rng(3)
    N, C, P = 120, 3, 5
    J = rng.normal(size=(N, C, P)) * np.linspace(0.5, 2.0, N)[:, None, None]
    e = np.stack([rng.normal(size=N), ar_noise((N, 1), [2.0], (0.8,), 11)[:, 0],
                  ar_noise((N, 1), [0.5], (0.8,), 12)[:, 0]], axis=1)
    w = 1.0 / e.var(axis=0)               # maximum-likelihood weights
    K = np.einsum("ncp,ncq->cpq", J, J)
    Ainv = np.linalg.inv(np.einsum("c,cpq->pq", w, K))
    # white: the variances come from a linear system
    seen0 = coloured.autocovariances(e, 1)[0]
    s2 = coloured.white_variances(K, J.sum(axis=0), w, seen0, Ainv, N)
    got = _expected_residual_autocovariance(J, w, [v * np.eye(N) for v in s2], 1)[0]
    np.testing.assert_allclose(got, seen0, rtol=1e-10)
    assert np.all(s2 > seen0)             # with these weights the fit absorbs part of every channel's noise
    w_off = w * np.array([1.0, 30.0, 1.0])    # a channel weighted far above its noise leaks into the others
    s2_off = coloured.white_variances(K, J.sum(axis=0), w_off, seen0, np.linalg.inv(np.einsum("c,cpq->pq", w_off, K)), N)
    got = _expected_residual_autocovariance(J, w_off, [v * np.eye(N) for v in s2_off], 1)[0]
    np.testing.assert_allclose(got, seen0, rtol=1e-10)
    # coloured: rebuild the model the function settles on and push it through the dense projection
    out = coloured.coloured_information(J, w, e)
    assert out.settled and out.orders[0] == 0 and min(out.orders[1:]) >= 1
    B = out.B
    first = coloured.autocovariances(e, coloured.MAX_ORDER + 1)
    orders = [coloured.ar_order(first[:, c], N) for c in range(C)]
    assert orders[0] == 0 and orders[1] >= 1 and orders[2] >= 1
    lags = max(orders) + 1
    # the same fixed point solved with the dense projection: the two middles agree
    S = [(first[:orders[c] + 1, c].copy(), orders[c]) for c in range(C)]
    for _ in range(30):
        mats = []
        for R, p in S:
            coefs, _ = coloured.levinson(R, p)
            mats.append(toeplitz(coloured.ar_autocovariance(R, np.array(coefs[-1]), N)))
        exp = _expected_residual_autocovariance(J, w, mats, lags)
        S = [(R + first[:p + 1, c] - exp[:p + 1, c], p) for c, (R, p) in enumerate(S)]
    dense = sum(w[c] ** 2 * J[:, c, :].T @ mats[c] @ J[:, c, :] for c in range(C))
    np.testing.assert_allclose(B, dense, rtol=0, atol=3e-3 * np.abs(dense).max())
    assert np.abs(B - dense).max() < 0.1 * np.abs(dense - coloured_without_projection(J, w, e)).max()


def coloured_without_projection(J, w, e):
    """The middle with each channel's AR model fitted to the residuals as they are."""
    N, C, _ = J.shape
    first = coloured.autocovariances(e, coloured.MAX_ORDER + 1)
    out = 0.0
    for c in range(C):
        p = coloured.ar_order(first[:, c], N)
        coefs, _ = coloured.levinson(first[:p + 1, c], p)
        S = toeplitz(coloured.ar_autocovariance(first[:p + 1, c], np.array(coefs[-1]), N))
        out = out + w[c] ** 2 * J[:, c, :].T @ S @ J[:, c, :]
    return out


@pytest.mark.slow
def test_coloured_sigmas_match_the_scatter_on_the_short_table1_window():
    # 100 samples of AR(1) noise, coefficient 0.8 (about 11 correlation times): the white sigmas
    # are a third of the scatter and the sample-autocorrelation sum (Morelli-Klein) read
    # 0.68-0.80 of it; the projection-corrected autoregressive model must be within 0.8-1.2
    from service.table1 import COEFFICIENTS, fit_case, load_table1
    sc = load_table1()
    est, white, corrected = [], [], []
    clean = table1_flight(sc, noisy=False)       # noise-free: the same for every seed
    for seed in range(120):
        sig = np.array([sc.noisy_variant[c] for c in ("q", "r", "ay", "az")])
        e = ar_noise(clean.y.shape, sig, (0.8,), 5_000 + seed)
        r = fit_case(sc, clean.with_y(clean.y + e), "instrument", weights=None)
        est.append([r.value(k) for k in COEFFICIENTS])
        white.append([r.sigma(k) for k in COEFFICIENTS])
        corrected.append([r.sigma_coloured(k) for k in COEFFICIENTS])
    scatter = np.std(est, axis=0, ddof=1)
    assert np.all(np.mean(white, axis=0) / scatter < 0.5)
    ratio = np.mean(corrected, axis=0) / scatter
    assert np.all((ratio > 0.8) & (ratio < 1.2)), ratio


def test_an_unidentified_direction_leaves_the_identified_block_as_it_was():
    # a parameter that duplicates another: the fit's projection is the same, so is the middle
    rng = np.random.default_rng(5)
    N, C, P = 150, 4, 4
    J = rng.normal(size=(N, C, P)) * np.array([1.0, 1e3, 1e-2, 5.0])    # scales far apart
    e = ar_noise((N, C), np.ones(C), (0.8,), 21)
    w = np.array([1.0, 2.0, 0.5, 1.0])
    once = coloured.coloured_information(J, w, e)
    twice = coloured.coloured_information(np.concatenate((J, J[:, :, 1:2]), axis=2), w, e)
    assert once.orders == twice.orders and once.settled and twice.settled
    np.testing.assert_allclose(twice.B[:P, :P], once.B, rtol=1e-6)


def test_degenerate_channels_give_finite_middles():
    rng = np.random.default_rng(6)
    N, C, P = 60, 4, 5
    J = rng.normal(size=(N, C, P))
    e = ar_noise((N, C), np.ones(C), (0.8,), 22)
    e[:, 3] = 0.0                                            # a channel fitted exactly
    w = np.array([1.0, 1.0, 0.0, 1.0])                       # and one left out of the fit
    out = coloured.coloured_information(J, w, e)
    assert np.all(np.isfinite(out.B)) and np.all(np.linalg.eigvalsh(out.B) > -1e-9 * np.abs(out.B).max())
    tiny = coloured.coloured_information(J[:5, :1], np.ones(1), e[:5, :1])   # as many parameters as samples
    assert np.all(np.isfinite(tiny.B))


def test_a_window_of_few_correlation_times_is_flagged_and_stays_bounded():
    # AR(1) noise of coefficient 0.97 on the 100-sample Table 1 window: three correlation times;
    # the fit absorbs most of the slow noise and the fixed point drifts without its bounds
    from service.table1 import fit_case, load_table1
    sc = load_table1()
    flagged = 0
    clean = table1_flight(sc, noisy=False)       # noise-free: the same for every seed
    for seed in range(8):
        sig = np.array([sc.noisy_variant[c] for c in ("q", "r", "ay", "az")])
        data = clean.with_y(clean.y + ar_noise(clean.y.shape, sig, (0.97,), 9_000 + seed))
        r = fit_case(sc, data, "instrument", weights=None)
        flagged += any("coloured sigmas approximate" in w for w in r.warnings)
        assert all(r.sigma_coloured(k) > r.sigma(k) for k in ("Cm0", "Cn0", "Cma", "Cza"))
        # the noise model the covariance came from: its variance within MAX_GAIN of the residuals'
        e = data.y - r.prediction
        sig = np.array([r.channels[c].sigma for c in ("q", "r", "ay", "az")])
        out = coloured.coloured_information(r.handoff.jacobian.prediction.jac, 1.0 / sig ** 2, e)
        assert np.all((out.variances > 0) & (out.variances <= coloured.MAX_GAIN * e.var(axis=0) * (1 + 1e-12)))
        assert out.approximate == any("coloured sigmas approximate" in w for w in r.warnings)
    assert flagged >= 4


def test_orders_of_all_channels_at_once_are_levinsons():
    """The Cholesky factor's diagonal gives the same BIC orders as Levinson-Durbin per
    channel, on short and long records of several orders; a channel without noise (no
    positive definite Toeplitz matrix) sends every channel through Levinson-Durbin."""
    rng = np.random.default_rng(3)
    picked = set()
    for trial in range(60):
        n = int(rng.integers(40, 800))
        e = np.column_stack([ar_noise((n, 1), [1.0], tuple(rng.uniform(-0.3, 0.3, size=k)), seed=trial * 4 + k)[:, 0]
                             for k in range(4)])
        if trial % 10 == 0:
            e[:, 2] = 0.0
        r = coloured.autocovariances(e, min(coloured.MAX_ORDER, n // 10) + 1)
        each = [coloured.ar_order(r[:, c], n) for c in range(4)]
        assert coloured.ar_orders(r, n).tolist() == each
        picked |= set(each)
    assert {0, 1, 2} <= picked          # the orders BIC picks are not all the same


def test_a_fit_told_to_leave_the_coloured_covariance_out_has_the_same_white_one():
    from estimator.fitting.covariance import covariances
    rng = np.random.default_rng(3)
    jac = rng.normal(size=(200, 4, 3))
    e = rng.normal(size=(200, 4)) * np.array([0.1, 0.1, 1.0, 1.0])
    sig = np.array([0.1, 0.1, 1.0, 1.0])
    full = covariances(jac, e, sig, ("a", "b", "c"), [])
    white, none = covariances(jac, e, sig, ("a", "b", "c"), [], coloured=False)
    np.testing.assert_array_equal(white, full[0])
    assert np.all(np.isnan(none)) and np.all(np.isfinite(full[1]))
