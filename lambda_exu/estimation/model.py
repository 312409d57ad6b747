"""The reduced flexible model of the inversion in independent coordinates.

:class:`~lambda_exu.inversion.planar.PlanarModel` writes the equations in the dependent
coordinates z = [s1, s2, alpha1, alpha2, q_e] with the loop closure at J. The estimator
works on the independent coordinates y = [s1, s2, q_e] (coordinate partitioning): for
given y the link angles follow from the loop constraint by Newton's method, the
velocities from z' = T(z) y' with T the null-space basis

    T = [I; -C_alpha^-1 C_y]   (C_alpha, C_y: the constraint Jacobian's columns),

and the accelerations from the projected equations

    (T^T M T) y'' = T^T (f + B (u + d) - M w),   C_alpha w_alpha = -gamma_L,

so the constraint forces drop out. An extra point mass m (the load, unknown to the
design model) at a fixed position of the long link adds m C_L^T C_L to M and
-m C_L^T gamma_Lp to f (C_L, gamma_Lp: Jacobian and convective acceleration of that
point). Every function runs over a leading batch axis (sigma points, finite-difference
perturbations, time samples).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..exceptions import ParameterError
from .._jit import COMPILED, kernel
from ..inversion.planar import N_RIGID, PlanarModel
from ..models.assembly import section_rotation_row
from ..models.parameters import ManipulatorParameters
from ..models.reduction import reduce_link

__all__ = ["ConstrainedDynamics", "StateLayout", "linearisation_batch"]

#: Newton iterations on the loop constraint from a nearby guess (quadratic
#: convergence: from a micrometre guess two reach round-off)
NEWTON_STEPS = 3


@dataclass(frozen=True)
class StateLayout:
    """Indices of the estimator's state vector x = [y, y', b, b', m, d1, d2(, ba)].

    y = [s1, s2, q_e (n)] independent coordinates [m, -], b the gauge offset [1/m] and
    its drift rate b' [1/(m s)], m the unknown load mass [kg], d the unmodelled mover
    forces (friction residual) [N]; with ``accelerometer`` the two axes' bias of an
    accelerometer at E [m/s^2].
    """

    n: int
    accelerometer: bool = False

    @property
    def ny(self) -> int:
        return 2 + self.n

    @property
    def nx(self) -> int:
        return 2 * self.ny + (7 if self.accelerometer else 5)

    @property
    def bias(self) -> int:
        return 2 * self.ny

    @property
    def bias_rate(self) -> int:
        return 2 * self.ny + 1

    @property
    def mass(self) -> int:
        return 2 * self.ny + 2

    @property
    def dist(self) -> slice:
        return slice(2 * self.ny + 3, 2 * self.ny + 5)

    @property
    def acc_bias(self) -> slice:
        """Bias of the accelerometer's two axes [m/s^2] (with ``accelerometer``)."""
        if not self.accelerometer:
            raise AttributeError("the layout has no accelerometer bias")
        return slice(2 * self.ny + 5, 2 * self.ny + 7)


def _perp(v: np.ndarray) -> np.ndarray:
    return np.stack([-v[..., 1], v[..., 0]], -1)


class ConstrainedDynamics:
    """Independent-coordinate dynamics of the planar model (see module docstring).

    Parameters
    ----------
    params : ManipulatorParameters
        Design model (no load in its mass matrix).
    load_position : float, optional
        Distance from P1 of the unknown point mass [m]; default
        ``params.extra_load.position`` (the rig's mounting point).
    """

    def __init__(self, params: ManipulatorParameters, load_position: float | None = None
                 ) -> None:
        self.params = params
        self.pm = pm = PlanarModel.from_params(params)
        self.layout = StateLayout(pm.n)
        red = reduce_link(params)
        x_l = params.extra_load.position if load_position is None else float(load_position)
        if not 0.0 < x_l <= params.long_link.length:
            raise ParameterError(f"load_position = {load_position!r} m; allowed: "
                                 f"(0, {params.long_link.length:g}] m along the long link")
        nodes = red.mesh.section_nodes(x_l)
        self.xL = red.mesh.nodes[nodes, :2].mean(axis=0)
        self.PhiL = np.stack([red.basis[3 * nodes + k].mean(axis=0) for k in range(2)])
        n = pm.n
        self.iy = np.r_[0, 1, N_RIGID:N_RIGID + n]  # z columns of y
        #: elastic rotation of the E section per elastic coordinate (the axes of an
        #: accelerometer fixed there turn by alpha1 + atan(rho_E . q))
        self.rhoE = section_rotation_row(red, "E")
        #: rail centres c1, c2 [m] and short link length b [m] (the loop's constants)
        self.geometry = np.array([params.rails.center1, params.rails.center2,
                                  params.short_link.length])
        sl, hb = params.short_link, params.short_link.length / 2
        #: the model's constants in the order :func:`linearisation_batch` takes them
        self.constants = tuple(np.ascontiguousarray(a, dtype=float) for a in (
            [pm.m_l + params.rails.mover_mass, params.rails.mover_mass + sl.mass,
             sl.mass * hb, sl.mass * hb**2 + sl.inertia, pm.J0, *self.geometry],
            pm.s0, pm.S, pm.J1, pm.J2, pm.G0, pm.G1, pm.Mqq, pm.Kqq, pm.Dqq, pm.xJ,
            pm.PhiJ, pm.xE, pm.PhiE, self.xL, self.PhiL))
        # the rows of :meth:`chord_data`'s G and g that do not depend on the point
        ny = self.layout.ny
        self._chord_G = np.zeros((8, ny))
        self._chord_G[0:2, 2:] = pm.PhiJ
        self._chord_G[2:4, 2:] = pm.PhiE
        self._chord_G[6, 0] = self._chord_G[7, 1] = 1.0
        self._chord_g = np.concatenate([pm.xJ, pm.xE, np.zeros(4)])

    # -- kinematics --------------------------------------------------------------------
    def full_coordinates(self, y: np.ndarray, alpha: np.ndarray,
                         steps: int = NEWTON_STEPS) -> np.ndarray:
        """z (..., nz) from y (..., 2 + n), the angles solved by ``steps`` Newton
        iterations from ``alpha``."""
        pm = self.pm
        z = np.zeros(y.shape[:-1] + (pm.nz,))
        z[..., 0:2] = y[..., 0:2]
        z[..., N_RIGID:] = y[..., 2:]
        z[..., 2:4] = alpha
        for _ in range(steps):
            r, Jac = self.loop_and_jacobian(z)
            z[..., 2:4] -= np.linalg.solve(Jac, r[..., None])[..., 0]
        return z

    def loop_and_jacobian(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Loop closure J_long - J_short (..., 2) [m] and its derivative with respect to
        (alpha1, alpha2) (..., 2, 2) [m]."""
        pm = self.pm
        c1, c2, b = self.geometry
        uJ = pm.xJ + z[..., N_RIGID:] @ pm.PhiJ.T
        c, s = np.cos(z[..., 2]), np.sin(z[..., 2])
        ca, sa = np.cos(z[..., 3]), np.sin(z[..., 3])
        AuJ = np.stack([c * uJ[..., 0] - s * uJ[..., 1], s * uJ[..., 0] + c * uJ[..., 1]],
                       -1)
        r = np.stack([c1 - z[..., 0] + AuJ[..., 0] - c2 - z[..., 1] - b * ca,
                      AuJ[..., 1] - b * sa], -1)
        return r, np.stack([_perp(AuJ), np.stack([b * sa, -b * ca], -1)], -1)

    def _point_terms(self, z, zd, x, Phi):
        """Jacobian (..., 2, nz) and convective acceleration (..., 2) of a long-link
        point with local position x + Phi q."""
        c, s = np.cos(z[..., 2]), np.sin(z[..., 2])
        u = x + z[..., N_RIGID:] @ Phi.T
        Au = np.stack([c * u[..., 0] - s * u[..., 1], s * u[..., 0] + c * u[..., 1]], -1)
        APhi = np.stack([c[..., None] * Phi[0] - s[..., None] * Phi[1],
                         s[..., None] * Phi[0] + c[..., None] * Phi[1]], -2)
        C = np.zeros(z.shape[:-1] + (2, self.pm.nz))
        C[..., 0, 0] = -1.0
        C[..., :, 2] = _perp(Au)
        C[..., :, N_RIGID:] = APhi
        th = zd[..., 2, None]
        gamma = -th * th * Au + 2 * th * _perp(np.einsum("...ij,...j->...i", APhi,
                                                          zd[..., N_RIGID:]))
        return C, gamma

    def tangent(self, C: np.ndarray) -> np.ndarray:
        """Null-space basis T (..., nz, 2 + n) of the loop Jacobian C (..., 2, nz)."""
        pm = self.pm
        T = np.zeros(C.shape[:-2] + (pm.nz, self.layout.ny))
        T[..., 0, 0] = T[..., 1, 1] = 1.0
        T[..., N_RIGID:, 2:] = np.eye(pm.n)
        T[..., 2:4, :] = -np.linalg.solve(C[..., :, 2:4], C[..., :, self.iy])
        return T

    def end_effector_jacobian(self, z: np.ndarray, T: np.ndarray | None = None
                              ) -> np.ndarray:
        """dE/dy (..., 2, 2 + n) along the constraint manifold (T: the null-space
        basis at z, if known)."""
        if T is None:
            T = self.tangent(self.pm.loop_jacobian(self.pm.pose_terms(z)))
        CE, _ = self._point_terms(z, np.zeros_like(z), self.pm.xE, self.pm.PhiE)
        return CE @ T

    def chord_data(self, z: np.ndarray, T: np.ndarray, loop: tuple | None = None
                   ) -> tuple:
        """What :func:`~lambda_exu.estimation.filter.chord_end_effector` needs about a
        known point z (nz,) with null-space basis T (nz, 2 + n): one matrix G (8, 2 + n)
        and offset g giving G y + g = [u_J, u_E, angle guess, s1, s2] for a nearby y
        (the angles' linear prediction alpha + T_alpha (y - y0)), and the inverse of the
        constraint Jacobian's angle columns at z (its first row: the step of alpha1),
        and the loop residual at z [m]; ``loop``: that row and residual, if known."""
        T_alpha = T[2:4, :]
        G = self._chord_G.copy()
        G[4:6] = T_alpha
        g = self._chord_g.copy()
        g[4:6] = z[2:4] - T_alpha @ z[self.iy]
        if loop is None:
            r, C_alpha = self.loop_and_jacobian(z)
            loop = np.linalg.inv(C_alpha)[0].copy(), float(np.abs(r).max())
        return G, g, *loop

    # -- dynamics ----------------------------------------------------------------------
    def accelerations(self, y: np.ndarray, yd: np.ndarray, alpha: np.ndarray,
                      u: np.ndarray, m: np.ndarray, with_input: bool = False,
                      newton_steps: int = NEWTON_STEPS, with_sensor: bool = False):
        """y'' for a batch of states.

        Parameters
        ----------
        y, yd : ndarray, shape (..., 2 + n)
            Independent coordinates and rates.
        alpha : ndarray, shape (..., 2)
            Guess of the link angles [rad] (Newton's start).
        newton_steps : int
            Newton iterations on the loop constraint (fewer from a closer guess).
        with_sensor : bool
            Also return what an accelerometer fixed at E measures (..., 2) [m/s^2]:
            E'' = C_E z'' + gamma_E in the axes of the E section
            (:meth:`sensor_angle`).
        u : ndarray, shape (..., 2)
            Mover forces along s1, s2 [N] (inputs plus disturbances).
        m : ndarray, shape (...,)
            Point mass at the load position [kg].
        with_input : bool
            Also return the input sensitivities (..., 2 + n, 4): d y'' / d u and
            d y'' / d F_L of a force F_L (x, y) [N] at the load point.

        Returns
        -------
        ydd : ndarray
        z : ndarray
            Full coordinates (angles solved).
        extra : ndarray or None
            The input sensitivities when ``with_input``.
        T : ndarray
            Null-space basis (..., nz, 2 + n) of the loop Jacobian.
        sensor : ndarray or None
            The accelerometer's reading when ``with_sensor``.
        """
        pm = self.pm
        z = self.full_coordinates(y, alpha, newton_steps)
        pt = pm.pose_terms(z)
        C = pm.loop_jacobian(pt)
        T = self.tangent(C)
        zd = np.einsum("...ij,...j->...i", T, yd)
        gE, gL = pm.convective(pt, zd)
        f = pm.forces(pt, zd)
        f[..., 0:2] += u
        CL, gLp = self._point_terms(z, zd, self.xL, self.PhiL)
        mm = m[..., None, None]
        M = pt.M + mm * np.swapaxes(CL, -1, -2) @ CL
        f = f - m[..., None] * np.einsum("...ji,...j->...i", CL, gLp)
        w = np.zeros(z.shape)
        w[..., 2:4] = -np.linalg.solve(C[..., :, 2:4], gL[..., None])[..., 0]
        TT = np.swapaxes(T, -1, -2)
        Mr = TT @ M @ T
        rhs = np.einsum("...ij,...j->...i", TT, f - np.einsum("...ij,...j->...i", M, w))
        if with_input:
            rhs = np.concatenate([rhs[..., None], TT[..., :, 0:2],
                                  TT @ np.swapaxes(CL, -1, -2)], -1)
            sol = np.linalg.solve(Mr, rhs)
            ydd, sens = sol[..., 0], sol[..., 1:]
        else:
            ydd, sens = np.linalg.solve(Mr, rhs[..., None])[..., 0], None
        sensor = None
        if with_sensor:
            zdd = np.einsum("...ij,...j->...i", T, ydd) + w
            aE = np.einsum("...ij,...j->...i", pm._point_jacobian(pt.AuE, pt.APhiE),
                           zdd) + gE
            phi = self.sensor_angle(z)
            c, s = np.cos(phi), np.sin(phi)
            sensor = np.stack([c * aE[..., 0] + s * aE[..., 1],
                               -s * aE[..., 0] + c * aE[..., 1]], -1)
        return ydd, z, sens, T, sensor

    def sensor_angle(self, z: np.ndarray) -> np.ndarray:
        """Angle of the E section's link axis (the axes of an accelerometer fixed at
        E) against the inertial x axis (...,) [rad]: alpha1 + atan(rho_E . q), as
        :meth:`~lambda_exu.models.assembly.Model.end_effector_angle` of the plant."""
        return z[..., 2] + np.arctan(z[..., N_RIGID:] @ self.rhoE)

    def end_effector(self, z: np.ndarray, zd: np.ndarray | None = None):
        """E (..., 2) [m] and, with ``zd``, E' (..., 2) [m/s]."""
        E = self.pm.end_effector(z)
        if zd is None:
            return E
        CE, _ = self._point_terms(z, zd, self.pm.xE, self.pm.PhiE)
        return E, np.einsum("...ij,...j->...i", CE, zd)

    def linearisation_terms(self, y: np.ndarray, yd: np.ndarray, alpha: np.ndarray,
                            u: np.ndarray, m: np.ndarray, newton_steps: int = NEWTON_STEPS,
                            with_sensor: bool = False) -> tuple:
        """What a linearisation over a batch of perturbed states (..., first: the base
        state) needs: y'' (b, 2 + n), the base state's input sensitivities
        (2 + n, 4) (:meth:`accelerations`), z (b, nz), the base state's null-space
        basis T (nz, 2 + n), E Jacobian dE/dy (2, 2 + n), the first row of the inverse
        angle Jacobian of the loop and the loop residual [m] there, and with
        ``with_sensor`` the accelerometer readings (b, 2) (else None).

        Compiled (:func:`linearisation_batch`) when numba is installed and there is
        no accelerometer; otherwise the batched numpy of :meth:`accelerations`."""
        if COMPILED and not with_sensor:
            arrays = (np.ascontiguousarray(a, dtype=float) for a in (y, yd, alpha, u, m))
            return (*linearisation_batch(*self.constants, *arrays, newton_steps), None)
        ydd, z, sens, T, am = self.accelerations(y, yd, alpha, u, m, True, newton_steps,
                                                 with_sensor)
        r, C_alpha = self.loop_and_jacobian(z[0])
        return (ydd, sens[0], z, T[0], self.end_effector_jacobian(z[:1], T[:1])[0],
                np.linalg.inv(C_alpha)[0], float(np.abs(r).max()), am)


@kernel
def linearisation_batch(scal, s0, S, J1, J2, G0, G1, Mqq, Kqq, Dqq, xJ, PhiJ, xE, PhiE,
                        xL, PhiL, Y, Yd, alpha, U, m, steps):
    """:meth:`ConstrainedDynamics.linearisation_terms` state by state (compiled with
    the ``fast`` extra: the batched numpy spends most of its time on call overhead of
    2 x 10 arrays). ``scal`` = [M_s1s1, M_s2s2, m_b b/2, M_a2a2, J0, c1, c2, b] and
    the rest the planar model's invariants (:attr:`ConstrainedDynamics.constants`);
    Y, Yd (b, 2 + n), alpha (b, 2) the angles' guess, U (b, 2) mover forces [N], m
    (b,) load mass [kg], ``steps`` Newton iterations on the loop."""
    nb, ny = Y.shape
    n = ny - 2
    nz = n + 4
    M00, M11, mhb, M33, J0, c1, c2, b = scal[0], scal[1], scal[2], scal[3], scal[4], \
        scal[5], scal[6], scal[7]
    ydd = np.empty((nb, ny))
    Z = np.empty((nb, nz))
    sens = np.empty((ny, 4))
    T0 = np.empty((nz, ny))
    JE = np.empty((2, ny))
    ci = np.empty(2)
    res = 0.0
    M = np.zeros((nz, nz))  # the entries the load adds to are set anew per state
    T = np.zeros((nz, ny))
    T[0, 0] = T[1, 1] = 1.0
    for i in range(n):
        T[4 + i, 2 + i] = 1.0
    C = np.zeros((2, nz))
    CL = np.zeros((2, nz))
    f = np.empty(nz)
    w = np.zeros(nz)
    for k in range(nb):
        s1, s2 = Y[k, 0], Y[k, 1]
        q = np.ascontiguousarray(Y[k, 2:])
        uJ = xJ + PhiJ @ q
        a1, a2 = alpha[k, 0], alpha[k, 1]
        for _ in range(steps):
            c, s, ca, sa = math.cos(a1), math.sin(a1), math.cos(a2), math.sin(a2)
            AJ0, AJ1 = c * uJ[0] - s * uJ[1], s * uJ[0] + c * uJ[1]
            r0 = c1 - s1 + AJ0 - c2 - s2 - b * ca
            r1 = AJ1 - b * sa
            det = AJ1 * b * ca - b * sa * AJ0  # of [[-AJ1, b sa], [AJ0, -b ca]]
            a1 -= (-b * ca * r0 - b * sa * r1) / det
            a2 -= (-AJ0 * r0 - AJ1 * r1) / det
        c, s, ca, sa = math.cos(a1), math.sin(a1), math.cos(a2), math.sin(a2)
        AJ0, AJ1 = c * uJ[0] - s * uJ[1], s * uJ[0] + c * uJ[1]
        Z[k, 0], Z[k, 1], Z[k, 2], Z[k, 3] = s1, s2, a1, a2
        Z[k, 4:] = q
        # the loop Jacobian C (angle columns: j00, j01; j10, j11) and T = [I; -C_a^-1 C_y]
        j00, j01, j10, j11 = -AJ1, b * sa, AJ0, -b * ca
        det = j00 * j11 - j01 * j10
        C[0, 0] = C[0, 1] = -1.0
        C[0, 2], C[1, 2], C[0, 3], C[1, 3] = j00, j10, j01, j11
        C[0, 4:] = c * PhiJ[0] - s * PhiJ[1]
        C[1, 4:] = s * PhiJ[0] + c * PhiJ[1]
        for col in range(ny):
            jc = col if col < 2 else col + 2
            u0, u1 = C[0, jc], C[1, jc]
            T[2, col] = -(j11 * u0 - j01 * u1) / det
            T[3, col] = -(-j10 * u0 + j00 * u1) / det
        zd = T @ np.ascontiguousarray(Yd[k])
        th, zd3 = zd[2], zd[3]
        qd = np.ascontiguousarray(zd[4:])
        gL0 = -th * th * AJ0 - 2 * th * (C[1, 4:] @ qd) + b * zd3 * zd3 * ca
        gL1 = -th * th * AJ1 + 2 * th * (C[0, 4:] @ qd) + b * zd3 * zd3 * sa
        # mass matrix and forces of the design model
        sq = s0 + S @ q
        AS0 = c * S[0] - s * S[1]
        AS1 = s * S[0] + c * S[1]
        dJ = 0.5 * J1 + J2 @ q
        g = G0 + G1 @ q
        M[0, 0] = M00
        M[0, 2] = M[2, 0] = s * sq[0] + c * sq[1]
        M[0, 4:] = -AS0
        M[4:, 0] = -AS0
        M[2, 2] = J0 + J1 @ q + q @ (J2 @ q)
        M[2, 4:] = g
        M[4:, 2] = g
        M[4:, 4:] = Mqq
        M[1, 1] = M11
        M[1, 3] = M[3, 1] = -mhb * sa
        M[3, 3] = M33
        f[0] = -th * th * (c * sq[0] - s * sq[1]) - 2 * th * (AS1 @ qd) + U[k, 0]
        f[1] = mhb * zd3 * zd3 * ca + U[k, 1]
        f[2] = -2 * th * (dJ @ qd)
        f[3] = 0.0
        f[4:] = th * th * dJ - 2 * th * (G1 @ qd) - Kqq @ q - Dqq @ qd
        # the load: a point mass m at xL + PhiL q
        uL = xL + PhiL @ q
        AL0, AL1 = c * uL[0] - s * uL[1], s * uL[0] + c * uL[1]
        CL[0, 0] = -1.0
        CL[0, 2], CL[1, 2] = -AL1, AL0
        CL[0, 4:] = c * PhiL[0] - s * PhiL[1]
        CL[1, 4:] = s * PhiL[0] + c * PhiL[1]
        gp0 = -th * th * AL0 - 2 * th * (CL[1, 4:] @ qd)
        gp1 = -th * th * AL1 + 2 * th * (CL[0, 4:] @ qd)
        mk = m[k]
        M += mk * (CL.T @ CL)
        f -= mk * (CL[0] * gp0 + CL[1] * gp1)
        w[2] = -(j11 * gL0 - j01 * gL1) / det
        w[3] = -(-j10 * gL0 + j00 * gL1) / det
        Mr = T.T @ M @ T
        rhs = T.T @ (f - M @ w)
        if k == 0:
            R = np.empty((ny, 5))
            R[:, 0] = rhs
            R[:, 1] = T[0]
            R[:, 2] = T[1]
            R[:, 3:] = T.T @ CL.T
            sol = np.linalg.solve(Mr, R)
            ydd[0] = sol[:, 0]
            sens[:] = sol[:, 1:]
            T0[:] = T
            uE = xE + PhiE @ q
            AE0, AE1 = c * uE[0] - s * uE[1], s * uE[0] + c * uE[1]
            JE[0] = -T[0] - AE1 * T[2] + (c * PhiE[0] - s * PhiE[1]) @ T[4:]
            JE[1] = AE0 * T[2] + (s * PhiE[0] + c * PhiE[1]) @ T[4:]
            ci[0], ci[1] = j11 / det, -j01 / det
            res = max(abs(c1 - s1 + AJ0 - c2 - s2 - b * ca), abs(AJ1 - b * sa))
        else:
            # a one-column system: the same LAPACK call as a vector, one solve to compile
            ydd[k] = np.linalg.solve(Mr, rhs.reshape(ny, 1))[:, 0]
    return ydd, sens, Z, T0, JE, ci, res
