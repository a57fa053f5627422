"""Weighted (robust) nonlinear least squares of AX = ZB on absolute station poses.

Unknowns: `X = T_fixture_refrx` and `C = T_beacon_transmitter`, each updated
on the manifold by a right perturbation, `X = X0 @ se3_exp(dx)`,
`C = C0 @ se3_exp(dc)` (12 parameters, [rot, trans] each). Residual of station i:

    r_i = se3_log( inv(T_beacon_fixture_i @ X) @ C @ T_transmitter_refrx_i )   (refrx frame)

With the measurements perturbed on the right, `T_beacon_fixture_i @ exp(b)`,
`T_transmitter_refrx_i @ exp(a)`, to first order `r_i = a - Ad(inv(X)) b`, so
the residual's covariance is

    S_i = Ad(inv(X)) cov_fixture_i Ad(inv(X))^T + cov_refrx_i

and the fit minimises the sum of `r_i^T S_i^-1 r_i` (each residual whitened by
the Cholesky factor of `S_i`). The Jacobian is taken at the identity of the
SE(3) log's own Jacobians (`dr/ddx = -I`, `dr/ddc = Ad(inv(T_transmitter_refrx_i))`),
exact at zero residual and off by O(|r|) ~ the sensor noise elsewhere: it
speeds the solve and does not move the solution.

`scipy.optimize.least_squares` does the solve; its robust losses act on each
whitened component, which is N(0, 1) for good data, so `f_scale` is a
chi-square(1) quantile.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2

from hybridd.geometry.se3 import T_inv, adjoint, se3_exp, se3_log

ROBUST_QUANTILE = 0.999
ROBUST_F_SCALE = float(np.sqrt(chi2.ppf(ROBUST_QUANTILE, 1)))  # 3.29 sigma per component


def residuals(
    X: np.ndarray, C: np.ndarray, T_beacon_fixture: np.ndarray, T_transmitter_refrx: np.ndarray
) -> np.ndarray:
    """r_i (N, 6), `[rot rad, trans m]` in the refrx frame."""
    E = T_inv(T_beacon_fixture @ X) @ C @ T_transmitter_refrx
    return se3_log(E)


def residual_covariances(
    X: np.ndarray, cov_fixture: np.ndarray, cov_refrx: np.ndarray
) -> np.ndarray:
    """S_i (N, 6, 6): both sensors' noise mapped to the residual's (refrx) frame."""
    Ad = adjoint(T_inv(X))
    return Ad @ cov_fixture @ Ad.T + cov_refrx


def mahalanobis2(r: np.ndarray, S: np.ndarray) -> np.ndarray:
    """r_i^T S_i^-1 r_i (N,)."""
    return np.einsum("ni,ni->n", r, np.linalg.solve(S, r[..., None])[..., 0])


@dataclass(frozen=True, slots=True)
class FitResult:
    X: np.ndarray
    C: np.ndarray
    information: np.ndarray  # 12x12 J^T J of [dx, dc] at the solution (right perturbations)
    nfev: int
    cost: float  # sum of squared whitened residuals (linear loss)
    success: bool


def fit(
    X0: np.ndarray,
    C0: np.ndarray,
    T_beacon_fixture: np.ndarray,
    T_transmitter_refrx: np.ndarray,
    cov_fixture: np.ndarray,
    cov_refrx: np.ndarray,
    loss: str = "linear",
    f_scale: float = ROBUST_F_SCALE,
    max_nfev: int = 100,
) -> FitResult:
    """Minimise the whitened AX = ZB residuals from (X0, C0).

    Returns the solution and the information matrix `J^T J` there; its
    inverse is the covariance in the units of the given sensor covariances
    (no rescaling here) of the right perturbations of X (refrx frame) and C
    (transmitter frame).
    """
    L_inv = _whitening(X0, cov_fixture, cov_refrx)
    J = _jacobian(L_inv, T_transmitter_refrx)

    def fun(d: np.ndarray) -> np.ndarray:
        X = X0 @ se3_exp(d[:6])
        C = C0 @ se3_exp(d[6:])
        r = residuals(X, C, T_beacon_fixture, T_transmitter_refrx)
        return np.einsum("nij,nj->ni", L_inv, r).reshape(-1)

    sol = least_squares(
        fun,
        np.zeros(12),
        jac=lambda d: J,
        method="trf",
        loss=loss,
        f_scale=f_scale,
        x_scale="jac",
        xtol=1e-14,
        ftol=1e-14,
        gtol=1e-14,
        max_nfev=max_nfev,
    )
    X = X0 @ se3_exp(sol.x[:6])
    C = C0 @ se3_exp(sol.x[6:])
    H = information_matrix(X, T_transmitter_refrx, cov_fixture, cov_refrx)
    S = residual_covariances(X, cov_fixture, cov_refrx)
    r = residuals(X, C, T_beacon_fixture, T_transmitter_refrx)
    cost = float(np.sum(mahalanobis2(r, S)))
    return FitResult(X, C, H, int(sol.nfev), cost, bool(sol.success))


def _whitening(X: np.ndarray, cov_fixture: np.ndarray, cov_refrx: np.ndarray) -> np.ndarray:
    """W_i = L_i^-1 (N, 6, 6) with S_i = L_i L_i^T."""
    return np.linalg.inv(np.linalg.cholesky(residual_covariances(X, cov_fixture, cov_refrx)))


def _jacobian(L_inv: np.ndarray, T_transmitter_refrx: np.ndarray) -> np.ndarray:
    """(6N, 12) whitened Jacobian of the residuals in [dx, dc] (see the module docstring)."""
    jac_c = L_inv @ adjoint(T_inv(T_transmitter_refrx))
    return np.concatenate([-L_inv, jac_c], axis=2).reshape(-1, 12)


def information_matrix(
    X: np.ndarray, T_transmitter_refrx: np.ndarray, cov_fixture: np.ndarray, cov_refrx: np.ndarray
) -> np.ndarray:
    """J^T J (12, 12) of the whitened problem at X: the inverse of the fit's covariance."""
    J = _jacobian(_whitening(X, cov_fixture, cov_refrx), T_transmitter_refrx)
    return J.T @ J


def information_condition(H: np.ndarray) -> float:
    """Reciprocal condition number of an information matrix at unit diagonal (0: singular)."""
    d = np.diag(H)
    if not np.all(d > 0):
        return 0.0
    s = 1.0 / np.sqrt(d)
    ev = np.linalg.eigvalsh(H * s[:, None] * s[None, :])
    return float(max(ev[0], 0.0) / ev[-1])
