"""Elastic feedforward by stable inversion (issue 4)."""
from pathlib import Path

import exudyn as exu
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lambda_exu.cli import main
from lambda_exu.controllers.closed_loop import cached_feedforward
from lambda_exu.inversion import trajectories as tr
from lambda_exu.inversion.elastic import (InternalDynamics, InversionError,
                                          elastic_feedforward, zero_dynamics)
from lambda_exu.inversion.planar import N_RIGID, PlanarModel
from lambda_exu.inversion.replay import path_error, replay
from lambda_exu.inversion.rigid import rigid_feedforward
from lambda_exu.inversion.trajectories import TrajectoryError
from lambda_exu.models import kinematics
from lambda_exu.models.assembly import build_model
from lambda_exu.models.evaluation import SystemEvaluator
from lambda_exu.models.linear import linearize

REF = Path(__file__).parent / "reference"


@pytest.fixture(scope="module")
def planar(params):
    return PlanarModel.from_params(params)


@pytest.fixture(scope="module")
def feedforwards(params):
    # the per-process cache the closed-loop tests use too: each BVP is solved once
    return {name: (cached_feedforward(params, name, "elastic", 1e-3),
                   rigid_feedforward(params, name)) for name in tr.TRAJECTORY_NAMES}


def test_planar_equations_match_exudyn(params, planar):
    """M(z) and f(z, z') of the planar formulation against Exudyn's, 20 random states."""
    s0 = kinematics.inverse(params, (-0.7, -0.4))
    model = build_model(params, s0=(float(s0.s1), float(s0.s2)), actuation="force")
    sd = model.mbs.systemData
    ev = SystemEvaluator(model)
    ref = np.array(sd.GetODE2Coordinates(exu.ConfigurationType.Reference))
    idx = {k: np.array(sd.GetNodeLTGODE2(n)) for k, n in
           (("m1", model.mover_nodes[0]), ("m2", model.mover_nodes[1]),
            ("fr", model.frame_node), ("q", model.modal_node), ("sh", model.short_link_node))}
    b, c1, c2 = params.short_link.length, params.rails.center1, params.rails.center2
    pose = kinematics.forward(params, float(s0.s1), float(s0.s2))
    rng = np.random.default_rng(7)
    for _ in range(20):
        z = np.concatenate([[s0.s1 + 0.02 * rng.normal(), s0.s2 + 0.02 * rng.normal(),
                             pose.alpha1 + 0.05 * rng.normal(),
                             pose.alpha2 + 0.05 * rng.normal()], 0.01 * rng.normal(size=6)])
        zd = rng.normal(size=10)
        # coordinate map z -> Exudyn ODE2 coordinates (and its Jacobian G)
        q = np.zeros(ev.n)
        G = np.zeros((ev.n, 10))
        q[idx["m1"][0]], G[idx["m1"][0], 0] = -z[0], -1
        q[idx["m2"][0]], G[idx["m2"][0], 1] = z[1], 1
        q[idx["fr"][0]], G[idx["fr"][0], 0] = c1 - z[0] - ref[idx["fr"][0]], -1
        q[idx["fr"][1]] = -ref[idx["fr"][1]]
        q[idx["fr"][5]], G[idx["fr"][5], 2] = z[2] - ref[idx["fr"][5]], 1
        q[idx["q"]], G[idx["q"], 4:] = z[4:], np.eye(6)
        sh = idx["sh"]
        q[sh[0]] = c2 + z[1] + b / 2 * np.cos(z[3]) - ref[sh[0]]
        q[sh[1]] = b / 2 * np.sin(z[3]) - ref[sh[1]]
        q[sh[2]] = z[3] - ref[sh[2]]
        G[sh[0], 1], G[sh[0], 3], G[sh[1], 3], G[sh[2], 3] = \
            1, -b / 2 * np.sin(z[3]), b / 2 * np.cos(z[3]), 1
        conv = np.zeros(ev.n)  # G' z' (short-link centre)
        conv[sh[0]] = -b / 2 * zd[3] ** 2 * np.cos(z[3])
        conv[sh[1]] = -b / 2 * zd[3] ** 2 * np.sin(z[3])
        Me, fe = ev.mass_matrix(q), ev.rhs(q, G @ zd)
        M, f = planar.mass_and_forces(z, zd)
        Mz, fz = G.T @ Me @ G, G.T @ (fe - Me @ conv)
        # issue 4: 1e-8 relative
        assert np.abs(M - Mz).max() < 1e-8 * np.abs(Mz).max()
        assert np.abs(f - fz).max() < 1e-8 * np.abs(fz).max()
        sd.SetODE2Coordinates(q, configuration=exu.ConfigurationType.Current)
        E = model.mbs.GetMarkerOutput(model.markers["E"], exu.OutputVariableType.Position,
                                      configuration=exu.ConfigurationType.Current)
        assert np.abs(planar.end_effector(z) - np.asarray(E)[:2]).max() < 1e-12


def test_zero_dynamics_equal_transmission_zeros(params):
    """Two independent routes: internal dynamics of the planar inversion model and the
    transmission zeros of Exudyn's linearisation."""
    zd = zero_dynamics(params, (-0.6, -0.5))
    pose = kinematics.inverse(params, (-0.6, -0.5))
    z = linearize(params, float(pose.s1), float(pose.s2), movers="free").zeros()
    z = z[np.abs(z) < 1000]
    for ev in z:
        assert np.min(np.abs(zd.eigenvalues - ev)) < 1e-4 * abs(ev)  # FD linearisation
    assert zd.unstable.size == 3 and zd.unstable.real.min() == pytest.approx(186.4, abs=0.2)


def test_undamped_model_is_refused(params):
    undamped = PlanarModel.from_params(params, damping=0.0)
    with pytest.raises(InversionError, match="not hyperbolic.*damping"):
        elastic_feedforward(params, "line-0.5", model=undamped)


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_converged_with_diagnostics(params, planar, feedforwards, name):
    """The reported convergence, re-checked from the returned solution alone."""
    ff = feedforwards[name][0]
    bvp = ff.meta["bvp"]
    assert bvp["success"] and bvp["max_residual"] <= 1e-8 and bvp["bc_residual"] <= 1e-8
    dyn = InternalDynamics(planar, tr.get_trajectory(name))
    y = np.hstack([ff.q_e, ff.q_e_t])
    ta, tb = ff.meta["interval"]
    # the ODE: one output step of an independent high-order integration from the
    # solution lands on the solution again, at 40 times over pre-actuation, motion, BVP
    # end and tail
    errors = []
    for k in np.searchsorted(ff.t, np.linspace(ta, tb, 41)[:-1]):
        step = solve_ivp(lambda t, x: dyn.rhs(np.array([t]), x[:, None])[:, 0],
                         (ff.t[k], ff.t[k + 1]), y[k], method="DOP853", rtol=1e-13,
                         atol=1e-16)
        errors.append(np.abs(step.y[:, -1] - y[k + 1]))
    errors = np.max(errors, axis=0) / np.abs(y).max(axis=0)
    # tol 1e-8 leaves at most 1.4e-9 (q_e) and 1.7e-7 (q_e') of the largest value
    # (measured); a tol-1e-5 solution 6e-9..3.5e-8 and 6e-7..3e-6
    assert errors[:planar.n].max() < 5e-9 and errors[planar.n:].max() < 5e-7
    # the start condition: at the first output sample the state lies on the unstable
    # modes of the rest pose (measured: stable part 2e-9 of the unstable one, from the
    # bc tolerance and the nonlinear remainder; end conditions swapped would give ~1)
    lam, V = np.linalg.eig(dyn.linearise(0.0))
    c = np.linalg.solve(V, y[np.searchsorted(ff.t, ta)])
    assert np.abs(c[lam.real < 0]).max() < 1e-6 * np.abs(c[lam.real > 0]).max()


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_replay_positions_on_exudyn(params, feedforwards, name):
    ff, rigid = feedforwards[name]
    e_el = path_error(replay(params, ff), ff).max()
    e_rig = path_error(replay(params, rigid), rigid).max()
    assert e_el <= 0.01 * e_rig  # issue 4: at most 1 % of the rigid feedforward


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_replay_forces_with_weak_pd(params, feedforwards, name):
    ff, rigid = feedforwards[name]
    pd = (2000.0, 100.0)  # N/m, N s/m: ~4 Hz on a 3 kg mover, far below the link modes
    e_el = path_error(replay(params, ff, actuation="force", pd=pd), ff).max()
    e_rig = path_error(replay(params, rigid, actuation="force", pd=pd), rigid).max()
    assert e_el <= 0.05 * e_rig  # issue 4: at most 5 %


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_rest_at_both_ends_and_preactuation(planar, feedforwards, name):
    ff = feedforwards[name][0]
    ta, tb = ff.meta["interval"]
    t0, t1 = ff.meta["window"]
    for k in (np.searchsorted(ff.t, ta), np.searchsorted(ff.t, tb) - 1, -1):
        assert np.abs(ff.q_e_t[k]).max() < 1e-6 and np.abs(ff.v[k]).max() < 1e-6
    before = (ff.t > ta) & (ff.t < t0)
    # the movers and the curvature move before t0 while E rests; slow trajectories need
    # little pre-actuation, so the bound is "far above round-off" (1e-15 m) for all and
    # micrometres for the fast line
    visible = 1e-6 if name == "line-0.5" else 1e-10
    assert np.abs(ff.s[before] - ff.s[0]).max() > visible
    assert np.abs(ff.kappa[before]).max() > visible
    # ... and E, from the solution's coordinates (not the desired path), rests: the
    # servo constraint holds to round-off of the ~1 m link geometry
    z = np.hstack([ff.s, ff.alpha, ff.q_e])
    E = planar.end_effector(z)
    assert np.abs(E[before] - E[0]).max() < 1e-12
    assert np.abs(E - ff.E).max() < 1e-12
    # and the movers keep moving after the motion ends (post-actuation)
    after = ff.t > t1 + 0.1
    assert np.abs(ff.v[after]).max() > visible


def test_first_mode_coordinate(params, planar, feedforwards):
    from lambda_exu.inversion.planar import first_mode

    ff = feedforwards["line-0.5"][0]
    k = int(np.argmax(np.abs(ff.q_m)))
    fm = first_mode(planar, np.array([ff.s[k].sum()]))
    assert ff.q_m[k] == pytest.approx(fm.projection[0] @ ff.q_e[k], rel=1e-6)
    # the first mode carries most of the gauge curvature on this trajectory
    assert np.abs(fm.c_m[0] * ff.q_m[k] - ff.kappa[k]) < 0.2 * abs(ff.kappa[k])


def test_elastic_differs_from_rigid(feedforwards):
    ff, rigid = feedforwards["line-0.5"]
    s_r = np.column_stack([np.interp(ff.t, rigid.t, rigid.s[:, k]) for k in range(2)])
    assert np.abs(ff.s - s_r).max() > 1e-3  # mm-level corrections for the vibration
    assert np.abs(ff.kappa).max() > 0.01


def test_reference_line(feedforwards):
    # the reference is one BVP over the whole post-actuation: it checks the tail too
    ref = np.load(REF / "elastic_line_0p5.npz")
    ff = feedforwards["line-0.5"][0]
    bvp = ff.meta["bvp"]
    assert bvp["t_bvp"] < 0.1 < 3.0 < bvp["t_post"] and bvp["tail_error"] <= 1e-8
    np.testing.assert_allclose(ff.t[::10], ref["t"], atol=1e-12)
    # BVP tolerance 1e-8 on a cubic interpolant: 1e-8 m / 1e-7 1/m leave margin
    np.testing.assert_allclose(ff.s[::10], ref["s"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(ff.kappa[::10], ref["kappa"], rtol=0, atol=1e-7)


def test_too_fast_and_unreachable(params):
    fast = tr.line(*tr.REFERENCE_LINE, T=0.05, name="fast")
    with pytest.raises(TrajectoryError, match="exceeds the limit"):
        elastic_feedforward(params, fast)
    far = tr.line((-0.6, -0.5), (-0.3, -0.2), T=1.0, name="far")
    with pytest.raises(TrajectoryError, match="stroke"):
        elastic_feedforward(params, far)


def test_non_converged_bvp_raises_with_diagnostics(params):
    with pytest.raises(InversionError, match=r"did not converge.*nodes.*iterations.*residual"):
        elastic_feedforward(params, "line-2", max_nodes=300)


def test_cli_zero_dynamics(capsys):
    assert main(["zero-dynamics", "--point", "-0.6", "-0.5", "--json"]) == 0
    import json
    out = json.loads(capsys.readouterr().out)
    assert len(out["eigenvalues"]) == 12 and len(out["unstable"]) == 3


@pytest.mark.parametrize("point, reason", [
    ((3.0, 3.0), "E = (3, 3) m is unreachable: the working mode needs E below the rails"),
    ((-0.3, -0.05), "s1 = -0.3987 m exceeds the stroke [-0.3, 0.3] m")])
def test_zero_dynamics_names_the_point(params, point, reason):
    """A point outside the workspace is named as the point the user gave, not as the
    internal hold trajectory at t = 0 it is checked as."""
    from lambda_exu.exceptions import TrajectoryError

    with pytest.raises(TrajectoryError) as err:
        zero_dynamics(params, point)
    assert str(err.value) == f"point {point}: {reason}" + (
        " (y < 0)" if point[1] > 0 else "")


def test_internal_dynamics_jacobian(planar):
    dyn = InternalDynamics(planar, tr.get_trajectory("line-0.5"))
    rng = np.random.default_rng(3)
    t = rng.uniform(0.9, 1.6, 50)
    # rates 8x beyond the solutions' (0.13): the velocity terms must show next to the
    # stiffness
    y = rng.normal(size=(12, 50)) * np.r_[[3e-3] * 6, [1.0] * 6][:, None]
    J = dyn.jacobian(t, y)
    for j in range(12):
        # F is quadratic in the rates, so their differences are exact at any step and
        # a large one keeps round-off out
        h = np.zeros_like(y)
        h[j] = (1e-6 if j < 6 else 1e-3) * (1 + np.abs(y[j]))

        def diff(k):
            return dyn.rhs(t, y + k * h) - dyn.rhs(t, y - k * h)
        ref = (8 * diff(1) - diff(2)) / (12 * h[j])
        # the Jacobian is exact; the fourth-order differences of the reference leave
        # up to 7e-8 of the column (measured; truncation near the toggle, round-off
        # eps / h amplified by the condition of H)
        np.testing.assert_allclose(J[:, j], ref, rtol=0, atol=1e-6 * np.abs(ref).max())


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_lean_rhs_matches_general_path(planar, name):
    """The solver's right-hand side against :meth:`accelerations` (the general path
    that :meth:`evaluate` and the Jacobian use)."""
    traj = tr.get_trajectory(name)
    dyn = InternalDynamics(planar, traj)
    rng = np.random.default_rng(5)
    t = rng.uniform(-0.1, traj.t_end + 0.1, 500)
    y = rng.normal(size=(12, t.size)) * np.r_[[3e-3] * 6, [0.3] * 6][:, None]
    lean = dyn.rhs(t, y)
    ref = dyn.accelerations(dyn.pose(t, y[:6].T), y[6:].T)[1][:, N_RIGID:].T
    np.testing.assert_array_equal(lean[:6], y[6:])
    # measured 5e-11 of the largest q'': sines and cosines from the geometry instead of
    # arctan2/arcsin round differently, and 1e-15 changes of q alone move q'' by 1e-12
    np.testing.assert_allclose(lean[6:], ref, rtol=0, atol=1e-9 * np.abs(ref).max())


def test_exponential_integrator_third_order():
    from lambda_exu.inversion.elastic import _exp_integrate

    lam = np.array([-3.6 + 148j, -69 + 646j])  # the two lowest stable zeros
    w, c0 = 300.0, np.array([1.0, 0.5])
    a = 1 / (2j * (1j * w - lam))
    b = -1 / (2j * (-1j * w - lam))
    errors = []
    for h in (1e-3, 5e-4, 2.5e-4):
        t = np.arange(0, 1 + h / 2, h)
        exact = (a[:, None] * np.exp(1j * w * t) + b[:, None] * np.exp(-1j * w * t)
                 + (c0 - a - b)[:, None] * np.exp(np.outer(lam, t)))
        c = _exp_integrate(lam, h, c0.astype(complex), np.tile(np.sin(w * t), (2, 1)))
        errors.append(np.abs(c - exact).max())
    # third order: halving the step divides the error by about 8 (> 6 allows for the
    # first step's one-sided stencil)
    assert errors[0] / errors[1] > 6 and errors[1] / errors[2] > 6
    # 25 samples per period of the fast mode: well below 1e-6 of the solution (~1)
    assert errors[-1] < 1e-6


def test_bad_intervals_are_refused(params):
    with pytest.raises(ValueError, match=r"t_bvp = -0.1 s must be > 0"):
        elastic_feedforward(params, "line-2", t_bvp=-0.1)


def test_tail_far_from_rest_is_refused(planar):
    from lambda_exu.inversion.elastic import InternalDynamics, stable_tail

    traj = tr.get_trajectory("line-0.5")
    dyn = InternalDynamics(planar, traj)
    A = dyn.linearise(traj.t_end)
    lam, V = np.linalg.eig(A)
    k = np.argmin(np.abs(lam - (-3.6 + 148.3j)))  # the slow stable oscillation
    t = np.arange(1.6, 4.8, 1e-3)
    mode = np.real(V[:, k]) / np.abs(V[:6, k]).max()
    # 1e-4 in the elastic coordinates (a fast line leaves ~1e-4) converges ...
    tail = stable_tail(dyn, A, t, 1e-4 * mode, 1e-8)
    assert tail.error <= 1e-8 and np.abs(tail.y[:, -1]).max() < 1e-6
    # ... 1e-2 is far outside the nearly linear range: an error, not a wrong tail
    with pytest.raises(InversionError):
        stable_tail(dyn, A, t, 1e-2 * mode, 1e-8)


def test_other_trajectory_replays_too(params):
    # not one of the paper's three: the mesh cascade and the tail carry no tuning to them
    traj = tr.line((-0.8, -0.3), (-0.6, -0.45), 0.6, name="user-line")
    ff = elastic_feedforward(params, traj)
    rigid = rigid_feedforward(params, traj)
    assert ff.meta["bvp"]["max_residual"] <= 1e-8 and ff.meta["bvp"]["tail_error"] <= 1e-8
    e_el = path_error(replay(params, ff), ff).max()
    e_rig = path_error(replay(params, rigid), rigid).max()
    assert e_el <= 0.01 * e_rig  # the issue-4 acceptance, on a new path


def test_feedforward_does_not_depend_on_the_blas_threads(params):
    """The inversion runs with one BLAS thread whatever its caller's setting: with two,
    OpenBLAS splits products differently and the currents moved by 2e-16, which the
    rails' stick-slip grew to 0.2 mm of E in a loaded EE run (a cached feedforward of
    the main process against a sweep worker's)."""
    from threadpoolctl import threadpool_limits

    from lambda_exu.inversion.elastic import elastic_feedforward

    # only where the thread count changes the bits is there something to check
    raw = {}
    for n in (1, 2):
        with threadpool_limits(limits=n, user_api="blas"):
            raw[n] = elastic_feedforward.__wrapped__(params, "line-0.5").i
    if np.array_equal(raw[1], raw[2]):
        pytest.skip("this BLAS gives the same bits with one and two threads")
    with threadpool_limits(limits=2, user_api="blas"):
        two = elastic_feedforward(params, "line-0.5")
    with threadpool_limits(limits=1, user_api="blas"):
        one = elastic_feedforward(params, "line-0.5")
    np.testing.assert_array_equal(two.i, one.i)
    np.testing.assert_array_equal(two.s, one.s)
