"""Collocation solver for two-point boundary-value problems with linear separated end
conditions, solved with a banded LU.

The method is the one of ``scipy.integrate.solve_bvp`` (Kierzenka and Shampine, ACM TOMS
27, 2001): a C1 cubic spline through the nodes whose derivative equals the right-hand
side at the nodes and interval midpoints (fourth-order Lobatto IIIA), Newton's method
with the affine-invariant backtracking of ``solve_bvp``, the rms relative residual of
each interval from five-point Lobatto quadrature, and one or two nodes inserted into
each interval whose residual exceeds the tolerance. So ``tol`` means exactly what it
means for ``solve_bvp``.

What differs is the linear algebra, which took a third of the stable inversion's time
in ``solve_bvp`` (assembling a sparse matrix and a general sparse LU): with the end
conditions ``Ra y(a) = 0`` first and ``Rb y(b) = 0`` last, the Newton matrix is banded
(lower bandwidth ``ka + n - 1``, upper ``2 n - 1 - ka``), filled in place and factored by
LAPACK's banded LU with partial pivoting (``dgbtrf``), which is stable for dichotomic
problems in this ordering. The right-hand side's Jacobian is asked for at the nodes only;
at the midpoints Newton uses the mean of the two node values (second order in the
interval length; Newton needs an approximation only, the residual is always exact).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.linalg import lapack

from ..exceptions import ParameterError

__all__ = ["CollocationResult", "solve_collocation"]

#: ``solve_bvp``'s messages for its status codes
MESSAGES = {
    0: "The algorithm converged to the desired accuracy.",
    1: "The maximum number of mesh nodes is exceeded.",
    2: "A singular Jacobian encountered when solving the collocation system.",
    3: "The solver was unable to satisfy boundary conditions tolerance on iteration 10.",
}
#: outer iterations (Newton solve, residual estimate, mesh insertion), as solve_bvp
_MAX_ITERATIONS = 10
#: solve_bvp's Newton constants: Jacobian evaluations, iterations, Armijo constant,
#: backtracking factor and number of backtracking steps
_MAX_NJEV, _MAX_ITER, _SIGMA, _TAU, _N_TRIAL = 4, 8, 0.2, 0.5, 4
#: Lobatto points of the residual estimate inside an interval, fraction of h
_LOBATTO = 0.5 + 0.5 * np.array([1.0, -1.0]) * (3 / 7) ** 0.5


@dataclass(frozen=True)
class CollocationResult:
    """Outcome of :func:`solve_collocation` (the fields of ``solve_bvp``'s result).

    Attributes
    ----------
    x : ndarray, shape (m,)
        Final mesh.
    y, yp : ndarray, shape (n, m)
        Solution and right-hand side at the nodes.
    rms_residuals : ndarray, shape (m - 1,)
        Rms relative residual of each interval.
    niter : int
        Outer iterations.
    status : int
        0 converged, 1 too many nodes, 2 singular Newton matrix, 3 end conditions not
        met in the allowed iterations.
    message : str
    """

    x: np.ndarray
    y: np.ndarray
    yp: np.ndarray
    rms_residuals: np.ndarray
    niter: int
    status: int
    message: str

    @property
    def success(self) -> bool:
        return self.status == 0

    def sol(self, t: np.ndarray) -> np.ndarray:
        """The collocation spline at times ``t``, shape (n, len(t))."""
        from scipy.interpolate import CubicHermiteSpline  # 0.4 s to import

        return CubicHermiteSpline(self.x, self.y, self.yp, axis=1)(t)


class _Banded:
    """Newton matrix of the collocation system in LAPACK band storage.

    Rows: ``Ra`` (ka), the n collocation residuals of each interval, ``Rb``; columns:
    the nodes' states, node-major.
    """

    def __init__(self, n: int, m: int, Ra: np.ndarray, Rb: np.ndarray):
        ka = Ra.shape[0]
        self.kl, self.ku = ka + n - 1, 2 * n - 1 - ka
        ld = 2 * self.kl + self.ku + 1
        N = n * m
        # A[i, j] sits at (kl + ku + i - j) + j ld of the column-major band array; the
        # blocks of interval k are those of interval 0 shifted by n k ld
        r, c = np.arange(n)[:, None], np.arange(n)[None, :]
        shift = (n * ld) * np.arange(m - 1)[:, None]
        base = self.kl + self.ku + ka + r - c + c * ld
        self._i0 = (base.ravel()[None] + shift).ravel()
        self._i1 = ((base + n * ld - n).ravel()[None] + shift).ravel()
        rb = np.arange(n - ka)[:, None]
        self._bc = np.r_[(self.kl + self.ku + np.arange(ka)[:, None] - c + c * ld).ravel(),
                         (self.kl + self.ku + ka + rb - c + (n * (m - 1) + c) * ld).ravel()]
        self._bc_values = np.r_[Ra.ravel(), Rb.ravel()]
        self.shape = (ld, N)

    def factor(self, A0: np.ndarray, A1: np.ndarray):
        """LU of the matrix with interval blocks d res_k / d y_k = A0[k] and
        d res_k / d y_{k+1} = A1[k]; None if singular."""
        buf = np.zeros(self.shape[0] * self.shape[1])
        buf[self._i0] = A0.ravel()
        buf[self._i1] = A1.ravel()
        buf[self._bc] = self._bc_values
        lu, piv, info = lapack.dgbtrf(buf.reshape(self.shape, order="F"), self.kl,
                                      self.ku, overwrite_ab=1)
        return None if info > 0 else (lu, piv)

    def solve(self, lu, b: np.ndarray) -> np.ndarray:
        return lapack.dgbtrs(lu[0], self.kl, self.ku, b, lu[1])[0]


def _collocation(fun, x, h, y):
    """Collocation residuals (n, m - 1), f at the nodes and at the midpoints."""
    f = fun(x, y)
    y_mid = 0.5 * (y[:, 1:] + y[:, :-1]) - 0.125 * h * (f[:, 1:] - f[:, :-1])
    f_mid = fun(x[:-1] + 0.5 * h, y_mid)
    res = y[:, 1:] - y[:, :-1] - h / 6 * (f[:, :-1] + f[:, 1:] + 4 * f_mid)
    return res, f, f_mid


def _newton(fun, jac, x, h, y, Ra, Rb, tol, bc_tol, J_guess=None):
    """``solve_bvp``'s Newton iteration (same constants and stopping rule) on one mesh.

    ``J_guess`` (node Jacobians) replaces the first Jacobian evaluation; a step that
    then needs backtracking re-evaluates it exactly at the iterate.

    Returns the iterate, its collocation residuals, f at nodes and midpoints, the node
    Jacobians of the last Newton matrix, and whether that matrix was singular.
    """
    n, m = y.shape
    eye = np.eye(n)
    band = _Banded(n, m, Ra, Rb)
    hh = h[:, None, None]
    # stop when the midpoint residuals are 1.5 orders below tol (solve_bvp's rule)
    tol_r = 2 / 3 * h * 5e-2 * tol

    def residual(y_):
        res, f, f_mid = _collocation(fun, x, h, y_)
        bc = np.r_[Ra @ y_[:, 0], Rb @ y_[:, -1]]
        return res, f, f_mid, bc, np.r_[bc[:Ra.shape[0]], res.T.ravel(), bc[Ra.shape[0]:]]

    res, f, f_mid, bc, vec = residual(y)
    njev, recompute, lu, J = 0, True, None, J_guess
    for _ in range(_MAX_ITER):
        if recompute:
            J = jac(x, y) if J is None else J
            Jm = 0.5 * (J[:-1] + J[1:])
            A0 = -eye - hh / 6 * (J[:-1] + 2 * Jm) - hh**2 / 12 * (Jm @ J[:-1])
            A1 = eye - hh / 6 * (J[1:] + 2 * Jm) + hh**2 / 12 * (Jm @ J[1:])
            njev += 1
            lu = band.factor(A0, A1)
            if lu is None:
                return y, res, f, f_mid, J, True
            step = band.solve(lu, vec)
            cost = step @ step
        y_step = step.reshape(m, n).T
        alpha = 1.0
        # backtracking on the affine-invariant cost |J^-1 res|^2
        for trial in range(_N_TRIAL + 1):
            y_new = y - alpha * y_step
            res, f, f_mid, bc, vec = residual(y_new)
            step_new = band.solve(lu, vec)
            cost_new = step_new @ step_new
            if cost_new < (1 - 2 * alpha * _SIGMA) * cost:
                break
            if trial < _N_TRIAL:
                alpha *= _TAU
        y = y_new
        if njev == _MAX_NJEV:
            break
        if np.all(np.abs(res) < tol_r * (1 + np.abs(f_mid))) and \
                np.all(np.abs(bc) < bc_tol):
            break
        recompute = alpha != 1.0
        if recompute:
            J = None
        else:
            step, cost = step_new, cost_new
    return y, res, f, f_mid, J, False


def _rms_residuals(fun, x, h, y, f, res, f_mid):
    """Rms relative residual per interval by five-point Lobatto quadrature (the
    residual vanishes at the nodes), as ``solve_bvp`` estimates it."""
    tau = _LOBATTO[:, None]
    h00, h10 = 2 * tau**3 - 3 * tau**2 + 1, tau**3 - 2 * tau**2 + tau
    h01, h11 = -2 * tau**3 + 3 * tau**2, tau**3 - tau**2
    d00, d10 = 6 * tau**2 - 6 * tau, 3 * tau**2 - 4 * tau + 1
    d11 = 3 * tau**2 - 2 * tau
    y0, y1, f0, f1 = y[:, :-1], y[:, 1:], f[:, :-1], f[:, 1:]
    # both Lobatto points in one call: (n, 2 (m - 1))
    yl = np.concatenate([h00[k] * y0 + h10[k] * h * f0 + h01[k] * y1 + h11[k] * h * f1
                         for k in range(2)], 1)
    dyl = np.concatenate([d00[k] * (y0 - y1) / h + d10[k] * f0 + d11[k] * f1
                          for k in range(2)], 1)
    fl = fun(np.concatenate([x[:-1] + tau[k] * h for k in range(2)]), yl)
    rl = np.sum(((dyl - fl) / (1 + np.abs(fl))) ** 2, axis=0)
    r_mid = np.sum((1.5 * res / h / (1 + np.abs(f_mid))) ** 2, axis=0)
    return (0.5 * (32 / 45 * r_mid + 49 / 90 * (rl[:h.size] + rl[h.size:]))) ** 0.5


def _interpolate(x_old: np.ndarray, J_old: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Node Jacobians linearly interpolated onto the mesh ``x``, (m, n, n)."""
    i = np.clip(np.searchsorted(x_old, x) - 1, 0, x_old.size - 2)
    w = ((x - x_old[i]) / (x_old[i + 1] - x_old[i]))[:, None, None]
    return (1 - w) * J_old[i] + w * J_old[i + 1]


def solve_collocation(fun: Callable[[np.ndarray, np.ndarray], np.ndarray],
                      jac: Callable[[np.ndarray, np.ndarray], np.ndarray],
                      Ra: np.ndarray, Rb: np.ndarray, x: np.ndarray, y: np.ndarray,
                      tol: float, bc_tol: float, max_nodes: int,
                      jac_guess: tuple[np.ndarray, np.ndarray] | None = None
                      ) -> CollocationResult:
    """Solve y' = fun(x, y) on [x[0], x[-1]] with Ra y(x[0]) = 0, Rb y(x[-1]) = 0.

    Parameters
    ----------
    fun : callable
        ``fun(x, y)`` with x (m,), y (n, m), returns (n, m).
    jac : callable
        ``jac(x, y)`` returns d fun / d y as (m, n, n).
    Ra, Rb : ndarray, shape (ka, n) and (n - ka, n)
        Linear end conditions.
    x : ndarray, shape (m,)
        Initial mesh (increasing).
    y : ndarray, shape (n, m)
        Initial guess.
    tol : float
        Bound on every interval's rms relative residual (as ``solve_bvp``'s ``tol``).
    bc_tol : float
        Bound on the end-condition residuals.
    max_nodes : int
        Mesh size limit.
    jac_guess : (x_old, J_old), optional
        Node Jacobians (m_old, n, n) on a mesh ``x_old`` covering [x[0], x[-1]],
        interpolated for the first Newton matrix instead of evaluating ``jac`` (e.g.
        at the solution of a looser tolerance on a coarser mesh). After a mesh
        refinement the previous Newton matrix's Jacobians are interpolated likewise.

    Notes
    -----
    The Jacobian depends on the solution weakly and smoothly in time, so an
    interpolated one costs Newton little (a step that needs backtracking re-evaluates
    it); it changes only the Newton matrix, never the collocation equations or the
    residual test.
    """
    Ra, Rb = np.atleast_2d(Ra), np.atleast_2d(Rb)
    n = y.shape[0]
    if Ra.shape[1] != n or Rb.shape[1] != n or Ra.shape[0] + Rb.shape[0] != n:
        raise ParameterError(f"end conditions of shapes {Ra.shape} and {Rb.shape} do not "
                             f"give {n} conditions on {n} states")
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    status, iteration = 0, 0
    while True:
        h = np.diff(x)
        J_guess = None if jac_guess is None else _interpolate(*jac_guess, x)
        y, res, f, f_mid, J, singular = _newton(fun, jac, x, h, y, Ra, Rb, tol, bc_tol,
                                                J_guess)
        jac_guess = None if J is None else (x, J)
        iteration += 1
        rms = _rms_residuals(fun, x, h, y, f, res, f_mid)
        if singular:
            status = 2
            break
        insert_1, = np.nonzero((rms > tol) & (rms < 100 * tol))
        insert_2, = np.nonzero(rms >= 100 * tol)
        added = insert_1.size + 2 * insert_2.size
        if x.size + added > max_nodes:
            status = 1
            break
        bc_res = np.abs(np.r_[Ra @ y[:, 0], Rb @ y[:, -1]]).max()
        if added:
            from scipy.interpolate import CubicHermiteSpline

            spline = CubicHermiteSpline(x, y, f, axis=1)
            x = np.sort(np.r_[x, 0.5 * (x[insert_1] + x[insert_1 + 1]),
                              (2 * x[insert_2] + x[insert_2 + 1]) / 3,
                              (x[insert_2] + 2 * x[insert_2 + 1]) / 3])
            y = spline(x)
        elif bc_res <= bc_tol:
            break
        elif iteration >= _MAX_ITERATIONS:
            status = 3
            break
    return CollocationResult(x, y, f, rms, iteration, status, MESSAGES[status])
