"""Mechanism geometry for drawings: rigid points and the long link's deformed axis.

Everything here is plain numpy on recorded signals (mover positions, E and the elastic
coordinates ``q_modal`` of a result); nothing is simulated.

The long link's floating frame sits at P1 (the reduced basis is zero on the P1
cross-section), so a point of the link axis at axial position x is

    r(x) = P1 + R(theta) ([x, 0] + u(x) q),

with u(x) (2 x n_modes) the mean in-plane displacement of the cross-section at x per
modal coordinate. The frame angle theta is not recorded; it follows exactly from the
recorded E, because the E marker is the mean of the E cross-section as well.

Magnification: the drawn axis is the piecewise-linear chord through the true P1, J and
E plus ``magnification`` times the axis' deviation from that chord. P1, J and E, and with
them the movers and the (rigid) short link, are therefore drawn at their true
positions whatever the factor; only the bending between them is exaggerated.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..exceptions import ParameterError
from ..models.parameters import ManipulatorParameters

__all__ = ["AxisOperator", "MechanismFrames", "axis_operator", "mechanism_frames",
           "magnified_axis", "stroke_limits", "toggle_height"]


@dataclass(frozen=True)
class AxisOperator:
    """Cross-section displacements of the reduced long link.

    Attributes
    ----------
    x : ndarray, shape (n_x,)
        Axial positions of the mesh cross-sections [m], 0 at P1.
    U : ndarray, shape (n_x, 2, n_modes)
        Mean in-plane displacement (u_x, u_y) of each cross-section per modal
        coordinate [m per coordinate].
    """

    x: np.ndarray
    U: np.ndarray

    def displacement(self, q_modal: np.ndarray) -> np.ndarray:
        """Axis displacements in the link frame, shape (..., n_x, 2) [m].

        Parameters
        ----------
        q_modal : ndarray, shape (..., n_modes)
            Elastic coordinates.
        """
        q = np.asarray(q_modal, dtype=float)
        if q.shape[-1] != self.U.shape[2]:
            raise ParameterError(f"q_modal has {q.shape[-1]} coordinates, the reduced link "
                             f"{self.U.shape[2]}")
        return np.einsum("xcm,...m->...xc", self.U, q)


@lru_cache(maxsize=4)
def axis_operator(params: ManipulatorParameters, method: str = "gramian") -> AxisOperator:
    """Cross-section operator of the reduced link (cached).

    Parameters
    ----------
    params : ManipulatorParameters
    method : str
        Reduction method of :func:`~lambda_exu.models.reduction.reduce_link`.
    """
    from ..models.reduction import reduce_link

    red = reduce_link(params, method)
    nodes = red.mesh.nodes
    x = np.unique(nodes[:, 0])
    B = red.basis
    U = np.empty((x.size, 2, B.shape[1]))
    for i, xi in enumerate(x):
        idx = red.mesh.section_nodes(xi)
        for c in range(2):
            U[i, c] = B[3 * idx + c].mean(axis=0)
    return AxisOperator(x, U)


@dataclass(frozen=True)
class MechanismFrames:
    """Geometry of the mechanism at a set of instants (true scale).

    Attributes
    ----------
    t : ndarray, shape (n,)
        Time [s].
    P1, P2, J, E : ndarray, shape (n, 2)
        Mover joints, link joint and end effector [m].
    axis : ndarray, shape (n, n_x, 2)
        Deformed long-link axis, P1 to E [m].
    x : ndarray, shape (n_x,)
        Axial positions of the axis points [m].
    theta : ndarray, shape (n,)
        Angle of the link's floating frame from +x [rad].
    """

    t: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    J: np.ndarray
    E: np.ndarray
    axis: np.ndarray
    x: np.ndarray
    theta: np.ndarray

    def point_on_axis(self, x: float) -> np.ndarray:
        """Axis point at an axial position (linear between sections), (n, 2) [m].

        Parameters
        ----------
        x : float
            Distance from P1 along the undeformed link [m].
        """
        if not 0.0 <= x <= self.x[-1]:
            raise ParameterError(f"x = {x} m must lie on the link, [0, {self.x[-1]:g}] m")
        return _axis_point(self.axis, self.x, x)


def _axis_point(axis: np.ndarray, xs: np.ndarray, x: float) -> np.ndarray:
    i = int(np.clip(np.searchsorted(xs, x) - 1, 0, xs.size - 2))
    w = (x - xs[i]) / (xs[i + 1] - xs[i])
    return (1 - w) * axis[:, i] + w * axis[:, i + 1]


def _rotate(theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (n, ..., 2) vectors by (n,) angles."""
    c = np.cos(theta).reshape((-1,) + (1,) * (v.ndim - 2))
    s = np.sin(theta).reshape(c.shape)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def mechanism_frames(params: ManipulatorParameters, t: np.ndarray, s: np.ndarray,
                     E: np.ndarray, q_modal: np.ndarray | None = None,
                     method: str = "gramian") -> MechanismFrames:
    """True-scale geometry from recorded mover positions, E and elastic coordinates.

    Parameters
    ----------
    params : ManipulatorParameters
        The simulated system (its reduced link gives the mode shapes).
    t : ndarray, shape (n,)
        Time [s].
    s : ndarray, shape (n, 2)
        Mover positions s1, s2 [m].
    E : ndarray, shape (n, 2)
        End-effector position [m] (fixes the frame angle).
    q_modal : ndarray, shape (n, n_modes), optional
        Elastic coordinates; None or zero columns: a rigid link.
    method : str
        Reduction method the coordinates belong to.

    Returns
    -------
    MechanismFrames
        J is computed from the axis, so comparing it with a recorded J checks the
        reconstruction.
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    s = np.asarray(s, dtype=float).reshape(-1, 2)
    E = np.asarray(E, dtype=float).reshape(-1, 2)
    if not (s.shape[0] == E.shape[0] == t.size):
        raise ParameterError(f"t, s and E must have the same length, got {t.size}, "
                         f"{s.shape[0]}, {E.shape[0]}")
    ll, r = params.long_link, params.rails
    n = t.size
    P1 = np.column_stack([r.center1 - s[:, 0], np.zeros(n)])
    P2 = np.column_stack([r.center2 + s[:, 1], np.zeros(n)])
    flexible = q_modal is not None and np.shape(q_modal)[-1] > 0
    if flexible:
        op = axis_operator(params, method)
        x = op.x
        local = np.broadcast_to(np.column_stack([x, np.zeros_like(x)]), (n, x.size, 2)) \
            + op.displacement(np.asarray(q_modal, dtype=float).reshape(n, -1))
    else:
        x = np.linspace(0.0, ll.length, 2)
        local = np.broadcast_to(np.column_stack([x, np.zeros_like(x)]), (n, 2, 2)).copy()
    # E is the last cross-section: its frame direction against its world direction
    dE = E - P1
    theta = np.arctan2(dE[:, 1], dE[:, 0]) - np.arctan2(local[:, -1, 1], local[:, -1, 0])
    axis = P1[:, None, :] + _rotate(theta, local)
    J = _axis_point(axis, x, ll.joint_position)
    return MechanismFrames(t, P1, P2, J, E.copy(), axis, x, theta)


def magnified_axis(frames: MechanismFrames, joint_position: float,
                   magnification: float) -> np.ndarray:
    """Axis with its deviation from the chord P1-J-E scaled, shape (n, n_x, 2) [m].

    P1, J and E stay where they are (see the module docstring).

    Parameters
    ----------
    frames : MechanismFrames
    joint_position : float
        Distance P1-J along the link [m].
    magnification : float
        Factor on the deviation (> 0; 1 is the true axis).
    """
    if not (np.isfinite(magnification) and magnification > 0):
        raise ParameterError(f"magnification = {magnification!r} must be a finite number > 0")
    x = frames.x
    L = x[-1]
    knots = np.array([0.0, joint_position, L])
    pts = np.stack([frames.P1, frames.J, frames.E], axis=1)  # (n, 3, 2)
    seg = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, 1)
    w = ((x - knots[seg]) / (knots[seg + 1] - knots[seg]))[None, :, None]
    chord = pts[:, seg] * (1 - w) + pts[:, seg + 1] * w
    return chord + magnification * (frames.axis - chord)


def stroke_limits(params: ManipulatorParameters) -> tuple[tuple[float, float],
                                                          tuple[float, float]]:
    """x ranges [m] of the two mover joints over the stroke (rail 1, rail 2).

    Parameters
    ----------
    params : ManipulatorParameters
    """
    r = params.rails
    return ((r.center1 - r.stroke, r.center1 + r.stroke),
            (r.center2 - r.stroke, r.center2 + r.stroke))


def toggle_height(params: ManipulatorParameters) -> float:
    """E_y at the toggle, -b L / a [m] (J straight below P2); the working mode lies
    between this line and the rails (E_y = 0 is the stretched pose, d = a + b).

    Parameters
    ----------
    params : ManipulatorParameters
    """
    a, b = params.long_link.joint_position, params.short_link.length
    return -b * params.long_link.length / a
