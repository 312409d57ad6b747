"""Vectorised planar equations of motion of the flexible manipulator.

The same model as :func:`~lambda_exu.models.assembly.build_model` builds in Exudyn (same
reduced link, FE mass matrix with the end-effector mass, stiffness-proportional
damping), written in the paper's dependent coordinates

    z = [s1, s2, alpha1, alpha2, q_e (n)],

with alpha1 the angle of the long link's floating frame (at P1) and alpha2 the angle of
the short link. Positions on the long link are r = P1 + A(alpha1) (x + Phi q_e). Its
planar floating-frame inertia follows from invariants of the consistent FE mass matrix
(which is m (x) I3, so the in-plane rotation commutes with it):

    m, s(q) = s0 + S q, J(q) = J0 + J1 q + q^T J2 q, g(q) = G0 + G1 q, M_qq,

where s is the first moment, J the polar moment about P1 and g the rotation-elastic
coupling. All functions broadcast over leading axes (time samples).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from ..models.assembly import stiffness_damping
from ..models.fe import rigid_fields
from ..models.parameters import ManipulatorParameters
from ..models.reduction import ReducedLink, reduce_link

__all__ = ['N_RIGID', 'PlanarModel', 'PoseTerms', 'FirstMode', 'first_mode']

N_RIGID = 4  # s1, s2, alpha1, alpha2


def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return c, s


def _apply(c, s, v):
    """A(theta) v for v (..., 2) with c, s (...,)."""
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def _perp(v):
    """I~ v: rotation by +90 deg."""
    return np.stack([-v[..., 1], v[..., 0]], -1)


@dataclass(frozen=True)
class PlanarModel:
    """Planar invariants and equations of the manipulator (see module docstring)."""

    params: ManipulatorParameters
    n: int
    m_l: float
    s0: np.ndarray
    S: np.ndarray
    J0: float
    J1: np.ndarray
    J2: np.ndarray
    G0: np.ndarray
    G1: np.ndarray
    Mqq: np.ndarray
    Kqq: np.ndarray
    Dqq: np.ndarray
    xJ: np.ndarray
    PhiJ: np.ndarray
    xE: np.ndarray
    PhiE: np.ndarray
    gauge: np.ndarray

    @classmethod
    @threadpool_limits.wrap(limits=1)  # reproducible round-off, see build_model
    def from_params(cls, params: ManipulatorParameters, reduced: ReducedLink | None = None,
                    damping: float | None = None) -> "PlanarModel":
        """Invariants of the reduced link used by :func:`build_model` for ``params``."""
        red = reduce_link(params) if reduced is None else reduced
        beta = (stiffness_damping(params) if reduced is None else 0.0) \
            if damping is None else float(damping)
        mesh, M, Phi = red.mesh, red.mass_matrix, red.basis
        R = rigid_fields(mesh)  # x, y translation and z rotation fields
        L = R[:, :2]
        xbar = np.zeros(mesh.n_dof)
        xbar[0::3], xbar[1::3] = mesh.nodes[:, 0], mesh.nodes[:, 1]
        # in-plane components only (the z rotation acts on x, y)
        P = np.zeros(mesh.n_dof)
        P[0::3] = P[1::3] = 1.0
        Phi_xy = Phi * P[:, None]
        rot_x = R[:, 2]  # I~ xbar field
        perp_Phi = np.zeros_like(Phi)
        perp_Phi[0::3], perp_Phi[1::3] = -Phi[1::3], Phi[0::3]
        MPhi = M @ Phi_xy
        Mx = M @ xbar
        Mqq, Kqq = red.reduced_matrices()

        def mean_rows(nodes):
            rows = np.stack([Phi[3 * nodes + k].mean(axis=0) for k in range(2)])
            return mesh.nodes[nodes, :2].mean(axis=0), rows
        xJ, PhiJ = mean_rows(red.interfaces["J"])
        xE, PhiE = mean_rows(red.interfaces["E"])
        return cls(params=params, n=red.n_modes, m_l=float(L[:, 0] @ (M @ L[:, 0])),
                   s0=L.T @ Mx, S=L.T @ MPhi, J0=float(xbar @ Mx), J1=2 * Mx @ Phi_xy,
                   J2=Phi_xy.T @ MPhi, G0=MPhi.T @ rot_x, G1=Phi_xy.T @ (M @ perp_Phi),
                   Mqq=Mqq, Kqq=Kqq, Dqq=beta * Kqq, xJ=xJ, PhiJ=PhiJ, xE=xE, PhiE=PhiE,
                   gauge=red.gauge_row)

    @property
    def nz(self) -> int:
        return N_RIGID + self.n

    # -- kinematics ----------------------------------------------------------------
    def point(self, z: np.ndarray, x: np.ndarray, Phi: np.ndarray) -> np.ndarray:
        """Position of a long-link point with local (x + Phi q) [m]."""
        c, s = _rot(z[..., 2])
        P1 = np.stack([self.params.rails.center1 - z[..., 0], np.zeros_like(c)], -1)
        return P1 + _apply(c, s, x + z[..., N_RIGID:] @ Phi.T)

    def end_effector(self, z: np.ndarray) -> np.ndarray:
        """E position (..., 2) [m]."""
        return self.point(z, self.xE, self.PhiE)

    def pose_terms(self, z: np.ndarray) -> "PoseTerms":
        """Everything of the equations that depends on the coordinates only."""
        p = self.params
        q = z[..., N_RIGID:]
        c, s = _rot(z[..., 2])

        def rotated(x, Phi):
            return (_apply(c, s, x + q @ Phi.T),
                    np.stack([c[..., None] * Phi[0] - s[..., None] * Phi[1],
                              s[..., None] * Phi[0] + c[..., None] * Phi[1]], -2))
        AuE, APhiE = rotated(self.xE, self.PhiE)
        AuJ, APhiJ = rotated(self.xJ, self.PhiJ)
        Asq, AS = rotated(self.s0, self.S)
        dJ = 0.5 * self.J1 + q @ self.J2.T  # (1/2) dJ/dq
        a2 = z[..., 3]
        ca, sa = np.cos(a2), np.sin(a2)
        nz = self.nz
        M = np.zeros(z.shape[:-1] + (nz, nz))
        # long link; frame origin P1 = (c1 - s1, 0): dp = (-ds1, 0)
        M[..., 0, 0] = self.m_l + p.rails.mover_mass
        M[..., 0, 2] = M[..., 2, 0] = Asq[..., 1]  # -(A I~ s)_x
        M[..., 0, N_RIGID:] = -AS[..., 0, :]
        M[..., N_RIGID:, 0] = -AS[..., 0, :]
        M[..., 2, 2] = self.J0 + q @ self.J1 + ((q @ self.J2) * q).sum(-1)
        g = self.G0 + q @ self.G1.T
        M[..., 2, N_RIGID:] = g
        M[..., N_RIGID:, 2] = g
        M[..., N_RIGID:, N_RIGID:] = self.Mqq
        # mover 2 and the short link (centre P2 + b/2 u(alpha2))
        sl = p.short_link
        hb = sl.length / 2
        M[..., 1, 1] = p.rails.mover_mass + sl.mass
        M[..., 1, 3] = M[..., 3, 1] = -sl.mass * hb * sa
        M[..., 3, 3] = sl.mass * hb**2 + sl.inertia
        return PoseTerms(AuE, APhiE, AuJ, APhiJ, Asq, AS, dJ, q @ self.Kqq.T, ca, sa, M)

    def _point_jacobian(self, Au, APhi):
        C = np.zeros(Au.shape[:-1] + (2, self.nz))
        C[..., 0, 0] = -1.0
        C[..., :, 2] = _perp(Au)
        C[..., :, N_RIGID:] = APhi
        return C

    def loop_jacobian(self, pt: "PoseTerms") -> np.ndarray:
        """Jacobian (..., 2, nz) of the loop closure at J."""
        CL = self._point_jacobian(pt.AuJ, pt.APhiJ)
        b = self.params.short_link.length
        CL[..., 0, 1] = -1.0
        CL[..., 0, 3] = b * pt.sa
        CL[..., 1, 3] = -b * pt.ca
        return CL

    def convective(self, pt: "PoseTerms", zd: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Convective accelerations of E and of the loop: c'' = C z'' + gamma."""
        qd, th_d = zd[..., N_RIGID:], zd[..., 2, None]
        th2 = th_d * th_d

        def point(Au, APhi):
            return -th2 * Au + 2 * th_d * _perp(np.einsum("...ij,...j->...i", APhi, qd))
        b = self.params.short_link.length
        gL = point(pt.AuJ, pt.APhiJ) + \
            b * zd[..., 3, None] ** 2 * np.stack([pt.ca, pt.sa], -1)
        return point(pt.AuE, pt.APhiE), gL

    def forces(self, pt: "PoseTerms", zd: np.ndarray) -> np.ndarray:
        """f(z, z') of M z'' = f + B u + C^T lambda: quadratic velocity, elastic and
        damping terms."""
        qd, th_d = zd[..., N_RIGID:], zd[..., 2]
        f = np.zeros(zd.shape)
        ASqd = np.einsum("...ij,...j->...i", pt.AS, qd)
        f[..., 0] = -th_d**2 * pt.Asq[..., 0] - 2 * th_d * ASqd[..., 1]  # -(-h_p,x)
        f[..., 2] = -2 * th_d * np.einsum("...i,...i->...", pt.dJ, qd)
        f[..., N_RIGID:] = (th_d[..., None] ** 2 * pt.dJ
                            - 2 * th_d[..., None] * (qd @ self.G1.T)
                            - pt.Kq - qd @ self.Dqq.T)
        sl = self.params.short_link
        f[..., 1] = sl.mass * sl.length / 2 * zd[..., 3] ** 2 * pt.ca
        return f

    def rate_derivatives(self, pt: "PoseTerms", zd: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Derivatives with respect to z' of gamma_E, gamma_L (..., 2, nz) and of f
        (..., nz, nz) (all are quadratic in z', so these are exact)."""
        k = N_RIGID
        qd, th_d = zd[..., k:], zd[..., 2]
        b = self.params.short_link.length
        shape = zd.shape[:-1]

        def point(Au, APhi):
            d = np.zeros(shape + (2, self.nz))
            d[..., :, 2] = -2 * th_d[..., None] * Au + \
                2 * _perp(np.einsum("...ij,...j->...i", APhi, qd))
            d[..., 0, k:] = -2 * th_d[..., None] * APhi[..., 1, :]
            d[..., 1, k:] = 2 * th_d[..., None] * APhi[..., 0, :]
            return d
        dgE = point(pt.AuE, pt.APhiE)
        dgL = point(pt.AuJ, pt.APhiJ)
        dgL[..., :, 3] = 2 * b * zd[..., 3, None] * np.stack([pt.ca, pt.sa], -1)
        df = np.zeros(shape + (self.nz, self.nz))
        ASqd = np.einsum("...ij,...j->...i", pt.AS, qd)
        df[..., 0, 2] = -2 * th_d * pt.Asq[..., 0] - 2 * ASqd[..., 1]
        df[..., 0, k:] = -2 * th_d[..., None] * pt.AS[..., 1, :]
        sl = self.params.short_link
        df[..., 1, 3] = sl.mass * sl.length * zd[..., 3] * pt.ca
        df[..., 2, 2] = -2 * np.einsum("...i,...i->...", pt.dJ, qd)
        df[..., 2, k:] = -2 * th_d[..., None] * pt.dJ
        df[..., k:, 2] = 2 * th_d[..., None] * pt.dJ - 2 * qd @ self.G1.T
        df[..., k:, k:] = -2 * th_d[..., None, None] * self.G1 - self.Dqq
        return dgE, dgL, df

    # -- dynamics ------------------------------------------------------------------
    def mass_and_forces(self, z: np.ndarray, zd: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
        """Mass matrix M(z) (..., nz, nz) and forces f(z, z') (..., nz) with
        M z'' = f + B u + C^T lambda (u: mover forces along s1, s2 act on the first two
        coordinates)."""
        pt = self.pose_terms(z)
        return pt.M, self.forces(pt, zd)

    def curvature(self, q: np.ndarray) -> np.ndarray:
        """Gauge curvature [1/m] from elastic coordinates."""
        return q @ self.gauge


@dataclass(frozen=True)
class PoseTerms:
    """Coordinate-dependent terms of :class:`PlanarModel` (leading axes: samples).

    Au*, APhi* are A(alpha1) (x + Phi q) and A(alpha1) Phi of E and J; Asq, AS the
    rotated first moment and its elastic part; dJ = (1/2) dJ/dq; Kq the elastic force;
    ca, sa the cosine and sine of alpha2; M the mass matrix.
    """

    AuE: np.ndarray
    APhiE: np.ndarray
    AuJ: np.ndarray
    APhiJ: np.ndarray
    Asq: np.ndarray
    AS: np.ndarray
    dJ: np.ndarray
    Kq: np.ndarray
    ca: np.ndarray
    sa: np.ndarray
    M: np.ndarray


@dataclass(frozen=True)
class FirstMode:
    """Decoupled first elastic mode with the movers as position actuators (eqs. 4-6).

    q_m'' + d_m q_m' + k_m q_m = b_m . (a1, a2),  kappa' = c_m q_m',  and the QR
    decomposition b_m^T = (Q11, Q21)^T r. Arrays run over ``sums``.

    Attributes
    ----------
    sums : ndarray
        s1 + s2 [m].
    f_hz, d_m, k_m, c_m, r, Q11, Q21 : ndarray
        First-mode frequency [Hz], damping [1/s], stiffness [1/s^2], curvature per
        modal coordinate [1/m], QR factor and the two mover gains.
    b_m : ndarray, shape (n, 2)
    projection : ndarray, shape (n, n_modes)
        Row mapping the elastic coordinates q_e to q_m.
    """

    sums: np.ndarray
    f_hz: np.ndarray
    d_m: np.ndarray
    k_m: np.ndarray
    c_m: np.ndarray
    r: np.ndarray
    Q11: np.ndarray
    Q21: np.ndarray
    b_m: np.ndarray
    projection: np.ndarray

    def at(self, name: str, s_sum: float) -> float:
        """Linear interpolation of one attribute at s1 + s2 [m]."""
        return float(np.interp(s_sum, self.sums, getattr(self, name)))


def first_mode(pm: PlanarModel, sums: np.ndarray) -> FirstMode:
    """Design model of the curvature controller over s1 + s2 (movers placed
    symmetrically; the shape depends on the sum only).

    The loop constraint eliminates (alpha1, alpha2); with s prescribed the elastic
    equations at rest are M_e q'' + D_e q' + K_e q = B_e a. Cholesky of M_e, modal
    transformation of the undamped system, the diagonal of the transformed damping
    (decoupling approximation), first mode kept; its sign makes c_m > 0 and the QR
    sign r > 0.
    """
    from ..models import kinematics

    sums = np.atleast_1d(np.asarray(sums, dtype=float))
    pose = kinematics.forward(pm.params, sums / 2, sums / 2, check=False)
    n, k = pm.n, N_RIGID
    z = np.zeros((sums.size, pm.nz))
    z[:, 0], z[:, 1] = sums / 2, sums / 2
    z[:, 2], z[:, 3] = pose.alpha1, pose.alpha2
    pt = pm.pose_terms(z)
    M, C = pt.M, pm.loop_jacobian(pt)
    out = {key: [] for key in ("f", "d", "kk", "c", "r", "Q11", "Q21", "b", "proj")}
    for j in range(sums.size):
        Cd_inv = np.linalg.inv(C[j][:, 2:4])
        Tq = np.zeros((pm.nz, n))
        Tq[2:4] = -Cd_inv @ C[j][:, k:]
        Tq[k:] = np.eye(n)
        Ts = np.zeros((pm.nz, 2))
        Ts[:2] = np.eye(2)
        Ts[2:4] = -Cd_inv @ C[j][:, :2]
        Me = Tq.T @ M[j] @ Tq
        Be = -Tq.T @ M[j] @ Ts
        L = np.linalg.cholesky(Me)
        Li = np.linalg.inv(L)
        w2, Phi = np.linalg.eigh(Li @ pm.Kqq @ Li.T)
        V = Li.T @ Phi  # q = V eta (mass-normalised modes)
        v = V[:, 0]
        c = pm.gauge @ v
        if c < 0:
            v, c = -v, -c
        b = v @ Be
        out["f"].append(np.sqrt(w2[0]) / (2 * np.pi))
        out["d"].append(v @ pm.Dqq @ v)
        out["kk"].append(w2[0])
        out["c"].append(c)
        rb = np.linalg.norm(b)
        out["r"].append(rb)
        out["Q11"].append(b[0] / rb)
        out["Q21"].append(b[1] / rb)
        out["b"].append(b)
        out["proj"].append(v @ Me)  # eta = v^T M_e q
    a = {key: np.array(val) for key, val in out.items()}
    return FirstMode(sums, a["f"], a["d"], a["kk"], a["c"], a["r"], a["Q11"], a["Q21"],
                     a["b"], a["proj"])
