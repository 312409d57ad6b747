"""Linear finite-element model of the long link (structured hexahedral mesh).

Plain trilinear bricks lock in bending (a thin bar comes out about 60 % too stiff), so
the element is the eight-node brick enriched with the nine Wilson incompatible modes
(1 - xi^2, 1 - eta^2, 1 - zeta^2 per displacement component), statically condensed.
On a structured mesh every brick is identical: one element matrix is computed and
scattered with :mod:`scipy.sparse`.

Local frame of the link: x along the axis from P1 (x = 0) to E (x = L), y in the plane of
motion (bending thickness), z out of plane (height). The mesh is centred on y = z = 0.
Degrees of freedom are node-wise (u_x, u_y, u_z).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
import scipy.sparse as sp

from ..exceptions import ParameterError
from .parameters import LongLink, ManipulatorParameters

__all__ = ['element_matrices', 'BeamMesh', 'build_mesh', 'in_plane_fraction',
           'rigid_fields', 'planar_rigid_inertia', 'rigid_link_inertia']

# corner order of the Hex8 element used by Exudyn's FEMinterface (bottom face, top face)
_CORNERS = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                     [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=float)
_GAUSS = np.array([-1.0, 1.0]) / np.sqrt(3.0)


def _elasticity(E: float, nu: float) -> np.ndarray:
    """Isotropic 6x6 elasticity matrix, Voigt order (xx, yy, zz, yz, xz, xy)."""
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    mu = E / (2 * (1 + nu))
    D = np.zeros((6, 6))
    D[:3, :3] = lam
    D[np.arange(3), np.arange(3)] += 2 * mu
    D[np.arange(3, 6), np.arange(3, 6)] = mu
    return D


def _strain_operator(dN: np.ndarray) -> np.ndarray:
    """B (6 x 3n) from shape-function gradients dN (n x 3), node-wise dof order."""
    n = dN.shape[0]
    B = np.zeros((6, 3 * n))
    B[0, 0::3], B[1, 1::3], B[2, 2::3] = dN[:, 0], dN[:, 1], dN[:, 2]
    B[3, 1::3], B[3, 2::3] = dN[:, 2], dN[:, 1]
    B[4, 0::3], B[4, 2::3] = dN[:, 2], dN[:, 0]
    B[5, 0::3], B[5, 1::3] = dN[:, 1], dN[:, 0]
    return B


def _gradients(xi: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shape functions, their x-gradients and those of the incompatible modes at xi."""
    c = _CORNERS
    f = 1 + c * xi  # (8, 3)
    N = np.prod(f, axis=1) / 8
    dN = np.empty((8, 3))
    for k in range(3):
        others = [m for m in range(3) if m != k]
        dN[:, k] = c[:, k] * f[:, others[0]] * f[:, others[1]] / 8 * (2 / h[k])
    # incompatible modes P_k = 1 - xi_k^2 depend on one coordinate each
    dP = np.diag(-2 * xi * (2 / h))
    return N, dN, dP


def element_matrices(h: tuple[float, float, float], E: float, nu: float,
                     rho: float) -> tuple[np.ndarray, np.ndarray]:
    """Condensed stiffness and consistent mass of one rectangular brick.

    Parameters
    ----------
    h : tuple of float
        Edge lengths (hx, hy, hz) [m].
    E, nu, rho : float
        Young's modulus [Pa], Poisson's ratio [-], density [kg/m^3].

    Returns
    -------
    K, M : ndarray, shape (24, 24)
    """
    h = np.asarray(h, dtype=float)
    D = _elasticity(E, nu)
    detJ = np.prod(h) / 8
    Kuu, Kua, Kaa = np.zeros((24, 24)), np.zeros((24, 9)), np.zeros((9, 9))
    M = np.zeros((24, 24))
    for gx in _GAUSS:
        for gy in _GAUSS:
            for gz in _GAUSS:
                N, dN, dP = _gradients(np.array([gx, gy, gz]), h)
                Bu, Ba = _strain_operator(dN), _strain_operator(dP)
                Kuu += Bu.T @ D @ Bu * detJ
                Kua += Bu.T @ D @ Ba * detJ
                Kaa += Ba.T @ D @ Ba * detJ
                Nm = np.kron(N, np.eye(3))
                M += rho * Nm.T @ Nm * detJ
    K = Kuu - Kua @ np.linalg.solve(Kaa, Kua.T)
    return 0.5 * (K + K.T), M


@dataclass(frozen=True)
class BeamMesh:
    """Structured hexahedral mesh of the long link with assembled matrices.

    Attributes
    ----------
    nodes : ndarray, shape (n_nodes, 3)
        Reference positions in the link frame [m].
    elements : ndarray, shape (n_elements, 8)
        Hex8 connectivity.
    K, M : scipy.sparse.csr_matrix
        Stiffness [N/m] and mass [kg] matrices, node-wise dof order.
    shape : tuple of int
        Nodes along (x, y, z).
    """

    nodes: np.ndarray
    elements: np.ndarray
    K: sp.csr_matrix
    M: sp.csr_matrix
    shape: tuple[int, int, int]

    @property
    def n_dof(self) -> int:
        return 3 * self.nodes.shape[0]

    @cached_property
    def surface(self) -> list:
        """Surface faces in the format of Exudyn's ``FEMinterface.surface`` (for the
        body's drawing), extracted once per mesh: it takes 0.4 s, a quarter of a
        closed-loop run, and depends on nothing else."""
        from exudyn.FEM import FEMinterface

        fem = FEMinterface()
        fem.nodes = {"Position": self.nodes}
        fem.elements = [{"Name": "longLink", "Hex8": self.elements}]
        fem.VolumeToSurfaceElements()
        return fem.surface

    def section_nodes(self, x: float) -> np.ndarray:
        """Nodes of the cross-section at axial position ``x`` [m] (must be a grid plane)."""
        idx = np.flatnonzero(np.abs(self.nodes[:, 0] - x) < 1e-9)
        if idx.size == 0:
            raise ParameterError(f"x = {x} m is not a cross-section of the mesh")
        return idx

    def midplane_nodes(self) -> np.ndarray:
        """Nodes on z = 0 (used to classify in-plane modes)."""
        return np.flatnonzero(np.abs(self.nodes[:, 2]) < 1e-12)

    def with_point_masses(self, masses: list[tuple[float, float]],
                          base: sp.spmatrix | None = None) -> sp.csr_matrix:
        """Mass matrix with point masses spread evenly over cross-sections.

        Parameters
        ----------
        masses : list of (x, m)
            Axial position [m] (a mesh cross-section) and mass [kg] of each point mass.
        base : sparse matrix, optional
            Matrix to add to; default the bar's own mass matrix.
        """
        diag = np.zeros(self.n_dof)
        for x, m in masses:
            nodes = self.section_nodes(x)
            for c in range(3):
                diag[3 * nodes + c] += m / nodes.size
        return ((self.M if base is None else base) + sp.diags(diag)).tocsr()


@lru_cache(maxsize=4)
def build_mesh(link: LongLink) -> BeamMesh:
    """Mesh the long link and assemble K and M (cached per parameter set)."""
    nx, ny, nz = link.n_length, link.n_thickness, link.n_height
    h = (link.length / nx, link.thickness / ny, link.height / nz)
    Ke, Me = element_matrices(h, link.youngs_modulus, link.poissons_ratio, link.density)
    xs = np.linspace(0.0, link.length, nx + 1)
    ys = np.linspace(-link.thickness / 2, link.thickness / 2, ny + 1)
    zs = np.linspace(-link.height / 2, link.height / 2, nz + 1)
    X, Y, Z = np.meshgrid(xs, ys, zs, indexing="ij")
    nodes = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    shape = (nx + 1, ny + 1, nz + 1)

    def nid(i, j, k):
        return (i * shape[1] + j) * shape[2] + k

    I, Jg, Kg = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    I, Jg, Kg = I.ravel(), Jg.ravel(), Kg.ravel()
    offs = ((_CORNERS + 1) / 2).astype(int)
    elements = np.column_stack([nid(I + o[0], Jg + o[1], Kg + o[2]) for o in offs])
    dofs = (3 * elements[:, :, None] + np.arange(3)).reshape(len(elements), 24)
    rows = np.repeat(dofs, 24, axis=1).ravel()
    cols = np.tile(dofs, (1, 24)).ravel()
    n = 3 * nodes.shape[0]
    K = sp.csr_matrix((np.tile(Ke.ravel(), len(elements)), (rows, cols)), shape=(n, n))
    M = sp.csr_matrix((np.tile(Me.ravel(), len(elements)), (rows, cols)), shape=(n, n))
    return BeamMesh(nodes, elements, K, M, shape)


def in_plane_fraction(mesh: BeamMesh, modes: np.ndarray) -> np.ndarray:
    """Share of the mid-plane motion that lies in the x-y plane, per mode column.

    In-plane modes have u_z = 0 on z = 0 (u_z elsewhere is Poisson contraction).
    """
    mid = mesh.midplane_nodes()
    uxy = np.concatenate([modes[3 * mid], modes[3 * mid + 1]])
    uz = modes[3 * mid + 2]
    nxy = np.sum(uxy**2, axis=0)
    return nxy / (nxy + np.sum(uz**2, axis=0))


def rigid_fields(mesh: BeamMesh) -> np.ndarray:
    """In-plane rigid displacement fields about the frame origin (x, y, rotation z)."""
    R = np.zeros((mesh.n_dof, 3))
    R[0::3, 0] = 1.0
    R[1::3, 1] = 1.0
    R[0::3, 2] = -mesh.nodes[:, 1]
    R[1::3, 2] = mesh.nodes[:, 0]
    return R


def planar_rigid_inertia(mesh: BeamMesh, M: sp.spmatrix) -> tuple[float, float, float]:
    """Mass [kg], centre-of-mass distance from P1 along x [m] and inertia about P1
    [kg m^2] of the link treated as rigid, from the FE mass matrix."""
    R = rigid_fields(mesh)
    MR = R.T @ (M @ R)
    m = MR[0, 0]
    return float(m), float(MR[1, 2] / m), float(MR[2, 2])


@lru_cache(maxsize=16)
def rigid_link_inertia(params: ManipulatorParameters, load_mass: float = 0.0
                       ) -> tuple[float, float, float]:
    """Planar mass properties of the long link with the end-effector mass (and an extra
    load of ``load_mass`` kg) treated as one rigid body: mass [kg], centre-of-mass
    distance from P1 [m], inertia about P1 [kg m^2]. Same FE mass as the flexible body."""
    link = params.long_link
    mesh = build_mesh(link)
    masses = [(link.length, params.end_effector.mass)]
    if load_mass > 0:
        masses.append((params.extra_load.position, load_mass))
    return planar_rigid_inertia(mesh, mesh.with_point_masses(masses))
