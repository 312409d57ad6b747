"""The long-link FE model against Euler-Bernoulli beam theory."""
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from lambda_exu.models.fe import build_mesh, element_matrices, in_plane_fraction
from lambda_exu.models.reduction import gauge_operator

FREE_FREE = np.array([4.730041, 7.853205, 10.995608])  # beta_n L
PINNED = np.pi * np.arange(1, 4)


def _eb(link, beta_l):
    c = np.sqrt(link.bending_stiffness / (link.density * link.thickness * link.height))
    return beta_l**2 / (2 * np.pi * link.length**2) * c


def _in_plane_freqs(mesh, K, M, embed=None, n=3):
    """Lowest non-rigid in-plane frequencies; ``embed`` maps reduced dofs to the mesh."""
    w, v = sla.eigsh(K, k=30, M=M, sigma=-1.0)
    f = np.sqrt(np.abs(w)) / (2 * np.pi)
    v = v if embed is None else embed @ v
    keep = (in_plane_fraction(mesh, v) > 0.99) & (f > 1.0)
    return np.sort(f[keep])[:n]


def test_element_rigid_modes_and_mass():
    K, M = element_matrices((0.01, 0.002, 0.01), 70e9, 0.33, 2700.0)
    # six zero-energy rigid motions, no spurious ones
    w = np.linalg.eigvalsh(K)
    assert np.sum(np.abs(w) < 1e-6 * w.max()) == 6
    ones = np.tile([1.0, 0.0, 0.0], 8)
    assert ones @ M @ ones == pytest.approx(2700.0 * 0.01 * 0.002 * 0.01)


def test_free_free_in_plane_frequencies(params):
    link = params.long_link
    mesh = build_mesh(link)
    f = _in_plane_freqs(mesh, mesh.K, mesh.M)
    # issue 2: within 1 % of Euler-Bernoulli (plain Hex8 would be ~60 % off)
    assert np.all(np.abs(f / _eb(link, FREE_FREE) - 1) < 0.01)


def test_pinned_pinned_in_plane_frequencies(params):
    link = params.long_link
    mesh = build_mesh(link)
    fixed = []
    for x in (0.0, link.length):
        line = np.flatnonzero((np.abs(mesh.nodes[:, 0] - x) < 1e-12)
                              & (np.abs(mesh.nodes[:, 1]) < 1e-12))
        fixed += list(3 * line + 1) + list(3 * line + 2)
        if x == 0.0:
            fixed += list(3 * line)
    free = np.setdiff1d(np.arange(mesh.n_dof), fixed)
    K = mesh.K[free][:, free]
    M = mesh.M[free][:, free]
    full = sp.eye(mesh.n_dof, format="csr")[:, free]

    f = _in_plane_freqs(mesh, K, M, embed=full)
    assert np.all(np.abs(f / _eb(link, PINNED) - 1) < 0.01)


def test_gauge_curvature_static_cantilever(params):
    """kappa = M / EI at the gauge for a tip-loaded cantilever (issue 2: within 2 %)."""
    link = params.long_link
    mesh = build_mesh(link)
    root = mesh.section_nodes(0.0)
    tip = mesh.section_nodes(link.length)
    free = np.setdiff1d(np.arange(mesh.n_dof), (3 * root[:, None] + np.arange(3)).ravel())
    F = 2.0
    f = np.zeros(mesh.n_dof)
    f[3 * tip + 1] = F / tip.size
    u = np.zeros(mesh.n_dof)
    u[free] = sla.spsolve(mesh.K[free][:, free].tocsc(), f[free])
    g = gauge_operator(mesh, params.gauge.position)
    kappa = (g @ u).item()
    expected = F * (link.length - params.gauge.position) / link.bending_stiffness
    assert kappa == pytest.approx(expected, rel=0.02)


def test_gauge_position_must_be_interior(params):
    mesh = build_mesh(params.long_link)
    with pytest.raises(ValueError, match="interior cross-section"):
        gauge_operator(mesh, 0.505)
