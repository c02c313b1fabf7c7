"""Gauss-Newton steps for warm starts: the least-squares solution, found in few evaluations."""

from dataclasses import replace

import numpy as np
import pytest
from helpers import table1_flight
from scipy.optimize import least_squares

from estimator.data import FlightData
from estimator.fitting.gauss_newton import REACH, STEP_TOL, accelerated, decompose, gauss_newton
from estimator.fitting.output_error import refit
from service.table1 import fit_case, load_table1

T = np.linspace(0.0, 2.0, 200)
TRUTH = np.array([3.0, 1.7, 0.4])          # a damped oscillation: amplitude, decay, frequency / 2 pi
SIGMA = 0.05


def _model(x):
    a, b, f = x
    return a * np.exp(-b * T) * np.cos(2 * np.pi * f * T)


def _problem(seed):
    y = _model(TRUTH) + SIGMA * np.random.default_rng(seed).normal(size=T.size)

    def fun(x):
        return (_model(x) - y) / SIGMA

    def jac(x):
        a, b, f = x
        e, c, s = np.exp(-b * T), np.cos(2 * np.pi * f * T), np.sin(2 * np.pi * f * T)
        return np.column_stack((e * c, -a * T * e * c, -a * e * s * 2 * np.pi * T)) / SIGMA

    return fun, jac


def test_from_near_the_solution_it_stops_within_a_hundredth_of_a_sigma_of_least_squares():
    fun, jac = _problem(3)
    ref = least_squares(fun, TRUTH, jac=jac, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    sigma = np.sqrt(np.diag(np.linalg.inv(ref.jac.T @ ref.jac)))
    start = ref.x + np.array([2.0, -2.0, 1.5]) * sigma           # a couple of sigmas away
    lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
    out = gauss_newton(lambda x, j: (fun(x), jac(x) if j else None), start, lo, hi)
    assert out.converged, out.message
    assert out.nfev <= 5 and out.njev <= 3, (out.nfev, out.njev)   # the bend calls for plain steps
    assert np.all(np.abs(out.x - ref.x) <= STEP_TOL * sigma), (out.x - ref.x) / sigma
    assert out.cost == pytest.approx(0.5 * np.sum(fun(out.x) ** 2), rel=1e-12)


def test_a_step_across_a_bound_ends_unconverged_inside_the_bounds():
    fun, jac = _problem(4)
    lo = np.array([0.0, 0.0, 0.0])
    hi = np.array([10.0, 1.5, 1.0])                               # the decay's solution lies beyond 1.5
    out = gauss_newton(lambda x, j: (fun(x), jac(x) if j else None), np.array([3.0, 1.45, 0.4]), lo, hi)
    assert not out.converged and "bounds" in out.message
    assert np.all((out.x >= lo) & (out.x <= hi))


def test_an_uphill_start_ends_unconverged_at_the_best_point_seen():
    fun, jac = _problem(5)
    start = np.array([3.0, 1.7, 1.9])                            # far off in frequency: steps go uphill
    out = gauss_newton(lambda x, j: (fun(x), jac(x) if j else None), start, np.full(3, -np.inf),
                       np.full(3, np.inf), max_evaluations=6)
    best_seen = 0.5 * np.sum(fun(start) ** 2)
    assert out.cost <= best_seen
    if not out.converged:
        assert out.message in ("no step lowers the cost", "evaluation limit reached")


def _cold_then_next(sc):
    """Cold instrument fits of Table 1's noise seeds 0 and 1: ``(fit of 0, data of 1, fit of 1)``."""
    previous = fit_case(sc, table1_flight(sc, 0), "instrument")
    data = table1_flight(sc, 1)
    return previous, data, fit_case(sc, data, "instrument")


def test_a_warm_table1_refit_takes_two_evaluations_and_matches_the_cold_fit():
    sc = load_table1()
    previous, data, cold = _cold_then_next(sc)
    warm = refit(previous, data, weights=sc.fit["weights"])
    assert warm.converged and "sigma" in warm.message, warm.message
    assert warm.evaluations <= 3 and warm.evaluations < cold.evaluations, (warm.evaluations, cold.evaluations)
    assert warm.jacobians == 0          # the same grid: the previous fit's Jacobian served
    for n in cold.free_names:
        assert abs(warm.value(n) - cold.value(n)) <= 2 * STEP_TOL * cold.sigma(n), n
        # the covariance may come from the Jacobian one short (chord) step before the solution
        assert abs(warm.sigma(n) / cold.sigma(n) - 1) < 5e-3, n


def test_a_refit_on_the_same_grid_reads_the_residuals_at_the_previous_solution_from_it():
    # a cold fit may end on a chord step: its last Jacobian one short step before its solution,
    # whose outputs it holds; on the same grid the refit's first residuals need no evaluation
    sc = load_table1()
    previous, data, _ = _cold_then_next(sc)
    handoff = previous.handoff
    assert not np.array_equal(handoff.jacobian.theta, handoff.solution.theta)   # the case: a Jacobian off the solution
    warm = refit(previous, data, weights=sc.fit["weights"])
    assert warm.converged and warm.jacobians == 0
    assert warm.evaluations == 1          # the outputs at the chord step's end, nothing at the start


def test_a_cold_fit_hands_on_a_jacobian_from_within_reach_of_its_solution():
    # its last chord step may be long (2-3 sigmas on Table 1 from the least-squares start):
    # the Jacobian kept for the covariance and later refits is evaluated again nearer
    sc = load_table1()
    for seed in (0, 3):
        cold = fit_case(sc, table1_flight(sc, seed), "instrument")
        assert cold.converged
        sigma = np.array([cold.sigma(n) for n in cold.free_names])
        x = np.array([cold.value(n) for n in cold.free_names])
        assert np.all(np.abs(cold.handoff.jacobian.theta - x) <= REACH * sigma)


def test_a_chord_step_ends_a_warm_fit_without_a_last_jacobian_and_agrees_with_a_fresh_one():
    fun, jac = _problem(6)
    calls = []

    def evaluate(x, j):
        calls.append(j)
        return fun(x), jac(x) if j else None

    ref = least_squares(fun, TRUTH, jac=jac, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    sigma = np.sqrt(np.diag(np.linalg.inv(ref.jac.T @ ref.jac)))
    start = ref.x + 0.5 * sigma
    out = gauss_newton(evaluate, start, np.full(3, -np.inf), np.full(3, np.inf))
    assert out.converged and calls == [True, False], calls       # one Jacobian, then residuals only
    assert np.array_equal(out.jacobian_at, start) and not np.array_equal(out.x, start)
    assert np.all(np.abs(out.x - ref.x) <= STEP_TOL * sigma)
    fresh = gauss_newton(lambda x, j: (fun(x), jac(x)), out.x, np.full(3, -np.inf), np.full(3, np.inf))
    assert fresh.converged and fresh.nfev == 1                    # the full test at x agrees


def test_a_refit_from_a_collapsed_start_falls_back_to_the_trust_region_and_converges():
    sc = load_table1()
    data = table1_flight(sc, 2)
    cold = fit_case(sc, data, "instrument")
    bad = cold.parameters.with_values({"Cma": -0.02, "Cza": -0.02})
    warm = refit(replace(cold, parameters=bad), data, weights=sc.fit["weights"])
    assert warm.converged and "termination condition" in warm.message, warm.message   # least_squares'
    assert warm.evaluations > 3
    for n in ("Cma", "Cza", "Cm0", "Cn0"):
        assert abs(warm.value(n) - cold.value(n)) <= 0.05 * cold.sigma(n), n


def test_the_previous_jacobian_serves_only_on_the_same_grid():
    sc = load_table1()
    data = table1_flight(sc, 3)
    first = fit_case(sc, data, "instrument")
    lin = first.handoff.jacobian
    assert lin is not None and lin.serves(data, first.parameters)
    other = FlightData(data.t, data.y, data.V * 1.001, data.qbar, data.p, sc.vehicle)   # other conditions
    assert not lin.serves(other, first.parameters)
    again = refit(first, other, weights=sc.fit["weights"])
    assert again.converged and again.jacobians >= 1    # a Jacobian of its own
    # another fixed value: the outputs differ, so the old ones must not serve
    changed = first.parameters.with_value("Cmq", 2 * first.value("Cmq"))
    assert not lin.serves(data, changed)
    moved = refit(replace(first, parameters=changed), data, weights=sc.fit["weights"])
    fresh = refit(replace(first, parameters=changed, handoff=None), data, weights=sc.fit["weights"])
    assert moved.jacobians >= 1
    np.testing.assert_allclose(moved.prediction, fresh.prediction, rtol=0, atol=1e-9)


def test_damped_steps_converge_where_the_plain_ones_find_no_step_down():
    fun, jac = _problem(6)
    start = np.array([1.0, 1.7, 0.55])                 # the plain step overshoots, and again damped
    inf = np.full(3, np.inf)
    plain = gauss_newton(lambda x, j: (fun(x), jac(x) if j else None), start, -inf, inf)
    assert not plain.converged and plain.message == "no step lowers the cost"
    out = gauss_newton(lambda x, j: (fun(x), jac(x) if j else None), start, -inf, inf, levenberg=True)
    assert out.converged, out.message
    ref = least_squares(fun, start, jac=jac, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    sigma = np.sqrt(np.diag(np.linalg.inv(ref.jac.T @ ref.jac)))
    assert np.all(np.abs(out.x - ref.x) <= STEP_TOL * sigma), (out.x - ref.x) / sigma


def test_with_damped_steps_a_parameter_pushed_across_its_bound_is_held_there():
    fun, jac = _problem(4)
    lo = np.array([0.0, 0.0, 0.0])
    hi = np.array([10.0, 1.5, 1.0])                               # the decay's solution lies beyond 1.5
    start = np.array([3.0, 1.45, 0.4])
    out = gauss_newton(lambda x, j: (fun(x), jac(x) if j else None), start, lo, hi, levenberg=True)
    assert out.converged, out.message
    ref = least_squares(fun, start, jac=jac, bounds=(lo, hi), xtol=1e-14, ftol=1e-14, gtol=1e-14)
    assert ref.x[1] == pytest.approx(1.5) and out.x[1] == pytest.approx(1.5, abs=1e-8)
    J = jac(ref.x)[:, [0, 2]]                                     # the others: their own sigmas
    sigma = np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
    assert np.all(np.abs(out.x[[0, 2]] - ref.x[[0, 2]]) <= STEP_TOL * sigma)
    assert np.all((out.x >= lo) & (out.x <= hi))


def _two_decays(seed):
    """A sum of two decays, whose rates trade against each other along a curved valley."""
    t = np.linspace(0.0, 5.0, 200)

    def model(x):
        return x[0] * np.exp(-x[1] * t) + x[2] * np.exp(-x[3] * t)

    y = model(np.array([1.0, 1.0, 1.0, 3.0])) + 0.01 * np.random.default_rng(seed).normal(size=t.size)

    def evaluate(x, jacobian):
        e1, e2 = np.exp(-x[1] * t), np.exp(-x[3] * t)
        J = np.column_stack((e1, -x[0] * t * e1, e2, -x[2] * t * e2)) / 0.01
        return (model(x) - y) / 0.01, J if jacobian else None

    return evaluate


def test_geodesic_acceleration_follows_a_curved_valley_in_no_more_jacobians():
    inf = np.full(4, np.inf)
    fewer = 0
    for seed in range(3):
        evaluate = _two_decays(seed)
        for start in ([1.5, 0.5, 0.5, 5.0], [1.2, 0.8, 1.0, 1.5]):
            start = np.array(start)
            plain = gauss_newton(evaluate, start, -inf, inf, levenberg=True, geodesic=False, max_evaluations=50)
            fast = gauss_newton(evaluate, start, -inf, inf, levenberg=True, max_evaluations=50)
            assert plain.converged and fast.converged, (plain.message, fast.message)
            J = evaluate(plain.x, True)[1]
            sigma = np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
            assert np.all(np.abs(fast.x - plain.x) <= 2 * STEP_TOL * sigma), (fast.x - plain.x) / sigma
            assert fast.njev <= plain.njev, (seed, start, fast.njev, plain.njev)
            fewer += fast.njev < plain.njev
    assert fewer >= 2                                # where the valley bends, it saves Jacobians


def test_the_geodesic_acceleration_is_the_residuals_second_derivative_through_the_normal_equations():
    evaluate = _two_decays(0)
    x = np.array([1.2, 0.8, 1.0, 2.5])
    r, J = evaluate(x, True)
    v = np.array([0.02, 0.03, -0.02, 0.05])
    t = np.linspace(0.0, 5.0, 200)
    r_vv = np.zeros_like(r)                           # v^T (d2 r / dx2) v, by hand
    for a_, k_, va, vk in ((x[0], x[1], v[0], v[1]), (x[2], x[3], v[2], v[3])):
        e = np.exp(-k_ * t)
        r_vv += (-2.0 * va * vk * t * e + vk * vk * a_ * t * t * e) / 0.01
    a = -np.linalg.solve(J.T @ J, J.T @ r_vv)
    inf = np.full(4, np.inf)
    out, probes = accelerated(evaluate, x, r, J, v, 0.0, decompose(J), -inf, inf)
    assert probes == 1
    np.testing.assert_allclose(out - v, 0.5 * a, rtol=0.02, atol=1e-6 * np.abs(a).max())
    held = v.copy()
    held[0] = 0.0                                     # held at a bound by the active set: it stays
    out, _ = accelerated(evaluate, x, r, J, held, 0.0, decompose(J), -inf, inf)
    assert out[0] == 0.0 and not np.allclose(out[1:], held[1:])
