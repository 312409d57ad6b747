"""The banded collocation solver against scipy.integrate.solve_bvp, whose method it
reproduces, and against an exact solution (issue 15)."""
import numpy as np
import pytest
from scipy.integrate import solve_bvp

from lambda_exu.inversion.collocation import solve_collocation

LAM, EPS = 20.0, 50.0  # e^{+-20 t}: a dichotomy, as the internal dynamics have


def fun(t, y):
    """y1'' = LAM^2 y1 + EPS y1^3 + g(t), with g such that y1 = sin(pi t)."""
    s = np.sin(np.pi * t)
    g = -(np.pi**2 + LAM**2) * s - EPS * s**3
    return np.vstack([y[1], LAM**2 * y[0] + EPS * y[0] ** 3 + g])


def jac(t, y):
    J = np.zeros((t.size, 2, 2))
    J[:, 0, 1] = 1.0
    J[:, 1, 0] = LAM**2 + 3 * EPS * y[0] ** 2
    return J


RA, RB = np.array([[1.0, 0.0]]), np.array([[1.0, 0.0]])  # y1(0) = y1(1) = 0


@pytest.mark.parametrize("tol", [1e-4, 1e-7])
def test_same_mesh_and_solution_as_solve_bvp(tol):
    x = np.linspace(0, 1, 11)
    y0 = np.zeros((2, x.size))
    ours = solve_collocation(fun, jac, RA, RB, x, y0, tol=tol, bc_tol=tol, max_nodes=10_000)
    ref = solve_bvp(fun, lambda a, b: np.array([a[0], b[0]]), x, y0,
                    fun_jac=lambda t, y: np.moveaxis(jac(t, y), 0, -1), tol=tol,
                    bc_tol=tol, max_nodes=10_000)
    assert ours.success and ref.success
    # the same method: the same refinements, hence the same mesh, and the same
    # collocation solution up to Newton's stopping rule (residuals 1.5 orders below
    # tol; the Newton iterates differ: solve_bvp evaluates the midpoint Jacobians,
    # ours averages the node ones)
    np.testing.assert_array_equal(ours.x, ref.x)
    assert ours.niter == ref.niter
    np.testing.assert_allclose(ours.y, ref.y, rtol=0, atol=tol * 1e-2)
    np.testing.assert_allclose(ours.rms_residuals, ref.rms_residuals, rtol=0.05)
    assert ours.rms_residuals.max() <= tol
    # and the exact solution: measured 0.06 tol (1e-4) and 0.014 tol (1e-7)
    t = np.linspace(0, 1, 501)
    exact = np.vstack([np.sin(np.pi * t), np.pi * np.cos(np.pi * t)])
    assert np.abs(ours.sol(t) - exact).max() < tol


def test_interpolated_jacobian_same_solution():
    """A Jacobian from a coarser mesh changes the Newton matrix only."""
    x = np.linspace(0, 1, 41)
    y0 = np.zeros((2, x.size))
    exact = solve_collocation(fun, jac, RA, RB, x, y0, tol=1e-7, bc_tol=1e-7,
                              max_nodes=10_000)
    xc = np.linspace(0, 1, 6)
    guess = solve_collocation(fun, jac, RA, RB, x, y0, tol=1e-7, bc_tol=1e-7,
                              max_nodes=10_000,
                              jac_guess=(xc, jac(xc, np.zeros((2, xc.size)))))
    np.testing.assert_array_equal(guess.x, exact.x)
    # Newton stops with residuals 1.5 orders below tol: 1e-9 on a solution of size pi
    np.testing.assert_allclose(guess.y, exact.y, rtol=0, atol=1e-9)


def test_too_many_nodes_and_bad_conditions():
    x = np.linspace(0, 1, 5)
    out = solve_collocation(fun, jac, RA, RB, x, np.zeros((2, 5)), tol=1e-10,
                            bc_tol=1e-10, max_nodes=20)
    assert not out.success and out.status == 1 and "nodes" in out.message
    with pytest.raises(ValueError, match=r"\(2, 2\) and \(1, 2\) do not give 2"):
        solve_collocation(fun, jac, np.eye(2), RB, x, np.zeros((2, 5)), tol=1e-6,
                          bc_tol=1e-6, max_nodes=100)
