"""Closed-form kinematics of the rigid lambda mechanism.

Geometry (``docs/parameters.md``): P1 = (c1 - s1, 0), P2 = (c2 + s2, 0); the long
link runs from P1 through J (distance a) to E (distance L); the short link joins P2 and
J (length b). The shape depends on the mover distance d = c1 - c2 - (s1 + s2) only.

The working assembly mode has J below the rails and P2 on the far side of J from P1.
Its boundary is the toggle d_rev = sqrt(a^2 - b^2), where the short link is parallel to
y and mover 2 has no first-order influence on E. All functions accept scalars or numpy
arrays (vectorised over time grids).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .parameters import ManipulatorParameters
from ..exceptions import KinematicsError

__all__ = ['Pose', 'toggle_distance', 'toggle_sum', 'mover_distance', 'check_stroke',
           'forward', 'inverse', 'MoverMotion', 'inverse_motion']



@dataclass(frozen=True)
class Pose:
    """Rigid pose of the mechanism (arrays broadcast over time).

    Attributes
    ----------
    s1, s2 : ndarray
        Mover positions [m].
    alpha1, alpha2 : ndarray
        Angles of P1->E and P2->J from +x, counter-clockwise [rad].
    P1, P2, J, E : ndarray
        Points, shape (..., 2) [m].
    """

    s1: np.ndarray
    s2: np.ndarray
    alpha1: np.ndarray
    alpha2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    J: np.ndarray
    E: np.ndarray


def toggle_distance(params: ManipulatorParameters) -> float:
    """Mover distance at the toggle, d_rev = sqrt(a^2 - b^2) [m]."""
    a, b = params.long_link.joint_position, params.short_link.length
    return float(np.sqrt(a * a - b * b))


def toggle_sum(params: ManipulatorParameters) -> float:
    """Mover position sum s1 + s2 at the toggle [m]."""
    r = params.rails
    return r.center1 - r.center2 - toggle_distance(params)


def mover_distance(params: ManipulatorParameters, s_sum: ArrayLike) -> np.ndarray:
    """d = P1x - P2x for a given s1 + s2 [m]."""
    r = params.rails
    return r.center1 - r.center2 - np.asarray(s_sum, dtype=float)


def check_stroke(params: ManipulatorParameters, s1: ArrayLike, s2: ArrayLike,
                 t: ArrayLike | None = None) -> None:
    """Raise :class:`KinematicsError` for a mover outside [-stroke, stroke]."""
    lim = params.rails.stroke
    for name, s in (("s1", s1), ("s2", s2)):
        s = np.atleast_1d(np.asarray(s, dtype=float))
        bad = ~(np.abs(s) <= lim)
        if bad.any():
            k = int(np.argmax(bad))
            at = "" if t is None else f" at t = {np.atleast_1d(t)[k]:.4g} s"
            raise KinematicsError(f"{name} = {s[k]:.4g} m{at} exceeds the stroke "
                                  f"[-{lim:g}, {lim:g}] m")


def forward(params: ManipulatorParameters, s1: ArrayLike, s2: ArrayLike,
            check: bool = True) -> Pose:
    """Forward kinematics: pose from the mover positions.

    Valid on both sides of the toggle (the mechanism passes through it smoothly);
    J is taken below the rails.

    Raises
    ------
    KinematicsError
        Mover outside the stroke (with ``check``), or a mover distance at which the
        loop cannot close or is stretched/folded (J on the rail axis).
    """
    s1 = np.asarray(s1, dtype=float)
    s2 = np.asarray(s2, dtype=float)
    if check:
        check_stroke(params, s1, s2)
    a, b = params.long_link.joint_position, params.short_link.length
    L = params.long_link.length
    r = params.rails
    d = mover_distance(params, s1 + s2)
    lo, hi = abs(a - b), a + b
    bad = ~((d > lo) & (d < hi))
    if np.any(bad):
        dk = np.atleast_1d(d)[int(np.argmax(np.atleast_1d(bad)))]
        raise KinematicsError(f"mover distance d = {dk:.4g} m (s1 + s2 = "
                              f"{r.center1 - r.center2 - dk:.4g} m) cannot close the loop: "
                              f"allowed ({lo:g}, {hi:g}) m (stretched/folded at the ends)")
    cphi = (a * a + d * d - b * b) / (2 * a * d)
    phi = np.arccos(cphi)
    alpha1 = phi - np.pi  # pointing to the left and down
    P1 = np.stack([r.center1 - s1, np.zeros_like(s1)], axis=-1)
    u = np.stack([np.cos(alpha1), np.sin(alpha1)], axis=-1)
    J = P1 + a * u
    E = P1 + L * u
    P2 = np.stack([r.center2 + s2, np.zeros_like(s2)], axis=-1)
    alpha2 = np.arctan2(J[..., 1] - P2[..., 1], J[..., 0] - P2[..., 0])
    return Pose(s1, s2, alpha1, alpha2, P1, P2, J, E)


def inverse(params: ManipulatorParameters, E: ArrayLike, check: bool = True,
            t: ArrayLike | None = None) -> Pose:
    """Inverse kinematics in the working assembly mode: pose from E = (x, y).

    Parameters
    ----------
    E : array_like, shape (..., 2)
        End-effector positions [m].
    check : bool
        Check the movers against the stroke.
    t : array_like, optional
        Times of the samples, only used in error messages [s].

    Raises
    ------
    KinematicsError
        Unreachable point (E farther than L from the rail, or beyond the toggle where
        the short link cannot reach J), or a mover outside the stroke.
    """
    try:
        E = np.asarray(E, dtype=float)
    except (TypeError, ValueError):  # numpy's "could not convert string to float: 'a'"
        raise KinematicsError(f"E = {E!r} must be numbers (x, y) [m]") from None
    if E.ndim == 0 or E.shape[-1] != 2 or not np.all(np.isfinite(E)):
        raise KinematicsError(f"E must be finite with shape (..., 2), got shape {E.shape}"
                              + ("" if np.all(np.isfinite(E)) else " with NaN/inf"))
    a, b = params.long_link.joint_position, params.short_link.length
    L = params.long_link.length
    r = params.rails
    x, y = E[..., 0], E[..., 1]

    def _fail(mask: np.ndarray, msg: str) -> None:
        if np.any(mask):
            k = int(np.argmax(np.atleast_1d(mask)))
            xk, yk = np.atleast_1d(x)[k], np.atleast_1d(y)[k]
            at = "" if t is None else f" at t = {np.atleast_1d(t)[k]:.4g} s"
            raise KinematicsError(f"E = ({xk:.4g}, {yk:.4g}) m{at} is unreachable: {msg}")

    _fail(~(y < 0.0), "the working mode needs E below the rails (y < 0)")
    y_toggle = b * L / a
    _fail(~(-y < y_toggle), f"|y| must stay below the toggle limit b L / a = {y_toggle:.4g} m")
    salpha = y / L
    calpha = -np.sqrt(1.0 - salpha**2)
    alpha1 = np.arctan2(salpha, calpha)
    P1x = x - L * calpha
    Jx, Jy = P1x + a * calpha, a * salpha
    P2x = Jx - np.sqrt(b * b - Jy * Jy)
    s1 = r.center1 - P1x
    s2 = P2x - r.center2
    if check:
        check_stroke(params, s1, s2, t)
    alpha2 = np.arctan2(Jy, Jx - P2x)
    zero = np.zeros_like(x)
    P1 = np.stack([P1x, zero], axis=-1)
    P2 = np.stack([P2x, zero], axis=-1)
    J = np.stack([Jx, Jy], axis=-1)
    return Pose(s1, s2, alpha1, alpha2, P1, P2, J, E.copy())


@dataclass(frozen=True)
class MoverMotion:
    """Mover motion and link angles along an end-effector motion (rigid model).

    Attributes
    ----------
    pose : Pose
    v1, v2, a1, a2 : ndarray
        Mover velocities [m/s] and accelerations [m/s^2].
    dalpha1, dalpha2, ddalpha1, ddalpha2 : ndarray
        Angular velocities [rad/s] and accelerations [rad/s^2].
    """

    pose: Pose
    v1: np.ndarray
    v2: np.ndarray
    a1: np.ndarray
    a2: np.ndarray
    dalpha1: np.ndarray
    dalpha2: np.ndarray
    ddalpha1: np.ndarray
    ddalpha2: np.ndarray


def inverse_motion(params: ManipulatorParameters, E: ArrayLike, dE: ArrayLike,
                   ddE: ArrayLike, check: bool = True,
                   t: ArrayLike | None = None) -> MoverMotion:
    """Inverse kinematics to second order: mover and link motion from E, E', E''.

    Analytic time derivatives of :func:`inverse`, vectorised over the samples.
    """
    pose = inverse(params, E, check=check, t=t)
    dE = np.asarray(dE, dtype=float)
    ddE = np.asarray(ddE, dtype=float)
    a, L = params.long_link.joint_position, params.long_link.length
    c, s = np.cos(pose.alpha1), np.sin(pose.alpha1)
    # L sin(alpha1) = y
    da1 = dE[..., 1] / (L * c)
    dda1 = (ddE[..., 1] / L + s * da1**2) / c
    # P1x = x - L cos(alpha1)
    dP1x = dE[..., 0] + L * s * da1
    ddP1x = ddE[..., 0] + L * (c * da1**2 + s * dda1)
    # J relative to P1, P2x = Jx - w with w = sqrt(b^2 - Jy^2)
    Jy = pose.J[..., 1]
    dJx = dP1x - a * s * da1
    ddJx = ddP1x - a * (c * da1**2 + s * dda1)
    dJy = a * c * da1
    ddJy = a * (c * dda1 - s * da1**2)
    w = pose.J[..., 0] - pose.P2[..., 0]
    dw = -Jy * dJy / w
    ddw = -(dJy**2 + Jy * ddJy + dw**2) / w
    dP2x, ddP2x = dJx - dw, ddJx - ddw
    # alpha2 = atan2(Jy, w)
    r2 = w * w + Jy * Jy
    da2 = (w * dJy - Jy * dw) / r2
    dda2 = ((w * ddJy - Jy * ddw) * r2 - (w * dJy - Jy * dw) * 2 * (w * dw + Jy * dJy)) / r2**2
    return MoverMotion(pose, -dP1x, dP2x, -ddP1x, ddP2x, da1, da2, dda1, dda2)
