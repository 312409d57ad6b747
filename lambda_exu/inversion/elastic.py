"""Elastic feedforward: servo-constraint inverse dynamics by stable inversion.

Equations (2)-(3) of the paper in the coordinates of :mod:`.planar`:

    M(z) z'' = f(z, z') + B u + C(z)^T lambda,   0 = c(z) (loop at J),
    0 = r_E(z) - r_d(t) (servo constraints).

For given elastic coordinates (q, q') and r_d(t) the four kinematic coordinates
(s1, s2, alpha1, alpha2) follow in closed form from the servo and loop constraints, their
rates from the velocity constraints, and (z'', u, lambda) from one linear solve. What
remains is the internal dynamics y' = F(t, y), y = (q, q'), 2n states. With E as output
they are unstable (non-minimum phase), so the bounded solution is found as a two-point
boundary-value problem on [t0 - T_pre, t0 + T + T_post]: the start state on the unstable
manifold, the end state on the stable manifold of the linearised internal dynamics at
the rest poses (both equilibria are q = 0: no in-plane gravity). It is solved by the
fourth-order collocation of :mod:`.collocation` (the method of ``solve_bvp`` with a
banded LU) with the Jacobian of F in closed form, through a cascade of tolerances.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from threadpoolctl import threadpool_limits

from ..models.parameters import ManipulatorParameters
from ..storage import versions
from .collocation import solve_collocation
from .feedforward import Feedforward
from .planar import N_RIGID, PlanarModel, PoseTerms, first_mode
from .rigid import check_current, rigid_feedforward
from .trajectories import Trajectory, check_point, get_trajectory
from ..exceptions import InversionError, ParameterError

__all__ = ['N_TAU', 'InternalDynamics', 'ZeroDynamics', 'zero_dynamics', 'Tail',
           'stable_tail', 'BVPReport', 'elastic_feedforward']

#: time constants of the slowest internal eigenvalue spent in pre- and post-actuation
N_TAU = 12.0
#: tolerance ratio between the stages of the boundary-value solve, and their number
_CASCADE = 100.0
_N_STAGES = 3
#: residual a stage's mesh aims at, relative to its tolerance
_TARGET = 0.5



@dataclass(frozen=True)
class _Pose:
    """Coordinate-dependent part of the internal dynamics at samples (see
    :meth:`InternalDynamics.pose`)."""

    z: np.ndarray
    terms: PoseTerms
    kd: tuple  # entries of the kinematic Jacobian, see _solve_kd
    P: np.ndarray  # z_k' = P q' + v0
    v0: np.ndarray
    CLqT_W: np.ndarray
    W: np.ndarray
    H: np.ndarray  # effective elastic mass: H q'' = g
    rdd: np.ndarray
    r: np.ndarray


def _solve_kd(kd, rhs):
    """Solve K_d x = rhs, rhs of shape (..., 4, k), for the kinematic Jacobian
    K_d = d(c_E, c_L)/d(s1, s2, alpha1, alpha2) in closed form: E depends on
    (s1, alpha1) only, so K_d is block triangular."""
    pEx, pEy, pJx, pJy, bsa, bca = (a[..., None] for a in kd)
    ex, ey, lx, ly = (rhs[..., i, :] for i in range(4))
    x2 = ey / pEy
    x0 = pEx * x2 - ex
    x3 = (pJy * x2 - ly) / bca
    x1 = -x0 + pJx * x2 + bsa * x3 - lx
    return np.stack([x0, x1, x2, x3], -2)


def _solve_kd_last(kd, ex, ey, lx, ly):
    """:func:`_solve_kd` with the samples on the last axis: the four right-hand-side
    rows given separately, each (..., m) with kd entries (m,); returns (4, ..., m)."""
    pEx, pEy, pJx, pJy, bsa, bca = kd
    x2 = ey / pEy
    x0 = pEx * x2 - ex
    x3 = (pJy * x2 - ly) / bca
    x1 = -x0 + pJx * x2 + bsa * x3 - lx
    return np.stack([x0, x1, x2, x3])


@dataclass
class InternalDynamics:
    """Internal dynamics of the servo-constrained manipulator along a trajectory."""

    model: PlanarModel
    trajectory: Trajectory

    def kinematics(self, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        """(s1, s2, alpha1, alpha2) from the servo and loop constraints, (..., 4)."""
        pm, p = self.model, self.model.params
        e = pm.xE + q @ pm.PhiE.T
        R = np.linalg.norm(e, axis=-1)
        beta = np.arctan2(e[..., 1], e[..., 0])
        ratio = r[..., 1] / R
        if np.any(np.abs(ratio) >= 1.0):
            raise InversionError("E unreachable for the deformed link (|y| >= length)")
        phi = np.pi - np.arcsin(ratio)  # angle of P1->E in the left half plane
        theta = phi - beta
        P1x = r[..., 0] - R * np.cos(phi)
        c, s = np.cos(theta), np.sin(theta)
        uJ = pm.xJ + q @ pm.PhiJ.T
        Jx = P1x + c * uJ[..., 0] - s * uJ[..., 1]
        Jy = s * uJ[..., 0] + c * uJ[..., 1]
        b = p.short_link.length
        w2 = b * b - Jy * Jy
        if np.any(w2 <= 0):
            raise InversionError("short link cannot reach J (beyond the toggle)")
        w = np.sqrt(w2)
        s1 = p.rails.center1 - P1x
        s2 = Jx - w - p.rails.center2
        alpha2 = np.arctan2(Jy, w)
        theta = np.arctan2(np.sin(theta), np.cos(theta))
        return np.stack([s1, s2, theta, alpha2], -1)

    def pose(self, t: np.ndarray, q: np.ndarray) -> _Pose:
        """Coordinate-dependent terms at times ``t`` (m,) and elastic coordinates
        ``q`` (m, n): the kinematic coordinates, the velocity map z_k' = P q' + v0 and
        the effective elastic mass matrix H."""
        pm = self.model
        k = N_RIGID
        r, rd, rdd, _ = self.trajectory.evaluate(t)
        z = np.concatenate([self.kinematics(q, r), q], -1)
        pt = pm.pose_terms(z)
        CL = pm.loop_jacobian(pt)
        b = pm.params.short_link.length
        # K_d columns: E moves with s1 and alpha1 only, perp(A u) per unit alpha1
        kd = (-pt.AuE[..., 1], pt.AuE[..., 0], -pt.AuJ[..., 1], pt.AuJ[..., 0],
              b * pt.sa, b * pt.ca)
        P = -_solve_kd(kd, np.concatenate([pt.APhiE, pt.APhiJ], -2))
        v0 = _solve_kd(kd, np.concatenate([rd, np.zeros_like(rd)], -1)[..., None])[..., 0]
        # lambda = W (M[2:4] z'' - f[2:4]), W = (C_L[:, 2:4]^T)^-1 in closed form
        a, c_, b_, d = CL[..., 0, 2], CL[..., 1, 2], CL[..., 0, 3], CL[..., 1, 3]
        det = a * d - b_ * c_
        W = np.stack([np.stack([d, -c_], -1), np.stack([-b_, a], -1)], -2) / det[..., None, None]
        CLqT_W = np.swapaxes(CL[..., :, k:], -1, -2) @ W  # (m, n, 2)
        M = pt.M
        H = (M[..., k:, :k] @ P + M[..., k:, k:]
             - CLqT_W @ (M[..., 2:4, :k] @ P + M[..., 2:4, k:]))
        return _Pose(z, pt, kd, P, v0, CLqT_W, W, H, rdd, r)

    def accelerations(self, ps: _Pose, qd: np.ndarray) -> tuple[np.ndarray, ...]:
        """(z', z'', f) for elastic rates ``qd`` at a pose."""
        pm = self.model
        k = N_RIGID
        zk_d = np.einsum("...ij,...j->...i", ps.P, qd) + ps.v0
        zd = np.concatenate([zk_d, qd], -1)
        gE, gL = pm.convective(ps.terms, zd)
        f = pm.forces(ps.terms, zd)
        rhs = np.concatenate([ps.rdd - gE, -gL], -1)[..., None]
        a0 = _solve_kd(ps.kd, rhs)[..., 0]  # z_k'' = a0 + P q''
        M = ps.terms.M
        g = (f[..., k:] - np.einsum("...ij,...j->...i", M[..., k:, :k], a0)
             + np.einsum("...ij,...j->...i", ps.CLqT_W,
                         np.einsum("...ij,...j->...i", M[..., 2:4, :k], a0) - f[..., 2:4]))
        qdd = np.linalg.solve(ps.H, g[..., None])[..., 0]
        zdd = np.concatenate([a0 + np.einsum("...ij,...j->...i", ps.P, qdd), qdd], -1)
        return zd, zdd, f

    def evaluate(self, t: np.ndarray, q: np.ndarray, qd: np.ndarray) -> dict:
        """All coordinates, rates, accelerations, inputs and multipliers at samples.

        The linear system of (z'', u, lambda) is solved by elimination: the kinematic
        accelerations from the servo and loop constraints (closed form), lambda from the
        alpha1/alpha2 equations (2 x 2), q'' from the elastic equations (n x n) and u
        from the mover equations.

        Parameters
        ----------
        t : ndarray, shape (m,)
        q, qd : ndarray, shape (m, n)
        """
        ps = self.pose(t, q)
        zd, zdd, f = self.accelerations(ps, qd)
        Mz = np.einsum("...ij,...j->...i", ps.terms.M, zdd)
        lam = np.einsum("...ij,...j->...i", ps.W, Mz[..., 2:4] - f[..., 2:4])
        # C_L[:, :2]^T lambda = -(lambda_x, lambda_x): both movers take the x reaction
        u = Mz[..., :2] - f[..., :2] + lam[..., :1]
        return {"z": ps.z, "zd": zd, "zdd": zdd, "u": u, "lam": lam, "r": ps.r}

    def rhs(self, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        """y' = F(t, y) for the collocation solver: y has shape (2n, m).

        The same equations as :meth:`pose` and :meth:`accelerations` (a test holds them
        equal), with the samples on the last axis and only what q'' needs: the
        mass-matrix structure of :meth:`PlanarModel.pose_terms` (the elastic
        coordinates couple with s1 and alpha1 only, the short link with s2 and alpha2
        only), and the link angles' sines and cosines from the constraint geometry
        instead of trigonometric functions. It is the solver's inner loop.
        """
        pm, n = self.model, self.model.n
        t = np.atleast_1d(t)
        q, qd = y[:n], y[n:]
        r, rd, rdd, _ = (a.T for a in self.trajectory.evaluate(t))
        sl = pm.params.short_link
        b, mh = sl.length, sl.mass * sl.length / 2
        # E, J and the first moment in the link frame: rows (x, y) of each, (6, m)
        Phi = np.concatenate([pm.PhiE, pm.PhiJ, pm.S])
        u = np.concatenate([pm.xE, pm.xJ, pm.s0])[:, None] + Phi @ q
        # servo constraint: |P1 E| = R, P1 on the x axis left of E
        R = np.sqrt(u[0] ** 2 + u[1] ** 2)
        sin_phi = r[1] / R
        if np.any(np.abs(sin_phi) >= 1.0):
            raise InversionError("E unreachable for the deformed link (|y| >= length)")
        cos_phi = -np.sqrt(1 - sin_phi**2)
        c = (cos_phi * u[0] + sin_phi * u[1]) / R  # alpha1 = phi - beta
        s = (sin_phi * u[0] - cos_phi * u[1]) / R
        Au = np.stack([c * u[0::2] - s * u[1::2], s * u[0::2] + c * u[1::2]], 1)  # (3, 2, m)
        APhi = np.stack([c[None, None] * Phi[0::2, :, None] - s * Phi[1::2, :, None],
                         s[None, None] * Phi[0::2, :, None] + c * Phi[1::2, :, None]], 1)
        (AuE, AuJ, Asq), (APhiE, APhiJ, AS) = Au, APhi  # (2, m), (2, n, m)
        Jy = AuJ[1]
        w2 = b * b - Jy * Jy
        if np.any(w2 <= 0):
            raise InversionError("short link cannot reach J (beyond the toggle)")
        ca, sa = np.sqrt(w2) / b, Jy / b  # alpha2 = atan2(J_y, w)
        kd = (-AuE[1], AuE[0], -AuJ[1], AuJ[0], b * sa, b * ca)
        P = -_solve_kd_last(kd, *APhiE, *APhiJ)  # (4, n, m)
        zero = np.zeros_like(c)
        v0 = _solve_kd_last(kd, rd[0], rd[1], zero, zero)  # (4, m)
        # W = (C_L[:, 2:4]^T)^-1, C_L[:, 2] = perp(A u_J), C_L[:, 3] = b (sa, -ca)
        det = b * (AuJ[1] * ca - sa * AuJ[0])
        W = np.array([[-b * ca, -AuJ[0]], [-b * sa, -AuJ[1]]]) / det  # (2, 2, m)
        CLqT_W = APhiJ[0][:, None] * W[0][None] + APhiJ[1][:, None] * W[1][None]  # (n, 2, m)
        # the varying mass-matrix entries: M02 = Asq_y, M0q = -AS_x, M22, M2q = g,
        # M13 = -mh sa
        J22 = pm.J0 + pm.J1 @ q + np.einsum("im,im->m", q, pm.J2 @ q)
        g = pm.G0[:, None] + pm.G1 @ q
        M33 = sl.mass * (b / 2) ** 2 + sl.inertia
        # H = M_qk P + M_qq - C_Lq^T W (M_dk P + M_dq) = M_qq + sum_k U_k V_k^T
        U = np.stack([-AS[0], g, -CLqT_W[:, 0], -CLqT_W[:, 1]])  # (4, n, m)
        V = np.stack([P[0], P[2], Asq[1] * P[0] + J22 * P[2] + g, -mh * sa * P[1] + M33 * P[3]])
        H = pm.Mqq + np.einsum("kim,kjm->mij", U, V)
        # velocities, convective terms and forces
        zd = np.einsum("lim,im->lm", P, qd) + v0
        th_d, a2_d = zd[2], zd[3]
        uE, uJ = (np.einsum("lim,im->lm", A, qd) for A in (APhiE, APhiJ))
        gE = -th_d**2 * AuE + 2 * th_d * np.stack([-uE[1], uE[0]])
        gL = -th_d**2 * AuJ + 2 * th_d * np.stack([-uJ[1], uJ[0]]) + \
            b * a2_d**2 * np.stack([ca, sa])
        dJ = 0.5 * pm.J1[:, None] + pm.J2 @ q
        f2 = -2 * th_d * np.einsum("im,im->m", dJ, qd)
        fq = th_d**2 * dJ - 2 * th_d * (pm.G1 @ qd) - pm.Kqq @ q - pm.Dqq @ qd
        a0 = _solve_kd_last(kd, rdd[0] - gE[0], rdd[1] - gE[1], -gL[0], -gL[1])
        rhs_q = (fq + AS[0] * a0[0] - g * a0[2]
                 + CLqT_W[:, 0] * (Asq[1] * a0[0] + J22 * a0[2] - f2)
                 + CLqT_W[:, 1] * (-mh * sa * a0[1] + M33 * a0[3]))
        qdd = np.linalg.solve(H, rhs_q.T[..., None])[..., 0].T
        return np.concatenate([qd, qdd], 0)

    def jacobian(self, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        """dF/dy (2n, 2n, m), exact (see :meth:`node_jacobian`)."""
        return np.moveaxis(self.node_jacobian(t, y), 0, -1)

    def node_jacobian(self, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        """dF/dy with the samples first, (m, 2n, 2n), in closed form.

        Rate columns: H, P and M do not depend on q', gamma and f are quadratic in z'.
        Coordinate columns: q moves and the kinematic coordinates follow the constraints,
        dz/dq = T = [P; I] (the same map as for the rates), so every term is
        differentiated along the directions T e_j. With the accelerations, lambda and
        the velocities held, the q rows of the equations of motion projected as in
        :meth:`accelerations` give H dq''/dq_j = -(rho_q - C_Lq^T W rho_d), rho the
        derivative of M z'' - f - C_L^T lambda, in which the kinematic velocities and
        accelerations change as the constraints' Jacobian C does: C dz' = -(dC) z' and
        C dz'' = -(dC) z'' - d gamma.
        """
        pm = self.model
        n, k = pm.n, N_RIGID
        t = np.atleast_1d(t)
        m = t.size
        ps = self.pose(t, y[:n].T)
        zd, zdd, f = self.accelerations(ps, y[n:].T)
        pt, M = ps.terms, ps.terms.M
        J = np.zeros((m, 2 * n, 2 * n))
        J[:, :n, n:] = np.eye(n)
        # rates: z' = T q' + v0
        T = np.concatenate([ps.P, np.broadcast_to(np.eye(n), (m, n, n))], -2)
        dgE, dgL, df = pm.rate_derivatives(pt, zd)
        da0 = -_solve_kd(ps.kd, np.concatenate([dgE @ T, dgL @ T], -2))
        dfT = df @ T
        dg = dfT[:, k:] - M[:, k:, :k] @ da0 + ps.CLqT_W @ (M[:, 2:4, :k] @ da0
                                                             - dfT[:, 2:4])
        J[:, n:, n:] = np.linalg.solve(ps.H, dg)
        # coordinates; per direction j: d alpha1 = a1[:, j], d alpha2 = a2[:, j], dq = e_j
        sl = pm.params.short_link
        b, mh = sl.length, sl.mass * sl.length / 2
        a1, a2 = ps.P[:, 2], ps.P[:, 3]
        qd, qdd = zd[:, k:], zdd[:, k:]
        th_d, th_dd, s1_dd = zd[:, 2, None], zdd[:, 2, None], zdd[:, 0, None]
        ca, sa = pt.ca[:, None], pt.sa[:, None]

        def perp(v):  # rotation by +90 deg of (m, 2, ...) along axis 1
            return np.stack([-v[:, 1], v[:, 0]], 1)

        def along(v):  # derivative of A(alpha1) v along the directions, v (m, 2)
            return perp(v)[:, :, None] * a1[:, None, :]
        dAuE = along(pt.AuE) + pt.APhiE
        dAuJ = along(pt.AuJ) + pt.APhiJ
        dAsq = along(pt.Asq) + pt.AS
        ab = b * np.stack([pt.ca, pt.sa], 1)[:, :, None] * a2[:, None, :]

        def dC(v):  # (dC) v for a rate-like vector v (m, nz): (m, 4, n)
            th, vq = v[:, 2, None, None], v[:, k:]
            return np.concatenate([
                perp(dAuE) * th + along(np.einsum("mij,mj->mi", pt.APhiE, vq)),
                perp(dAuJ) * th + along(np.einsum("mij,mj->mi", pt.APhiJ, vq))
                + ab * v[:, 3, None, None]], 1)
        dzd = -_solve_kd(ps.kd, dC(zd))  # kinematic velocities (m, 4, n)
        uE, uJ = (np.einsum("mij,mj->mi", A, qd) for A in (pt.APhiE, pt.APhiJ))
        dgam = np.concatenate([
            -th_d[:, None] ** 2 * dAuE - 2 * th_d[:, None] * uE[:, :, None] * a1[:, None],
            -th_d[:, None] ** 2 * dAuJ - 2 * th_d[:, None] * uJ[:, :, None] * a1[:, None]
            + b * zd[:, 3, None, None] ** 2 * np.stack([-pt.sa, pt.ca], 1)[:, :, None]
            * a2[:, None, :]], 1)
        dgam += np.concatenate([dgE[:, :, :k], dgL[:, :, :k]], 1) @ dzd
        dzdd = -_solve_kd(ps.kd, dC(zdd) + dgam)
        lam = np.einsum("mij,mj->mi", ps.W, np.einsum("mij,mj->mi", M[:, 2:4], zdd)
                        - f[:, 2:4])
        # rho = dM z'' + M dz'' - df - dC_L^T lambda, (m, nz, n)
        rho = M[:, :, :k] @ dzdd - df[:, :, :k] @ dzd
        ASy_qdd = np.einsum("mi,mi->m", pt.AS[:, 1], qdd)[:, None]
        ASx_qd = np.einsum("mi,mi->m", pt.AS[:, 0], qd)[:, None]
        rho[:, 0] += (dAsq[:, 1] * th_dd + ASy_qdd * a1
                      + th_d**2 * dAsq[:, 0] + 2 * th_d * ASx_qd * a1)
        rho[:, 1] += -mh * ca * a2 * zdd[:, 3, None] + mh * zd[:, 3, None] ** 2 * sa * a2
        rho[:, 2] += (dAsq[:, 1] * s1_dd + 2 * pt.dJ * th_dd + qdd @ pm.G1
                      + 2 * th_d * (qd @ pm.J2)
                      - (-dAuJ[:, 1] * lam[:, 0, None] + dAuJ[:, 0] * lam[:, 1, None]))
        rho[:, 3] += (-mh * ca * a2 * zdd[:, 1, None]
                      - b * (pt.ca * lam[:, 0] + pt.sa * lam[:, 1])[:, None] * a2)
        lam_perp = (-pt.APhiJ[:, 1] * lam[:, 0, None] + pt.APhiJ[:, 0] * lam[:, 1, None])
        rho[:, k:] += (pt.AS[:, 1, :, None] * a1[:, None, :] * s1_dd[:, :, None]
                       + pm.G1 * th_dd[:, :, None]
                       - th_d[:, :, None] ** 2 * pm.J2 + pm.Kqq
                       - lam_perp[:, :, None] * a1[:, None, :])
        J[:, n:, :n] = -np.linalg.solve(ps.H, rho[:, k:] - ps.CLqT_W @ rho[:, 2:4])
        return J

    def linearise(self, t: float | np.ndarray, eps: float = 1e-7) -> np.ndarray:
        """Jacobian dF/dy at y = 0 (undeformed link) and time(s) ``t`` by central
        differences; shape (2n, 2n) for a scalar ``t``, else (len(t), 2n, 2n)."""
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        n2 = 2 * self.model.n
        E = np.hstack([eps * np.eye(n2), -eps * np.eye(n2)])  # (n2, 2 n2)
        F = self.rhs(np.repeat(tt, 2 * n2), np.tile(E, tt.size))
        F = F.reshape(n2, tt.size, 2 * n2)
        J = np.moveaxis((F[:, :, :n2] - F[:, :, n2:]) / (2 * eps), 1, 0)
        return J[0] if np.ndim(t) == 0 else J


@dataclass(frozen=True)
class ZeroDynamics:
    """Eigenvalues of the linearised internal dynamics at a rest pose.

    Attributes
    ----------
    eigenvalues : ndarray
        [1/s], sorted by real part.
    A : ndarray
        Linearised internal dynamics.
    """

    eigenvalues: np.ndarray
    A: np.ndarray

    @classmethod
    def from_matrix(cls, A: np.ndarray) -> "ZeroDynamics":
        ev = np.linalg.eigvals(A)
        return cls(ev[np.argsort(ev.real)], A)

    @property
    def unstable(self) -> np.ndarray:
        return self.eigenvalues[self.eigenvalues.real > 0]

    @property
    def stable(self) -> np.ndarray:
        return self.eigenvalues[self.eigenvalues.real < 0]

    def check_hyperbolic(self, tol: float = 1e-3) -> None:
        """Raise :class:`InversionError` for eigenvalues with |Re| < ``tol`` [1/s]."""
        bad = self.eigenvalues[np.abs(self.eigenvalues.real) < tol]
        if bad.size:
            raise InversionError(
                "internal dynamics not hyperbolic: eigenvalues "
                f"{', '.join(f'{e:.4g}' for e in bad)} 1/s on "
                f"the imaginary axis (|Re| < {tol} 1/s); stable inversion is ill-posed - "
                "an undamped model needs structural damping > 0")


def zero_dynamics(params: ManipulatorParameters, point, model: PlanarModel | None = None
                  ) -> ZeroDynamics:
    """Linearised internal dynamics at rest with E held at ``point`` = (x, y) [m].

    Parameters
    ----------
    params : ManipulatorParameters
        The model.
    point : (float, float)
        End-effector position [m]; must lie in the workspace.
    model : PlanarModel, optional
        Inversion model; default the one built for ``params``.
    """
    from .trajectories import line

    pm = PlanarModel.from_params(params) if model is None else model
    xy = np.asarray(point, dtype=float)
    if xy.shape != (2,) or not np.isfinite(xy).all():
        raise ParameterError(f"point = {point!r} must be E's position (x, y): two finite "
                             "numbers [m]")
    check_point(params, xy)
    hold = line(point, point, T=1.0, name="hold")
    return ZeroDynamics.from_matrix(InternalDynamics(pm, hold).linearise(0.0))


def _manifold_rows(A: np.ndarray, keep: str) -> np.ndarray:
    """Rows R with R y = 0 <=> y in the ``keep`` ('unstable' or 'stable') invariant
    subspace of A (real Schur form, ordered)."""
    sort = "rhp" if keep == "unstable" else "lhp"
    _, Z, k = sla.schur(A, output="real", sort=sort)
    return Z[:, k:].T


@dataclass(frozen=True)
class Tail:
    """Post-actuation beyond the boundary-value problem (see :func:`stable_tail`)."""

    y: np.ndarray
    iterations: int
    correction: float
    error: float
    lam_u: np.ndarray
    V_u: np.ndarray
    c_u: np.ndarray

    @property
    def jump(self) -> float:
        """Largest entry of the unstable part at the start [state units]."""
        return float(np.abs(self.junction(np.zeros(1))).max(initial=0.0))

    def junction(self, dt: np.ndarray) -> np.ndarray:
        """Unstable part of the tail continued to times ``dt`` <= 0 before its start,
        (2n, len(dt)): the first-order correction of a solution that ended with no
        unstable part (the linear stable-manifold condition)."""
        return np.real(self.V_u @ (np.exp(np.outer(self.lam_u, dt)) * self.c_u[:, None]))


def _phi_moments(x: np.ndarray) -> np.ndarray:
    """mu_k(x) = int_0^1 exp(x (1 - sigma)) sigma^k dsigma for k = 0, 1, 2, shape (3,)
    + x.shape; series k! sum_m x^m / (m + k + 1)! for |x| < 1 (no cancellation)."""
    x = np.asarray(x, dtype=complex)
    em1 = np.expm1(x)
    xs = np.where(np.abs(x) < 1, 1.0, x)
    closed = np.stack([em1 / xs, (em1 - xs) / xs**2, (2 * em1 - 2 * xs - xs**2) / xs**3])
    m = np.arange(20)[:, None]
    fact = np.cumprod(np.r_[1.0, np.arange(1.0, 24.0)])  # 0! ... 23!
    series = np.stack([k_f * (x[None] ** m / fact[m + k + 1]).sum(0)
                       for k, k_f in ((0, 1.0), (1, 1.0), (2, 2.0))])
    return np.where(np.abs(x) < 1, series, closed)


def _exp_integrate(lam: np.ndarray, h: float, c0: np.ndarray, n: np.ndarray
                   ) -> np.ndarray:
    """Solve c' = lam c + n(t) on a uniform grid of step ``h``, c(t0) = c0, each row
    a mode, with n quadratic through three neighbouring samples and integrated
    exactly (third order; Re(lam) <= 0 is the stable direction)."""
    mu0, mu1, mu2 = (mk[:, None] for mk in _phi_moments(lam * h))
    E = np.exp(lam * h)
    # step j -> j + 1 with the stencil (j - 1, j, j + 1); the first step (0, 1, 2)
    w = np.empty((n.shape[0], n.shape[1] - 1), dtype=complex)
    d1 = 0.5 * (n[:, 2:] - n[:, :-2])
    d2 = n[:, 2:] - 2 * n[:, 1:-1] + n[:, :-2]
    w[:, 1:] = mu0 * n[:, 1:-1] + mu1 * d1 + 0.5 * mu2 * d2
    w[:, 0] = (mu0[:, 0] * n[:, 0] + mu1[:, 0] * (n[:, 1] - n[:, 0])
               + 0.5 * (mu2 - mu1)[:, 0] * d2[:, 0])
    w *= h
    from scipy.signal import lfilter  # here: importing scipy.signal takes 0.8 s

    c = np.empty_like(w, shape=n.shape)
    for i in range(lam.size):
        c[i] = lfilter([1.0], [1.0, -E[i]], np.r_[c0[i], w[i]])
    return c


def stable_tail(dyn: InternalDynamics, A: np.ndarray, t: np.ndarray, y0: np.ndarray,
                tol: float, max_iter: int = 30) -> Tail:
    """Bounded solution of the autonomous internal dynamics after the motion.

    Once E rests, y' = A y + N(y) with A the linearisation at the end pose and N the
    (small, quadratic) remainder. In the eigenbasis of A the stable modes start from the
    stable part of ``y0`` and run forward, the unstable ones run backward from rest at
    ``t[-1]`` (the bounded solution); N is integrated exactly as a piecewise quadratic
    (exponential integrator) and iterated to a fixed point (Lyapunov-Perron). The grid
    is halved until the solution on ``t`` changes by less than ``tol``.

    Parameters
    ----------
    t : ndarray
        Uniform output grid [s], ``t[0]`` the end of the boundary-value problem.
    y0 : ndarray, shape (2n,)
        State at ``t[0]``.

    Returns
    -------
    Tail
        ``y`` (2n, len(t)); ``correction`` the largest change against the linear
        solution; ``error`` the last grid-halving change; the unstable part at
        ``t[0]`` (which a linear stable-manifold condition neglects) as modes.
    """
    lam, V = np.linalg.eig(A)
    Vi = np.linalg.inv(V)
    stable = lam.real < 0
    c0 = np.where(stable, Vi @ y0, 0.0)
    sl = np.where(stable, lam, -lam)  # unstable modes run backward in time

    def linear(tt):
        return np.real(V[:, stable] @ (np.exp(np.outer(lam[stable], tt - tt[0]))
                                       * c0[stable, None]))

    def solve(tt, y):
        it, delta = 0, np.inf
        while delta > 1e-3 * tol:
            if it == max_iter:
                raise InversionError(
                    f"the nonlinear remainder did not converge in {max_iter} "
                    f"iterations (change {delta:.3g})")
            nl = Vi @ (dyn.rhs(tt, y) - A @ y)
            nl[~stable] = -nl[~stable, ::-1]
            c = _exp_integrate(sl, tt[1] - tt[0], c0, nl)
            c[~stable] = c[~stable, ::-1]
            y_new = np.real(V @ c)
            delta = np.abs(y_new - y).max()
            y, it = y_new, it + 1
        return y, it, c

    previous, k = None, 1
    while True:
        tt = np.linspace(t[0], t[-1], k * (t.size - 1) + 1)
        y = linear(tt)
        if previous is not None:
            # start from the coarser grid's nonlinear correction (smooth on the grid
            # scale), which leaves only the grid error to iterate away
            y += np.stack([np.interp(tt, t, row) for row in previous - linear(t)])
        y, it, c = solve(tt, y)
        y = y[:, ::k]
        if previous is not None:
            error = float(np.abs(y - previous).max())
            if error <= tol:
                break
            if k >= 64:
                raise InversionError(f"grid error {error:.3g} above tol {tol:g} at "
                                     f"{k} substeps per output step")
        previous, k = y, 2 * k
    return Tail(y, it, float(np.abs(y - linear(t)).max()), error, lam[~stable],
                V[:, ~stable], c[~stable, 0])


def _solve_cascade(dyn: InternalDynamics, Ra: np.ndarray, Rb: np.ndarray,
                   mesh: np.ndarray, n2: int, tol: float, max_nodes: int):
    """:func:`.collocation.solve_collocation` to ``tol`` through a cascade of looser
    tolerances, returning the solution and the total number of iterations.

    Started from a coarse mesh, the collocation solver spends most of its time in
    iterations that add a handful of nodes to an almost final mesh. Each stage here
    shows where nodes are needed; its intervals are split by the factor their residual
    predicts for the next tolerance (the rms collocation residual scales with h^3), and
    the next stage starts there from the previous solution.
    """
    def run(x, y, tol_, guess=None):
        return solve_collocation(dyn.rhs, dyn.node_jacobian, Ra, Rb, x, y, tol=tol_,
                                 bc_tol=tol, max_nodes=max_nodes, jac_guess=guess)

    stages = tol * _CASCADE ** np.arange(_N_STAGES - 1, -1, -1)
    sol, iterations = run(mesh, np.zeros((n2, mesh.size)), stages[0]), 0
    for tol_ in stages[1:]:
        iterations += int(sol.niter)
        if not sol.success:
            return sol, iterations
        # neighbours' residuals too: a residual that happens to cross zero inside an
        # interval says nothing about the next solution there
        r = sol.rms_residuals
        r = np.maximum(r, np.maximum(np.r_[r[1:], 0.0], np.r_[0.0, r[:-1]]))
        split = np.ceil((r / (_TARGET * tol_)) ** (1 / 3))
        split = np.maximum(1, split).astype(int)
        x = np.concatenate([a + (b - a) * np.arange(k) / k for a, b, k in
                            zip(sol.x[:-1], sol.x[1:], split)] + [sol.x[-1:]])
        # the Jacobian at the previous stage's solution, on its (coarser) mesh,
        # interpolated for the first Newton matrix
        sol = run(x, sol.sol(x), tol_, (sol.x, dyn.node_jacobian(sol.x, sol.y)))
    return sol, iterations + int(sol.niter)


@dataclass(frozen=True)
class BVPReport:
    """Diagnostics of the boundary-value solve and of the post-actuation tail.

    ``t_bvp`` is how far past the motion the BVP reaches [s]; from there to ``t_post``
    the tail of :func:`stable_tail` continues it: ``tail_iterations`` of the remainder,
    ``tail_correction`` its largest change against the linear tail, ``tail_jump`` the
    unstable part at the junction that the BVP's linear end condition neglected (carried
    back into the BVP solution), ``tail_error`` the grid-halving change (<= tol).
    """

    success: bool
    message: str
    nodes: int
    iterations: int
    max_residual: float
    bc_residual: float
    t_pre: float
    t_post: float
    t_bvp: float
    wall_time: float
    tail_iterations: int = 0
    tail_correction: float = 0.0
    tail_jump: float = 0.0
    tail_error: float = 0.0

    def as_dict(self) -> dict:
        """The report as a plain (JSON-ready) dict."""
        return dict(self.__dict__)


# one BLAS thread: with two the elastic feedforward's currents move by 2e-16, which
# the rails' stick-slip grows to 0.2 mm of E in a loaded EE run, so a cached
# feedforward would depend on the process that computed it (see build_model)
@threadpool_limits.wrap(limits=1)
def elastic_feedforward(params: ManipulatorParameters, trajectory: Trajectory | str,
                        dt: float = 1e-3, t_pre: float | None = None,
                        t_post: float | None = None, tol: float = 1e-8,
                        max_nodes: int = 200_000, model: PlanarModel | None = None,
                        friction: bool = False, mesh_step: float = 4e-3,
                        t_bvp: float | None = None) -> Feedforward:
    """Elastic feedforward of a trajectory by stable inversion.

    The boundary-value problem covers [t0 - T_pre, t1 + T_bvp]: the motion, the growth
    of the unstable part before it and its decay after it (T_bvp = ``N_TAU`` time
    constants of the slowest unstable eigenvalue at the end). The slowly decaying
    stable oscillation of the rest of the post-actuation, where E rests and the
    internal dynamics are autonomous and nearly linear, is continued by
    :func:`stable_tail` instead of being resolved by collocation.

    Parameters
    ----------
    params : ManipulatorParameters
    trajectory : Trajectory or str
    dt : float
        Output grid spacing [s].
    t_pre, t_post : float, optional
        Pre- and post-actuation intervals [s]. Default: ``N_TAU`` time constants of the
        slowest unstable eigenvalue at the start and of the slowest stable eigenvalue at
        the end of the linearised internal dynamics.
    tol : float
        Tolerance of the collocation (:func:`.collocation.solve_collocation`, the
        method and tolerance of ``scipy.integrate.solve_bvp``): bound on the rms
        relative collocation residual of every mesh interval and on the boundary
        residual; the tail is converged to the same bound on the state.
    max_nodes : int
        Mesh size limit of the solver.
    mesh_step : float
        Initial collocation mesh spacing [s]; the solver refines where needed. It only
        has to resolve the time law for the loosest stage of the cascade (tol * 1e4):
        at 2 ms 90 % of the intervals of the 2 s trajectories were 100x below it.
    t_bvp : float, optional
        How far past the motion the BVP reaches [s] (at most ``t_post``, which turns
        the tail off). Default: ``N_TAU`` time constants of the slowest unstable
        eigenvalue at the end.
    model : PlanarModel, optional
        Inversion model; default the model :func:`build_model` builds for ``params``.
    friction : bool
        Add the rail friction of the plant to the forces.

    Raises
    ------
    TrajectoryError
        Workspace violation or a current beyond the limit.
    InversionError
        Non-hyperbolic internal dynamics (e.g. no damping) or a BVP that did not
        converge; the message carries the solver diagnostics.
    """
    traj = get_trajectory(trajectory)
    # workspace and a first current check on the rigid inverse (cheap, and a hopeless
    # trajectory would otherwise only show as a diverging BVP)
    rigid_feedforward(params, traj, dt)
    pm = PlanarModel.from_params(params) if model is None else model
    dyn = InternalDynamics(pm, traj)
    t0, t1 = traj.window
    zd_a, zd_b = (ZeroDynamics.from_matrix(dyn.linearise(tt)) for tt in (0.0, traj.t_end))
    for zdyn in (zd_a, zd_b):
        zdyn.check_hyperbolic()
    if t_pre is None:
        t_pre = N_TAU / np.min(zd_a.unstable.real)
    if t_post is None:
        t_post = N_TAU / np.min(-zd_b.stable.real)
    if t_bvp is None:
        t_bvp = N_TAU / np.min(zd_b.unstable.real)
    for name, value in (("t_pre", t_pre), ("t_post", t_post), ("t_bvp", t_bvp)):
        if not value > 0:
            raise ParameterError(f"{name} = {value!r} s must be > 0")
    t_bvp = min(t_post, t_bvp)
    # output grid: the whole trajectory and the pre/post-actuation, rests as rests; the
    # BVP ends on a grid point where the tail takes over
    t_lo = min(0.0, t0 - t_pre)
    t_hi = max(traj.t_end, t1 + t_post)
    t = t_lo + dt * np.arange(int(np.ceil((t_hi - t_lo) / dt - 1e-9)) + 1)
    ta = t0 - t_pre
    tc = t[np.searchsorted(t, t1 + t_bvp - 1e-12 * dt)]
    k_end = np.searchsorted(t, t1 + t_post - 1e-12 * dt)
    tb = t[k_end]
    Ra = _manifold_rows(zd_a.A, "unstable")
    Rb = _manifold_rows(zd_b.A, "stable")
    n2 = 2 * pm.n

    def bc(ya, yb):
        return np.concatenate([Ra @ ya, Rb @ yb])

    # the time law is only C3 at t0 and t1: nodes there keep the kinks out of the
    # collocation intervals
    mesh = np.unique(np.concatenate([
        np.linspace(a, b, int(np.ceil((b - a) / mesh_step)) + 1)
        for a, b in ((ta, t0), (t0, t1), (t1, tc))]))
    clock = time.perf_counter()
    try:
        sol, iterations = _solve_cascade(dyn, Ra, Rb, mesh, n2, tol, max_nodes)
    except InversionError as err:
        raise InversionError(f"stable inversion of {traj.name!r} diverged: a Newton "
                             f"iterate left the workspace ({err}); initial mesh "
                             f"{mesh.size} nodes on [{ta:.4g}, {tc:.4g}] s") from None
    summary = dict(success=bool(sol.success), message=str(sol.message),
                   nodes=int(sol.x.size), iterations=iterations,
                   max_residual=float(np.max(sol.rms_residuals)),
                   bc_residual=float(np.abs(bc(sol.y[:, 0], sol.y[:, -1])).max()),
                   t_pre=float(t_pre), t_post=float(tb - t1), t_bvp=float(tc - t1))
    if not sol.success or not np.all(np.isfinite(sol.y)):
        raise InversionError(f"stable inversion of {traj.name!r} did not converge: "
                             f"{summary['message']} ({summary['nodes']} nodes, "
                             f"{summary['iterations']} iterations, max residual "
                             f"{summary['max_residual']:.3g} > tol {tol:g}, bc residual "
                             f"{summary['bc_residual']:.3g})")
    y = np.zeros((t.size, n2))
    inside = (t >= ta) & (t <= tc)
    y[inside] = sol.sol(t[inside]).T
    k_c = np.searchsorted(t, tc)
    if k_end > k_c:
        try:
            tail = stable_tail(dyn, zd_b.A, t[k_c:k_end + 1], sol.y[:, -1], tol)
        except InversionError as err:
            raise InversionError(f"post-actuation of {traj.name!r} from t1 + "
                                 f"{tc - t1:.4g} s failed ({err}): the BVP ends too far "
                                 "from rest - raise t_bvp") from None
        y[k_c:k_end + 1] = tail.y.T
        # the BVP ended on the linear stable manifold; the tail's unstable part at tc is
        # the nonlinear manifold's offset, carried back along the unstable modes (E
        # rests from t1, and before t1 the modes have decayed by exp(-N_TAU))
        before = inside & (t < tc)
        y[before] += tail.junction(t[before] - tc).T
        summary.update(tail_iterations=tail.iterations, tail_correction=tail.correction,
                       tail_jump=tail.jump, tail_error=tail.error)
    report = BVPReport(wall_time=time.perf_counter() - clock, **summary)
    out = dyn.evaluate(t, y[:, :pm.n], y[:, pm.n:])
    F = out["u"]
    s, v, a = (out[k][:, :2] for k in ("z", "zd", "zdd"))
    if friction:
        from ..models.friction import stribeck

        F = F + stribeck(params.friction, v)
    i = F / params.drive.force_constant
    check_current(params, i, t, f"elastic feedforward of {traj.name!r}")
    q, qd = y[:, :pm.n], y[:, pm.n:]
    # first-mode coordinate of the curvature controller's design model, at each pose
    s_sum = s[:, 0] + s[:, 1]
    grid = np.linspace(s_sum.min() - 1e-6, s_sum.max() + 1e-6, 21)
    proj = first_mode(pm, grid).projection
    q_m = np.einsum("ij,ij->i", np.column_stack(
        [np.interp(s_sum, grid, proj[:, k]) for k in range(pm.n)]), q)
    return Feedforward(
        t=t, s=s, v=v, a=a, F=F, i=i, alpha=out["z"][:, 2:4], E=out["r"], model="elastic",
        trajectory=traj.name, q_e=q, q_e_t=qd, lam=out["lam"], kappa=pm.curvature(q),
        kappa_t=pm.curvature(qd), q_m=q_m,
        meta={"dt": dt, "friction": friction, "window": [t0, t1],
              "interval": [float(ta), float(tb)],
              "bvp": report.as_dict(),
              "zero_dynamics_start": [complex(x).__repr__() for x in zd_a.eigenvalues],
              "params": params.to_dict(), "versions": versions()})
