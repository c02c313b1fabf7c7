"""The fitted parameters' covariance: Cramer-Rao and sandwich, white and coloured residuals.

Shared by the batch fits (:mod:`estimator.fitting.output_error`) and the recursive windows
(:mod:`estimator.windows.recursive`), so that both report their sigmas the same way.
"""

from __future__ import annotations

import numpy as np

from ..model.parameters import ParameterSet
from .coloured import coloured_information, gram, information_inverse


def covariances(jac: np.ndarray, e: np.ndarray, sig: np.ndarray, names, warnings: list,
                K: np.ndarray | None = None, coloured: bool = True):
    """The parameters' covariance, plain and for coloured residuals.

    Parameters
    ----------
    jac : ndarray (N, 4, P)
        Output sensitivities where the covariance is computed.
    e : ndarray (N, 4)
        Residuals at the solution.
    sig : ndarray (4,)
        The channels' weighting sigmas (infinite: a channel left out).
    names : tuple of str
        The free parameters.
    warnings : list
        Appended to: unidentified parameters, approximate coloured sigmas.
    K : ndarray (C, P, P), optional
        :func:`estimator.fitting.coloured.gram` of ``jac``, when the caller has it.
    coloured : bool
        False leaves the coloured covariance out (all NaN): a fit judged by its cost and
        white sigmas alone (a diagnosis's candidate) spares its cost.

    Returns
    -------
    cov, cov_coloured : ndarray (P, P)
        The sandwich ``A^-1 B A^-1`` with white residuals of each channel's
        variance, and with autoregressive ones (:mod:`estimator.fitting.coloured`).
    """
    N, C, P = jac.shape
    R = np.sum(e * e, axis=0) / N
    w = np.where(np.isfinite(sig), 1.0 / sig, 0.0) ** 2
    K = gram(jac) if K is None else K                 # (C, P, P): each channel's J_c^T J_c
    A = (w @ K.reshape(C, -1)).reshape(P, P)
    B = ((w * w * R) @ K.reshape(C, -1)).reshape(P, P)
    Ainv, unidentified, Aplus = _pinv(A, names)
    if unidentified:
        warnings.append("the data do not identify: " + ", ".join(unidentified))
    if not coloured:
        return Ainv @ B @ Ainv, np.full((P, P), np.nan)
    colour = coloured_information(jac, w, e, Aplus, K)
    if colour.approximate:
        warnings.append(f"coloured sigmas approximate: the residuals' noise model misses their "
                        f"autocovariance by {colour.miss:.0%} of the variance (a correlation time "
                        "that is a large part of the window)")
    return Ainv @ B @ Ainv, Ainv @ colour.B @ Ainv


def with_estimates(params: ParameterSet, x: np.ndarray, cov: np.ndarray, lo, hi,
                   warnings: list) -> ParameterSet:
    """``params`` with the free values ``x`` and their sigmas from ``cov``; warns of values at a bound."""
    names = params.free_names
    sig_par = np.sqrt(np.clip(np.diag(cov), 0, None))
    near = near_bound(x, lo) | near_bound(x, hi)
    at_bounds = [n for n, at in zip(names, near) if at]
    if at_bounds:
        warnings.append("at a bound: " + ", ".join(at_bounds))
    return params.with_values(dict(zip(names, x)), dict(zip(names, sig_par)))


def near_bound(x: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """``np.isclose(x, bound)`` for finite ``x``, without its cost per call."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(bound) & (np.abs(x - bound) <= 1e-8 + 1e-5 * np.abs(bound))


def _pinv(A: np.ndarray, names) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Inverse of the information matrix (:func:`estimator.fitting.coloured.information_inverse`).

    The parameters of the directions the data do not identify are named, and
    their variance comes out large rather than as a crash.  Also returns the
    plain pseudo-inverse, which the coloured covariance projects with.
    """
    plain, null, d = information_inverse(A)
    if not null.shape[1]:
        return plain, [], plain
    weak = np.abs(null).max(axis=1) > 0.3
    # unidentified directions: give them infinite variance along the null space
    inv = plain + (null @ null.T) / np.outer(d, d) * 1e30
    return inv, [n for n, flag in zip(names, weak) if flag], plain
