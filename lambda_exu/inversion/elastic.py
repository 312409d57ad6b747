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
the rest poses (both equilibria are q = 0: no in-plane gravity).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.integrate import solve_bvp

from ..models.parameters import ManipulatorParameters
from ..storage import versions
from .feedforward import Feedforward
from .planar import N_RIGID, PlanarModel, first_mode
from .rigid import check_current, rigid_feedforward
from .trajectories import Trajectory, check_workspace, get_trajectory

#: time constants of the slowest internal eigenvalue spent in pre- and post-actuation
N_TAU = 12.0


class InversionError(RuntimeError):
    """The stable inversion is ill-posed or did not converge."""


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

    def evaluate(self, t: np.ndarray, q: np.ndarray, qd: np.ndarray) -> dict:
        """All coordinates, rates, accelerations, inputs and multipliers at samples.

        The linear system of (z'', u, lambda) is solved by elimination: the kinematic
        accelerations from the servo and loop constraints (4 x 4), lambda from the
        alpha1/alpha2 equations (2 x 2), q'' from the elastic equations (n x n) and u
        from the mover equations.

        Parameters
        ----------
        t : ndarray, shape (m,)
        q, qd : ndarray, shape (m, n)
        """
        pm = self.model
        k = N_RIGID
        r, rd, rdd, _ = self.trajectory.evaluate(t)
        zk = self.kinematics(q, r)
        z = np.concatenate([zk, q], -1)
        zd = np.concatenate([np.zeros_like(zk), qd], -1)
        CE, _ = pm.servo(z, zd)
        _, CL, _ = pm.loop(z, zd)
        Cc = np.concatenate([CE, CL], -2)  # (m, 4, nz)
        Kd_inv = np.linalg.inv(Cc[..., :k])
        P = -Kd_inv @ Cc[..., k:]  # z_d' = P q' + Kd^-1 [r'; 0]
        w = np.concatenate([rd, np.zeros_like(rd)], -1)
        zd[..., :k] = np.einsum("...ij,...j->...i", P, qd) + \
            np.einsum("...ij,...j->...i", Kd_inv, w)
        CE, gE = pm.servo(z, zd)
        _, CL, gL = pm.loop(z, zd)
        M, f = pm.mass_and_forces(z, zd)
        a0 = np.einsum("...ij,...j->...i", Kd_inv,
                       np.concatenate([rdd - gE, -gL], -1))  # z_d'' = a0 + P q''
        # lambda = W (M[2:4] z'' - f[2:4]) with W = (C_L[:, 2:4]^T)^-1
        W = np.linalg.inv(np.swapaxes(CL[..., :, 2:4], -1, -2))
        CLqT_W = np.swapaxes(CL[..., :, k:], -1, -2) @ W  # (m, n, 2)
        Mar = M[..., 2:4, :k]
        H = (M[..., k:, :k] @ P + M[..., k:, k:]
             - CLqT_W @ (Mar @ P + M[..., 2:4, k:]))
        g = (f[..., k:] - np.einsum("...ij,...j->...i", M[..., k:, :k], a0)
             + np.einsum("...ij,...j->...i", CLqT_W,
                         np.einsum("...ij,...j->...i", Mar, a0) - f[..., 2:4]))
        qdd = np.linalg.solve(H, g[..., None])[..., 0]
        zdd = np.concatenate([a0 + np.einsum("...ij,...j->...i", P, qdd), qdd], -1)
        Mz = np.einsum("...ij,...j->...i", M, zdd)
        lam = np.einsum("...ij,...j->...i", W, Mz[..., 2:4] - f[..., 2:4])
        u = Mz[..., :2] - f[..., :2] - np.einsum("...ji,...j->...i", CL[..., :, :2], lam)
        return {"z": z, "zd": zd, "zdd": zdd, "u": u, "lam": lam, "r": r}

    def rhs(self, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        """y' = F(t, y) for ``solve_bvp``: y has shape (2n, m)."""
        n = self.model.n
        out = self.evaluate(np.atleast_1d(t), y[:n].T, y[n:].T)
        return np.concatenate([y[n:], out["zdd"][..., N_RIGID:].T], 0)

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
    """Linearised internal dynamics at rest with E held at ``point`` = (x, y) [m]."""
    from .trajectories import line

    pm = PlanarModel.from_params(params) if model is None else model
    hold = line(point, point, T=1.0, name="hold")
    check_workspace(params, hold)
    return ZeroDynamics.from_matrix(InternalDynamics(pm, hold).linearise(0.0))


def _manifold_rows(A: np.ndarray, keep: str) -> np.ndarray:
    """Rows R with R y = 0 <=> y in the ``keep`` ('unstable' or 'stable') invariant
    subspace of A (real Schur form, ordered)."""
    sort = "rhp" if keep == "unstable" else "lhp"
    _, Z, k = sla.schur(A, output="real", sort=sort)
    return Z[:, k:].T


@dataclass(frozen=True)
class BVPReport:
    """Diagnostics of the boundary-value solve."""

    success: bool
    message: str
    nodes: int
    iterations: int
    max_residual: float
    bc_residual: float
    t_pre: float
    t_post: float
    wall_time: float

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def elastic_feedforward(params: ManipulatorParameters, trajectory: Trajectory | str,
                        dt: float = 1e-3, t_pre: float | None = None,
                        t_post: float | None = None, tol: float = 1e-8,
                        max_nodes: int = 200_000, model: PlanarModel | None = None,
                        friction: bool = False, mesh_step: float = 2e-3
                        ) -> Feedforward:
    """Elastic feedforward of a trajectory by stable inversion.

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
        Tolerance of ``scipy.integrate.solve_bvp``: bound on the rms relative
        collocation residual of every mesh interval and on the boundary residual.
    max_nodes : int
        Mesh size limit of the solver.
    mesh_step : float
        Initial collocation mesh spacing [s]; the solver refines where needed.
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
    ta, tb = t0 - t_pre, t1 + t_post
    Ra = _manifold_rows(zd_a.A, "unstable")
    Rb = _manifold_rows(zd_b.A, "stable")
    n2 = 2 * pm.n

    def bc(ya, yb):
        return np.concatenate([Ra @ ya, Rb @ yb])

    def bc_jac(ya, yb):
        return (np.vstack([Ra, np.zeros_like(Rb)]), np.vstack([np.zeros_like(Ra), Rb]))

    mesh = np.linspace(ta, tb, int(np.ceil((tb - ta) / mesh_step)) + 1)
    clock = time.perf_counter()
    try:
        sol = solve_bvp(dyn.rhs, bc, mesh, np.zeros((n2, mesh.size)), bc_jac=bc_jac,
                        tol=tol, bc_tol=tol, max_nodes=max_nodes)
    except InversionError as err:
        raise InversionError(f"stable inversion of {traj.name!r} diverged: a Newton "
                             f"iterate left the workspace ({err}); initial mesh "
                             f"{mesh.size} nodes on [{ta:.4g}, {tb:.4g}] s") from None
    wall = time.perf_counter() - clock
    report = BVPReport(bool(sol.success), str(sol.message), int(sol.x.size),
                       int(sol.niter), float(np.max(sol.rms_residuals)),
                       float(np.abs(bc(sol.y[:, 0], sol.y[:, -1])).max()), float(t_pre),
                       float(t_post), wall)
    if not sol.success or not np.all(np.isfinite(sol.y)):
        raise InversionError(f"stable inversion of {traj.name!r} did not converge: "
                             f"{report.message} ({report.nodes} nodes, "
                             f"{report.iterations} iterations, max residual "
                             f"{report.max_residual:.3g} > tol {tol:g}, bc residual "
                             f"{report.bc_residual:.3g})")
    # output grid: the whole trajectory and the pre/post-actuation, rests as rests
    t_lo = min(0.0, ta)
    t_hi = max(traj.t_end, tb)
    n_out = int(round((t_hi - t_lo) / dt))
    t = t_lo + dt * np.arange(n_out + 1)
    inside = (t >= ta) & (t <= tb)
    y = np.zeros((t.size, n2))
    y[inside] = sol.sol(t[inside]).T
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
        meta={"dt": dt, "friction": friction, "window": [t0, t1], "interval": [ta, tb],
              "bvp": report.as_dict(),
              "zero_dynamics_start": [complex(x).__repr__() for x in zd_a.eigenvalues],
              "params": params.to_dict(), "versions": versions()})
