"""A small Levenberg-Marquardt solver for the markers' estimators.

The problems here are tiny (3 to 15 parameters, 6 to 40 residuals) and are solved many times
per frame (every correspondence hypothesis); scipy's ``least_squares`` costs about a
millisecond of Python overhead per call, this loop a tenth of that.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["LMResult", "levenberg_marquardt", "numeric_jacobian"]


@dataclass(frozen=True)
class LMResult:
    x: NDArray[np.float64]
    residuals: NDArray[np.float64]
    jacobian: NDArray[np.float64]
    cost: float  # sum of squared residuals
    iterations: int
    converged: bool


def numeric_jacobian(fun: Callable[[NDArray], NDArray], x: NDArray, r0: NDArray, steps: NDArray) -> NDArray:
    """Forward-difference Jacobian (m, n) of ``fun`` at ``x`` with per-parameter ``steps``."""
    J = np.empty((r0.size, x.size))
    for k in range(x.size):
        xk = x.copy()
        xk[k] += steps[k]
        col = (fun(xk) - r0) / steps[k]
        if not np.all(np.isfinite(col)):  # the forward step left the valid region: go backward
            xk[k] = x[k] - steps[k]
            col = (r0 - fun(xk)) / steps[k]
            if not np.all(np.isfinite(col)):
                col = np.zeros(r0.size)
        J[:, k] = col
    return J


def levenberg_marquardt(
    fun: Callable[[NDArray], NDArray],
    x0: NDArray,
    *,
    jac: Callable[[NDArray], NDArray] | None = None,
    steps: NDArray | None = None,
    max_iter: int = 50,
    xtol: float = 1e-10,
    ftol: float = 1e-12,
) -> LMResult:
    """Minimise ``sum(fun(x)**2)``.

    Parameters
    ----------
    fun : callable
        Residuals (m,) of parameters (n,); may raise ``FloatingPointError`` or return
        non-finite values for invalid parameters (the step is then rejected).
    x0 : ndarray, shape (n,)
    jac : callable, optional
        Jacobian (m, n); forward differences with ``steps`` otherwise.
    steps : ndarray, shape (n,), optional
        Finite-difference steps (default 1e-6 * max(1, |x|)).
    """
    x = np.asarray(x0, dtype=np.float64).copy()
    r = fun(x)
    if not np.all(np.isfinite(r)):
        return LMResult(x, r, np.full((r.size, x.size), np.nan), float("inf"), 0, False)
    cost = float(r @ r)
    lam = 1e-3
    converged = False
    it = 0
    J = np.zeros((r.size, x.size))
    while it < max_iter:
        it += 1
        if jac is not None:
            J = jac(x)
        else:
            h = steps if steps is not None else 1e-6 * np.maximum(1.0, np.abs(x))
            J = numeric_jacobian(fun, x, r, h)
        g = J.T @ r
        A = J.T @ J
        diag = np.diag(A).copy()
        diag[diag <= 0] = 1e-12
        improved = False
        for _ in range(12):
            try:
                dx = -np.linalg.solve(A + lam * np.diag(diag), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            if not np.all(np.isfinite(dx)):
                lam *= 10
                continue
            xn = x + dx
            with np.errstate(all="ignore"):
                try:
                    rn = fun(xn)
                except FloatingPointError:
                    rn = np.full_like(r, np.inf)
            cn = float(rn @ rn) if np.all(np.isfinite(rn)) else np.inf
            if cn < cost:
                small = np.linalg.norm(dx) <= xtol * (np.linalg.norm(x) + xtol)
                rel = (cost - cn) <= ftol * max(cost, 1e-300)
                x, r, cost = xn, rn, cn
                lam = max(lam / 3, 1e-9)
                improved = True
                if small or rel:
                    converged = True
                break
            lam *= 5
        if not improved:
            converged = True  # no descent direction left: a (local) minimum
            break
        if converged:
            break
    if jac is not None:
        J = jac(x)
    else:
        h = steps if steps is not None else 1e-6 * np.maximum(1.0, np.abs(x))
        J = numeric_jacobian(fun, x, r, h)
    return LMResult(x, r, J, cost, it, converged)
