"""Linear analysis of the assembled manipulator at a rest pose.

The Exudyn model is linearised with ``ComputeLinearizedSystem`` and projected into the
nullspace N of the constraint Jacobian (minimal coordinates). Inputs are the two mover
forces (along s1, s2), outputs the end-effector position and the gauge curvature.
Transmission zeros are computed from the descriptor pencil with QZ, never through an
explicit inverse mass matrix (C M^-1 B is nearly zero for fine models).
"""

from __future__ import annotations

from dataclasses import dataclass

import exudyn as exu
import numpy as np
import scipy.linalg as sla

from ..exceptions import KinematicsError, ParameterError
from .parameters import ManipulatorParameters

__all__ = ['LinearSystem', 'linearize_model', 'mover_mass_matrix', 'SINGULAR_FREQUENCY', 'linearize',
           'locked_frequencies', 'feasible_sum_range', 'frequencies_over_stroke']


@dataclass(frozen=True)
class LinearSystem:
    """Projected second-order model M x'' + D x' + K x = B u, y = C x.

    Attributes
    ----------
    M, K, D : ndarray, shape (n, n)
    B : ndarray, shape (n, 2)
        Mover forces along s1, s2 [N].
    C_E : ndarray, shape (2, n)
        End-effector position (x, y) [m].
    C_kappa : ndarray, shape (1, n)
        Gauge curvature [1/m].
    N : ndarray, shape (n_ode2, n)
        Nullspace basis: ODE2 coordinates = N x.
    """

    M: np.ndarray
    K: np.ndarray
    D: np.ndarray
    B: np.ndarray
    C_E: np.ndarray
    C_kappa: np.ndarray
    N: np.ndarray

    def frequencies(self, n: int | None = None) -> np.ndarray:
        """Undamped eigenfrequencies [Hz], ascending (rigid modes included as ~0).

        Parameters
        ----------
        n : int, optional
            How many, from the lowest (1 to the model's coordinates); default all.
        """
        size = self.M.shape[0]
        if n is not None and not (isinstance(n, (int, np.integer)) and 1 <= n <= size):
            raise ParameterError(f"n = {n!r} frequencies; allowed: 1..{size}, the "
                                 "linearised model's coordinates")
        w = sla.eigh(self.K, self.M, eigvals_only=True)
        f = np.sqrt(np.abs(w)) / (2 * np.pi)
        return f if n is None else f[:n]

    def modes(self) -> tuple[np.ndarray, np.ndarray]:
        """Undamped frequencies [Hz] and mode shapes in ODE2 coordinates (columns)."""
        w, X = sla.eigh(self.K, self.M)
        return np.sqrt(np.abs(w)) / (2 * np.pi), self.N @ X

    def poles(self) -> np.ndarray:
        """Eigenvalues of the damped system [1/s]."""
        n = self.M.shape[0]
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-self.K, -self.D]])
        E = sla.block_diag(np.eye(n), self.M)
        return sla.eig(A, E, right=False)

    def zeros(self, outputs: str = "E") -> np.ndarray:
        """Finite transmission zeros [1/s] from the mover forces to ``outputs``, sorted
        by modulus.

        Parameters
        ----------
        outputs : {"E"}
            End-effector x, y (the only output implemented).
        """
        if outputs != "E":
            raise ParameterError(f"outputs = {outputs!r}; allowed: 'E'")
        n, m = self.M.shape[0], self.B.shape[1]
        A = np.block([[np.zeros((n, n)), np.eye(n), np.zeros((n, m))],
                      [-self.K, -self.D, self.B],
                      [self.C_E, np.zeros((m, n)), np.zeros((m, m))]])
        E = sla.block_diag(np.eye(n), self.M, np.zeros((m, m)))
        z = sla.eig(A, E, right=False)
        z = z[np.isfinite(z) & (np.abs(z) < 1e9)]
        return z[np.argsort(np.abs(z))]

    def static_compliance(self) -> np.ndarray:
        """E displacement per force at E, 2 x 2 [m/N] (requires locked movers)."""
        return self.C_E @ np.linalg.solve(self.K, self.C_E.T)


def _position_jacobian(mbs: exu.MainSystem, marker: int, q0: np.ndarray,
                       h: float = 1e-6) -> np.ndarray:
    """d(marker position x, y)/d(ODE2 coordinates) by central differences."""
    sd = mbs.systemData
    cfg = exu.ConfigurationType.Current
    J = np.zeros((2, q0.size))
    for i in range(q0.size):
        for sign in (1.0, -1.0):
            q = q0.copy()
            q[i] += sign * h
            sd.SetODE2Coordinates(q, configuration=cfg)
            p = mbs.GetMarkerOutput(marker, exu.OutputVariableType.Position,
                                    configuration=cfg)
            J[:, i] += sign * np.asarray(p[:2]) / (2 * h)
    sd.SetODE2Coordinates(q0, configuration=cfg)
    return J


def linearize_model(model) -> LinearSystem:
    """Linearise an assembled :class:`~lambda_exu.models.assembly.Model` at its
    initial state (movers locked in position actuation, free in force actuation)."""
    mbs = model.mbs
    sd = mbs.systemData
    q0 = np.asarray(sd.GetODE2Coordinates(configuration=exu.ConfigurationType.Initial))
    sd.SetODE2Coordinates(q0, configuration=exu.ConfigurationType.Current)
    M, K, D, _, N = mbs.ComputeLinearizedSystem(projectIntoConstraintNullspace=True,
                                                returnConstraintNullspace=True)
    N = np.asarray(N).T if np.shape(N)[0] != q0.size else np.asarray(N)
    Bq = np.zeros((q0.size, 2))
    i1, i2 = model.mover_indices
    Bq[i1, 0], Bq[i2, 1] = -1.0, 1.0  # force along s1 acts towards -x
    JE = _position_jacobian(mbs, model.markers["E"], q0)
    Ck = np.zeros((1, q0.size))
    if model.modal_node is not None:
        idx = np.asarray(sd.GetNodeLTGODE2(model.modal_node))
        Ck[0, idx] = model.reduced.gauge_row
    # stiffness from Exudyn is the Jacobian of the residual: symmetrise round-off
    M, K, D = (0.5 * (X + X.T) for X in (np.asarray(M), np.asarray(K), np.asarray(D)))
    return LinearSystem(M, K, D, N.T @ Bq, JE @ N, Ck @ N, N)


def mover_mass_matrix(model) -> np.ndarray:
    """Mass matrix of an assembled model in the mover coordinates (s1, s2) for
    rigid-body motion of the mechanism (elastic coordinates held at zero) [kg]:
    T^T M T on the constraint nullspace, T mapping (s1', s2') to the minimal velocities.

    Parameters
    ----------
    model : Model
        From :func:`~lambda_exu.models.assembly.build_model` (force actuation, so that
        the movers are free).
    """
    lin = linearize_model(model)
    i1, i2 = model.mover_indices
    rows = [lin.N[i1], lin.N[i2]]
    rhs = [[-1.0, 0.0], [0.0, 1.0]]  # drive coordinates x1 = -s1, x2 = s2
    if model.modal_node is not None:
        rows += list(lin.N[model.modal_indices])
        rhs += [[0.0, 0.0]] * model.modal_indices.size
    T = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
    return T.T @ lin.M @ T


#: a locked-mover mode below this frequency marks a singular (stretched/folded) pose [Hz]
SINGULAR_FREQUENCY = 1e-2


def linearize(params: ManipulatorParameters, s1: float, s2: float, *,
              movers: str = "locked", **build_kw) -> LinearSystem:
    """Linear model at the rest pose (s1, s2) [m].

    Parameters
    ----------
    params : ManipulatorParameters
        The model.
    s1, s2 : float
        Mover positions [m].
    movers : {"locked", "free"}
        Locked: drive coordinates constrained; free: mover forces are the inputs.
    **build_kw
        Passed to :func:`~lambda_exu.models.assembly.build_model` (``method``, ``load``,
        ``damping``, ``reduced``, ``flexible`` ...).

    Raises
    ------
    KinematicsError
        A pose outside the workspace, or a singular (stretched or folded) one, which
        shows as a zero-frequency mode with the movers locked.
    """
    from .assembly import build_model

    if movers not in ("locked", "free"):
        raise ParameterError(f"movers = {movers!r}; allowed: 'locked', 'free'")
    model = build_model(params, s0=(s1, s2),
                        actuation="position" if movers == "locked" else "force",
                        sensors=False, **build_kw)
    lin = linearize_model(model)
    if movers == "locked":
        # with both movers locked the linkage is a rigid triangle: a mode of (almost)
        # zero frequency only appears where the loop is stretched or folded, where the
        # triangle degenerates and J moves freely to first order
        f1 = lin.frequencies(1)[0]
        if not f1 > SINGULAR_FREQUENCY:
            raise KinematicsError(
                f"pose s1 = {s1:g} m, s2 = {s2:g} m (s1 + s2 = {s1 + s2:g} m) is "
                f"singular: a {f1:.3g} Hz mode with both movers locked means the loop is "
                "stretched or folded there; allowed: s1 + s2 inside the range of "
                "feasible_sum_range(params)")
    return lin


def locked_frequencies(params: ManipulatorParameters, s1: float, s2: float,
                       n: int = 6, **build_kw) -> np.ndarray:
    """Lowest ``n`` eigenfrequencies [Hz] with both movers locked at (s1, s2)."""
    return linearize(params, s1, s2, movers="locked", **build_kw).frequencies(n)


def feasible_sum_range(params: ManipulatorParameters, margin: float = 0.005
                       ) -> tuple[float, float]:
    """Range of s1 + s2 [m] over which the loop closes inside the stroke, shrunk by
    ``margin`` at the stretched/folded ends."""
    r = params.rails
    a, b = params.long_link.joint_position, params.short_link.length
    span = r.center1 - r.center2
    lo = max(-2 * r.stroke, span - (a + b) + margin)
    hi = min(2 * r.stroke, span - abs(a - b) - margin)
    return lo, hi


def frequencies_over_stroke(params: ManipulatorParameters, sums: np.ndarray,
                            n: int = 3, **build_kw) -> np.ndarray:
    """Locked-mover frequencies [Hz], shape (len(sums), n), over s1 + s2 [m]
    (movers placed symmetrically, s1 = s2; the shape depends on the sum only)."""
    return np.array([locked_frequencies(params, s / 2, s / 2, n=n, **build_kw)
                     for s in np.asarray(sums, dtype=float)])


def free_frequencies_over_stroke(params: ManipulatorParameters, sums: np.ndarray,
                                 n: int = 3, **build_kw) -> np.ndarray:
    """Lowest ``n`` elastic frequencies [Hz] with both movers free, shape
    (len(sums), n), over s1 + s2 [m] (s1 = s2; the shape depends on the sum only).

    Free movers add the mechanism's two rigid-body modes (0 Hz, motion along the
    rails); they are dropped.

    Raises
    ------
    RuntimeError
        If the two lowest frequencies are not rigid-body modes (below 0.01 Hz).
    """
    out = []
    for s in np.asarray(sums, dtype=float):
        f = linearize(params, s / 2, s / 2, movers="free", **build_kw).frequencies(n + 2)
        if np.any(f[:2] > 0.01):
            raise RuntimeError(f"free movers at s1 + s2 = {s:.4g} m: the two lowest "
                               f"frequencies {f[:2]} Hz are not rigid-body modes")
        out.append(f[2:])
    return np.array(out)
