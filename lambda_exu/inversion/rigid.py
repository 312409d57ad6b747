"""Rigid feedforward: algebraic inverse kinematics and inverse dynamics.

The equivalent rigid model has the long link rigid with the mass properties of the FE
model (bar plus end-effector mass), the short link, and the movers. With the
end-effector motion given, the mover motion follows from the closed-form inverse
kinematics (:func:`~lambda_exu.models.kinematics.inverse_motion`) and the mover forces
from the principle of virtual work, F_k = sum_b m_b a_b . dr_b/ds_k + I_b alpha_b''
dalpha_b/ds_k; everything is vectorised over the time grid.
"""

from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_limits

from ..models import kinematics
from ..models.fe import rigid_link_inertia
from ..models.friction import stribeck
from ..models.parameters import ManipulatorParameters
from ..storage import versions
from .feedforward import Feedforward
from .trajectories import Trajectory, TrajectoryError, check_workspace, get_trajectory

__all__ = ['angle_jacobians', 'inverse_dynamics', 'check_current', 'rigid_feedforward',
           'rigid_mass_matrix']


def _perp(angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c, s], -1), np.stack([-s, c], -1)


def angle_jacobians(params: ManipulatorParameters, pose: kinematics.Pose) -> np.ndarray:
    """d(alpha1, alpha2)/d(s1, s2), shape (..., 2, 2), from the loop closure
    P1 + a u(alpha1) = P2 + b u(alpha2)."""
    a, b = params.long_link.joint_position, params.short_link.length
    _, n1 = _perp(pose.alpha1)
    _, n2 = _perp(pose.alpha2)
    A = np.stack([a * n1, -b * n2], axis=-1)  # (..., 2 xy, 2 angles)
    # dP1/ds1 = (-1, 0), dP2/ds2 = (1, 0): rhs = dP2/ds - dP1/ds
    rhs = np.zeros(A.shape)
    rhs[..., 0, 0] = 1.0
    rhs[..., 0, 1] = 1.0
    return np.linalg.solve(A, rhs)


def inverse_dynamics(params: ManipulatorParameters, mm: kinematics.MoverMotion,
                     load_mass: float = 0.0) -> np.ndarray:
    """Mover forces along s1, s2 [N] of the rigid model for a given motion."""
    m_m = params.rails.mover_mass
    m_l, xc, I_P1 = rigid_link_inertia(params, load_mass)
    I_lc = I_P1 - m_l * xc**2
    sl = params.short_link
    pose = mm.pose
    Ja = angle_jacobians(params, pose)
    u1, n1 = _perp(pose.alpha1)
    u2, n2 = _perp(pose.alpha2)
    zero = np.zeros_like(mm.a1)
    aP1 = np.stack([-mm.a1, zero], -1)
    aP2 = np.stack([mm.a2, zero], -1)
    a_l = aP1 + xc * (mm.ddalpha1[..., None] * n1 - mm.dalpha1[..., None] ** 2 * u1)
    a_s = aP2 + sl.length / 2 * (mm.ddalpha2[..., None] * n2
                                 - mm.dalpha2[..., None] ** 2 * u2)
    F = np.stack([m_m * mm.a1, m_m * mm.a2], -1)
    for k in range(2):
        dP1 = np.array([-1.0, 0.0]) if k == 0 else np.zeros(2)
        dP2 = np.zeros(2) if k == 0 else np.array([1.0, 0.0])
        dr_l = dP1 + xc * Ja[..., 0, k, None] * n1
        dr_s = dP2 + sl.length / 2 * Ja[..., 1, k, None] * n2
        F[..., k] += (m_l * np.sum(a_l * dr_l, -1) + I_lc * mm.ddalpha1 * Ja[..., 0, k]
                      + sl.mass * np.sum(a_s * dr_s, -1)
                      + sl.inertia * mm.ddalpha2 * Ja[..., 1, k])
    return F


def check_current(params: ManipulatorParameters, i: np.ndarray, t: np.ndarray,
                  what: str) -> None:
    """Raise :class:`TrajectoryError` where |i| exceeds the drive's current limit."""
    lim = params.drive.current_limit
    bad = np.abs(i) > lim
    if bad.any():
        k, m = np.unravel_index(int(np.argmax(bad)), bad.shape)
        raise TrajectoryError(f"{what}: current i{m + 1} = {i[k, m]:.3g} A at t = "
                              f"{t[k]:.4g} s exceeds the limit +-{lim:g} A (too fast)")


# one BLAS thread, as elastic_feedforward: a cached feedforward's bits must not
# depend on the process that computed it
@threadpool_limits.wrap(limits=1)
def rigid_feedforward(params: ManipulatorParameters, trajectory: Trajectory | str,
                      dt: float = 1e-3, friction: bool = False) -> Feedforward:
    """Rigid feedforward of a trajectory on a uniform grid.

    Parameters
    ----------
    params : ManipulatorParameters
    trajectory : Trajectory or str
        A trajectory or a reference name (``"line-0.5"``, ``"line-2"``, ``"ellipse-2"``).
    dt : float
        Grid spacing [s].
    friction : bool
        Add the (plant) Stribeck friction to the forces.

    Raises
    ------
    TrajectoryError
        Workspace violation, or a current beyond the limit.
    """
    traj = get_trajectory(trajectory)
    check_workspace(params, traj, dt)
    t = traj.time_grid(dt)
    E, dE, ddE, _ = traj.evaluate(t)
    mm = kinematics.inverse_motion(params, E, dE, ddE, t=t)
    F = inverse_dynamics(params, mm)
    v = np.stack([mm.v1, mm.v2], -1)
    if friction:
        F = F + stribeck(params.friction, v)
    i = F / params.drive.force_constant
    check_current(params, i, t, f"trajectory {traj.name!r}")
    return Feedforward(
        t=t, s=np.stack([mm.pose.s1, mm.pose.s2], -1), v=v,
        a=np.stack([mm.a1, mm.a2], -1), F=F, i=i,
        alpha=np.stack([mm.pose.alpha1, mm.pose.alpha2], -1), E=E, model="rigid",
        trajectory=traj.name,
        meta={"dt": dt, "friction": friction, "window": list(traj.window),
              "params": params.to_dict(), "versions": versions()})


def rigid_mass_matrix(params: ManipulatorParameters, s_sum: np.ndarray) -> np.ndarray:
    """Mass matrix of the rigid model in the mover coordinates, shape (..., 2, 2) [kg],
    over s1 + s2 (movers placed symmetrically; the mechanism's shape depends on the
    sum only)."""
    s_sum = np.asarray(s_sum, dtype=float)
    pose = kinematics.forward(params, s_sum / 2, s_sum / 2)
    Ja = angle_jacobians(params, pose)
    m_l, xc, I_P1 = rigid_link_inertia(params)
    I_lc = I_P1 - m_l * xc**2
    sl = params.short_link
    _, n1 = _perp(pose.alpha1)
    _, n2 = _perp(pose.alpha2)
    M = np.zeros(s_sum.shape + (2, 2))
    dP = {0: (np.array([-1.0, 0.0]), np.zeros(2)), 1: (np.zeros(2), np.array([1.0, 0.0]))}
    dr_l = [dP[k][0] + xc * Ja[..., 0, k, None] * n1 for k in range(2)]
    dr_s = [dP[k][1] + sl.length / 2 * Ja[..., 1, k, None] * n2 for k in range(2)]
    for i in range(2):
        for j in range(2):
            M[..., i, j] = (m_l * np.sum(dr_l[i] * dr_l[j], -1)
                            + I_lc * Ja[..., 0, i] * Ja[..., 0, j]
                            + sl.mass * np.sum(dr_s[i] * dr_s[j], -1)
                            + sl.inertia * Ja[..., 1, i] * Ja[..., 1, j])
    M[..., 0, 0] += params.rails.mover_mass
    M[..., 1, 1] += params.rails.mover_mass
    return M
