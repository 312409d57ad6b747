"""Model-order reduction of the long link: Craig-Bampton, then a Gramian-based step.

Stage 1 (Craig-Bampton, Exudyn's ``FEMinterface``): interfaces at P1 (body frame, its
rigid motion removed), J and E with rigid (RBE2) cross-sections; the in-plane static
modes of J and E (u_x, u_y, phi_z each) plus in-plane fixed-interface normal modes.

Stage 2 (Gramian): the CB body, clamped at the frame, as a second-order system
M q'' + D q' + K q = B u, y = C q with inputs = in-plane forces at J and E and the inertia
loads of the frame's in-plane rigid accelerations, outputs = in-plane displacements of
J and E and the gauge curvature. Frequency-limited position Gramians (quadrature of
H(i w) = (K - w^2 M + i w D)^-1 B over [0, f_max]) are balanced and the leading
``n_elastic`` directions kept, M-orthonormalised. The final basis V_cb T is written back
to the ``FEMinterface`` so Exudyn builds the body from it.

See ``docs/reduction.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from exudyn.FEM import FEMinterface, HCBstaticModeSelection
from threadpoolctl import threadpool_limits

from ..exceptions import ParameterError
from .fe import BeamMesh, build_mesh, in_plane_fraction, rigid_fields
from .parameters import ManipulatorParameters

__all__ = ['INTERFACES', 'ReducedLink', 'gauge_operator', 'craig_bampton',
           'gramian_reduce', 'reduce_link']

INTERFACES = ("P1", "J", "E")
# RBE2 static modes per interface: (tx, ty, tz, rx, ry, rz); in-plane ones
_IN_PLANE_STATIC = (0, 1, 5)
# weighting damping ratio of the Gramian quadrature (keeps resonance peaks resolvable)
_GRAMIAN_DAMPING = 0.02


@dataclass(frozen=True)
class ReducedLink:
    """Reduced FE description of the long link, ready for ``ObjectFFRFreducedOrder``.

    Attributes
    ----------
    mesh : BeamMesh
    mass_matrix : scipy.sparse.csr_matrix
        FE mass matrix including the nominal end-effector mass [kg].
    basis : ndarray, shape (n_dof, n_modes)
        Mode basis (no rigid-body content; zero at the P1 section).
    interfaces : dict
        Node numbers of the P1, J and E cross-sections.
    gauge_row : ndarray, shape (n_modes,)
        Gauge curvature per modal coordinate [1/m per coordinate].
    method : str
        ``"gramian"`` (CB + Gramian, the default), ``"cb"`` or ``"modal"``.
    """

    mesh: BeamMesh
    mass_matrix: sp.csr_matrix
    basis: np.ndarray
    interfaces: dict
    gauge_row: np.ndarray
    method: str

    @property
    def n_modes(self) -> int:
        return self.basis.shape[1]

    def reduced_matrices(self, mass_matrix: sp.spmatrix | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Reduced (M, K) in the basis, optionally with another FE mass matrix."""
        M = self.mass_matrix if mass_matrix is None else mass_matrix
        V = self.basis
        return V.T @ (M @ V), V.T @ (self.mesh.K @ V)

    def fem_interface(self, mass_matrix: sp.spmatrix | None = None) -> FEMinterface:
        """A fresh Exudyn ``FEMinterface`` holding mesh, matrices, node sets and basis."""
        fem = _fem_interface(self.mesh, self.mass_matrix if mass_matrix is None
                             else mass_matrix, self.interfaces)
        fem.modeBasis = {"matrix": self.basis, "type": "HCBmodes"}
        return fem


def _fem_interface(mesh: BeamMesh, M: sp.spmatrix, interfaces: dict) -> FEMinterface:
    fem = FEMinterface()
    fem.nodes = {"Position": mesh.nodes}
    fem.elements = [{"Name": "longLink", "Hex8": mesh.elements}]
    fem.massMatrix = sp.csr_matrix(M)
    fem.stiffnessMatrix = mesh.K
    fem.nodeSets = [{"Name": name, "NodeNumbers": nodes,
                     "NodeWeights": np.full(nodes.size, 1.0 / nodes.size),
                     "type": "boundary"} for name, nodes in interfaces.items()]
    fem.surface = [dict(face) for face in mesh.surface]
    return fem


def gauge_operator(mesh: BeamMesh, x: float) -> sp.csr_matrix:
    """Row operator: nodal displacements -> bending curvature at axial position ``x``.

    kappa = (eps(-c) - eps(+c)) / (2 c) with eps the axial strain of the surface fibres
    y = +-c, each a central difference over the neighbouring cross-sections, averaged
    over the height. Convention eps = -kappa y: kappa > 0 bends the link
    counter-clockwise (towards +y) and compresses the +y face.
    """
    xs = np.unique(mesh.nodes[:, 0])
    i = int(np.argmin(np.abs(xs - x)))
    if abs(xs[i] - x) > 1e-9 or i == 0 or i == xs.size - 1:
        raise ParameterError(f"gauge position {x} m must be an interior cross-section of "
                             "the mesh")
    h = xs[i + 1] - xs[i - 1]
    c = mesh.nodes[:, 1].max()
    row = np.zeros(mesh.n_dof)
    for y, sign in ((c, -1.0), (-c, 1.0)):
        for xk, dsign in ((xs[i + 1], 1.0), (xs[i - 1], -1.0)):
            nodes = np.flatnonzero((np.abs(mesh.nodes[:, 0] - xk) < 1e-9)
                                   & (np.abs(mesh.nodes[:, 1] - y) < 1e-12))
            row[3 * nodes] += sign * dsign / (h * 2 * c * nodes.size)
    return sp.csr_matrix(row)


def _interface_operator(mesh: BeamMesh, nodes: np.ndarray) -> np.ndarray:
    """(2, n_dof): mean in-plane displacement of a cross-section."""
    C = np.zeros((2, mesh.n_dof))
    for k in range(2):
        C[k, 3 * nodes + k] = 1.0 / nodes.size
    return C


def craig_bampton(mesh: BeamMesh, M: sp.spmatrix, interfaces: dict,
                  n_fixed_interface: int) -> np.ndarray:
    """In-plane Craig-Bampton basis (6 static + ``n_fixed_interface`` normal modes).

    Exudyn's ``ComputeHurtyCraigBamptonModes`` provides the RBE2 static modes; the
    fixed-interface modes are solved here with a fixed ARPACK start vector, so the
    basis is bit-reproducible across processes (ARPACK's own random start vector
    changes the modes at the 1e-9 level from one call to the next).
    """
    fem = _fem_interface(mesh, M, interfaces)
    fem.ComputeHurtyCraigBamptonModes(
        boundaryNodesList=[interfaces[n] for n in INTERFACES], nEigenModes=0,
        computationMode=HCBstaticModeSelection.RBE2, excludeRigidBodyMotion=True)
    V = fem.modeBasis["matrix"]
    static = np.array([6 * b + k for b in range(2) for k in _IN_PLANE_STATIC])
    boundary = np.concatenate([interfaces[n] for n in INTERFACES])
    dof_b = (3 * boundary[:, None] + np.arange(3)).ravel()
    dof_i = np.setdiff1d(np.arange(mesh.n_dof), dof_b)
    Kii = mesh.K[dof_i][:, dof_i].tocsc()
    Mii = sp.csr_matrix(M)[dof_i][:, dof_i].tocsc()
    n_try = 3 * n_fixed_interface + 6
    while True:
        w, X = spla.eigsh(Kii, k=n_try, M=Mii, sigma=0.0, v0=np.ones(dof_i.size))
        eig = np.zeros((mesh.n_dof, n_try))
        eig[dof_i] = X[:, np.argsort(w)]
        in_plane = np.flatnonzero(in_plane_fraction(mesh, eig) > 0.99)
        if in_plane.size >= n_fixed_interface or n_try > 400:
            break
        n_try *= 2
    if in_plane.size < n_fixed_interface:
        raise RuntimeError(f"only {in_plane.size} in-plane fixed-interface modes found, "
                           f"{n_fixed_interface} requested")
    return _fix_signs(mesh, np.hstack([V[:, static], eig[:, in_plane[:n_fixed_interface]]]))


def _position_gramian(Mr, Kr, Dr, B, f_max, n_q):
    """Frequency-limited position Gramian int_0^W Re(H H^H) dw, Gauss-Legendre."""
    x, w = np.polynomial.legendre.leggauss(n_q)
    om = (x + 1) * np.pi * f_max
    wq = w * np.pi * f_max
    A = Kr[None] - om[:, None, None] ** 2 * Mr[None] + 1j * om[:, None, None] * Dr[None]
    H = np.linalg.solve(A, np.broadcast_to(B, (n_q,) + B.shape))
    return np.einsum("k,kij,klj->il", wq, H, H.conj()).real


def gramian_reduce(Mr: np.ndarray, Kr: np.ndarray, B: np.ndarray, C: np.ndarray,
                   n: int, f_max: float, n_quadrature: int) -> np.ndarray:
    """Balanced truncation of a second-order model on position Gramians.

    Returns T (m x n), M-orthonormal, spanning the n leading balanced directions;
    raises ParameterError for more directions than the Gramians resolve.
    """
    w, V = sla.eigh(Kr, Mr)
    Dr = Mr @ V @ np.diag(2 * _GRAMIAN_DAMPING * np.sqrt(np.abs(w))) @ V.T @ Mr
    P = _position_gramian(Mr, Kr, Dr, B, f_max, n_quadrature)
    Q = _position_gramian(Mr, Kr, Dr, C.T, f_max, n_quadrature)
    Lp = _psd_factor(P)
    Lq = _psd_factor(Q)
    U, s, Wt = np.linalg.svd(Lq.T @ Lp)
    if n > s.size:  # slicing would return fewer columns without a word
        raise ParameterError(f"the Gramians resolve {s.size} balanced directions; "
                             f"allowed: 1..{s.size}")
    T = Lp @ Wt[:n].T / np.sqrt(s[:n])
    # M-orthonormalise; the span is what matters to the FFRF body
    Lm = np.linalg.cholesky(T.T @ Mr @ T)
    T = T @ np.linalg.inv(Lm).T
    # order by frequency (modal coordinates of the reduced clamped body)
    w, Y = sla.eigh(T.T @ Kr @ T, T.T @ Mr @ T)
    return T @ Y


def _psd_factor(P: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    keep = w > w.max() * 1e-14
    return V[:, keep] * np.sqrt(w[keep])


def _fix_signs(mesh: BeamMesh, V: np.ndarray) -> np.ndarray:
    """Make the sign of every column deterministic (eigen-solvers return either sign):
    positive x-weighted sum of u_y (bending), else of u_x (axial)."""
    x = mesh.nodes[:, 0]
    w_y = V[1::3].T @ x
    w_x = V[0::3].T @ (1.0 + x)
    key = np.where(np.abs(w_y) > 1e-8 * np.abs(V).max(axis=0), w_y, w_x)
    return V * np.where(key < 0, -1.0, 1.0)


def reduce_link(params: ManipulatorParameters, method: str = "gramian",
                n_fixed_interface: int | None = None) -> ReducedLink:
    """Reduced long link for a parameter set (cached).

    Parameters
    ----------
    params : ManipulatorParameters
    method : {"gramian", "cb", "modal"}
        ``"gramian"``: CB + Gramian to ``params.reduction.n_elastic`` coordinates (the
        paper's reduction); ``"cb"``: the CB basis itself; ``"modal"``: the lowest
        ``n_elastic`` CB-model modes of the clamped body (comparison only, not static
        complete).
    n_fixed_interface : int, optional
        Override ``params.reduction.n_fixed_interface`` (e.g. a 20+-mode CB reference).
    """
    if method not in ("gramian", "cb", "modal"):
        raise ParameterError(f"method = {method!r}; allowed: 'gramian', 'cb', 'modal'")
    if n_fixed_interface is None:
        n_fixed_interface = params.reduction.n_fixed_interface
    return _reduce_link(params, method, int(n_fixed_interface))


@lru_cache(maxsize=8)
@threadpool_limits.wrap(limits=1)  # reproducible round-off, see build_model
def _reduce_link(params: ManipulatorParameters, method: str,
                 n_fixed_interface: int) -> ReducedLink:
    red = params.reduction
    link = params.long_link
    mesh = build_mesh(link)
    M = mesh.with_point_masses([(link.length, params.end_effector.mass)])
    xs = {"P1": 0.0, "J": link.joint_position, "E": link.length}
    interfaces = {n: mesh.section_nodes(xs[n]) for n in INTERFACES}
    Vcb = craig_bampton(mesh, M, interfaces, n_fixed_interface)
    Mr, Kr = Vcb.T @ (M @ Vcb), Vcb.T @ (mesh.K @ Vcb)
    g = gauge_operator(mesh, params.gauge.position)
    if method == "cb":
        basis = Vcb
    elif method == "modal":
        if red.n_elastic > Vcb.shape[1]:
            raise ParameterError(f"Reduction.n_elastic = {red.n_elastic} exceeds the "
                                 f"Craig-Bampton basis of {Vcb.shape[1]} coordinates "
                                 f"(n_fixed_interface = {n_fixed_interface}); allowed: "
                                 f"1..{Vcb.shape[1]}")
        w, Y = sla.eigh(Kr, Mr)
        basis = Vcb @ Y[:, :red.n_elastic]
    else:
        B = np.hstack([Vcb.T @ _interface_operator(mesh, interfaces[n]).T for n in ("J", "E")]
                      + [Vcb.T @ (M @ rigid_fields(mesh))])
        C = np.vstack([_interface_operator(mesh, interfaces[n]) @ Vcb for n in ("J", "E")]
                      + [link.length**2 * (g @ Vcb)])
        try:
            T = gramian_reduce(Mr, Kr, B, C, red.n_elastic, red.f_max, red.n_quadrature)
        except ParameterError as err:
            raise ParameterError(f"Reduction.n_elastic = {red.n_elastic}: {err} "
                                 f"(n_fixed_interface = {n_fixed_interface})") from None
        basis = Vcb @ T
    basis = _fix_signs(mesh, basis)
    gauge_row = np.asarray(g @ basis).ravel()
    return ReducedLink(mesh, M, basis, interfaces, gauge_row, method)
