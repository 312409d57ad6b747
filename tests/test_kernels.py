"""The per-sample kernels of estimator and EE controller: compiled (numba, the ``fast``
extra) and Python give the same numbers, and the Python source is what the closed loop
runs without numba."""

import numpy as np
import pytest

from lambda_exu import _jit
from lambda_exu.controllers import ee_feedback
from lambda_exu.estimation import filter as ekf
from lambda_exu.estimation import model
from lambda_exu.inversion.cache import cached_feedforward
from lambda_exu.models.sensors import StrainGaugeBridge

# compiled against Python: the same operations in another order (BLAS blocking,
# numpy's Cholesky check and LU solve against LAPACK's Cholesky solve) differ by
# round-off, 1e-13 relative measured; the covariances span 1e-15..1
RTOL, ATOL = 1e-9, 1e-18


@pytest.fixture(scope="module", params=[None, "accelerometer"])
def estimator(request, params):
    """An estimator after 50 synthetic samples at the start pose (3 measurement
    channels, or 5 with an accelerometer): realistic x, P, transition and chord."""
    from lambda_exu.models.parameters import Accelerometer
    ff = cached_feedforward(params, "line-0.5", "elastic", params.drive.sample_time)
    h = params.drive.sample_time
    acc = None if request.param is None else Accelerometer()
    est = ekf.EndEffectorEstimator(params, ff, h, accelerometer=acc)
    s0 = (float(ff.s[0, 0]), float(ff.s[0, 1]))
    for k in range(50):
        est.update(k * h, s0, 1e-4, (0.0, 0.0), None if acc is None else (0.0, 0.0))
    return est


def python(fn):
    """The Python source of a kernel (itself without numba)."""
    return getattr(fn, "py_func", fn)


def sample_args(est, consider, dt=None):
    """Arguments of one filter sample: the measurement a little off the prediction;
    the transition over ``dt`` (default the sample time)."""
    H = est.H if est.accelerometer is None else est.Hm
    y = H @ est.x + 1e-6 * np.arange(1, H.shape[0] + 1)
    Phi, GB, c, Qd = (est.Phi, est.GB, est.c, est.Qd) if dt is None else est._transition(dt)
    return (est.x, est.P, Phi, GB, c, Qd, np.array([1.5, -0.5]), True, y, H, est.R,
            consider, est.layout.mass)


def assert_same(a, b):
    for u, v in zip(a, b):
        np.testing.assert_allclose(u, v, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("consider", [True, False])
@pytest.mark.parametrize("dt", [None, 0.7e-3])
def test_kalman_sample_compiled_equals_python(estimator, consider, dt, monkeypatch):
    args = sample_args(estimator, consider, dt)
    out = ekf._kalman_sample(*args)
    assert_same(out, python(ekf._kalman_sample)(*args))
    # and the Python source with the solve it uses without numba (LAPACK's dposv)
    monkeypatch.setattr(ekf, "_spd_solve", ekf._spd_solve_lapack)
    assert_same(out, python(ekf._kalman_sample)(*args))
    x, P, r, nis, nis_ref, r_max = out
    np.testing.assert_allclose(P, P.T, rtol=0, atol=0)  # symmetrised exactly
    assert r_max == pytest.approx(np.abs(r).max()) and nis > 0
    # the textbook Kalman filter, written out with an explicit inverse
    x0, P0, Phi, GB, c, Qd, u, _, y, H, R, _, im = args
    xp, Pp = Phi @ x0 + GB @ u + c, Phi @ P0 @ Phi.T + Qd
    S = H @ Pp @ H.T + R
    K = Pp @ H.T @ np.linalg.inv(S)
    if consider:  # Schmidt: no gain on the mass, Joseph form
        K[im] = 0.0
    IKH = np.eye(x0.size) - K @ H
    P_ref = IKH @ Pp @ IKH.T + K @ R @ K.T
    nu = y - H @ xp
    # the explicit inverse of S (cond up to 1e8 with the accelerometer) against a
    # solve: 1e-9 relative covers it
    x_ref = xp + K @ nu
    x_ref[im] = max(x_ref[im], 0.0)  # a load is never negative: the projection
    np.testing.assert_allclose(x, x_ref, rtol=1e-9, atol=1e-15)
    # relative to sqrt(P_ii P_jj): the entries span 1e-15..1 (stiff coordinates and
    # the mass); the two forms differ by round-off, 4e-15 measured
    scale = np.sqrt(np.outer(np.diag(P_ref), np.diag(P_ref)))
    assert (np.abs(P - P_ref) <= 1e-10 * scale).all()
    assert nis == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-9)  # as x
    assert nis_ref == pytest.approx(nu[:3] @ np.linalg.solve(S[:3, :3], nu[:3]), rel=1e-9)
    np.testing.assert_allclose(r, nu / np.sqrt(np.diag(S)), rtol=1e-12)  # round-off
    if consider:  # the mass stays where the prediction put it
        assert x[im] == xp[im]


@pytest.mark.parametrize("predict, consider", [(True, False), (True, True),
                                               (False, True)])
@pytest.mark.parametrize("at_velocity", [True, False])
def test_filter_sample_is_the_kalman_sample_of_the_raw_readings(estimator, params,
                                                                 predict, consider,
                                                                 at_velocity):
    """The sample from raw readings: forces less the identified friction at the
    compensated velocities (or less given friction forces), encoders quantised, an
    accelerometer reading less its affine part, then E of the new estimate; compiled
    and Python alike."""
    from lambda_exu.models.friction import stribeck_scalar
    est, f, q = estimator, params.friction, estimator.enc
    s1, s2, kappa, f1, f2 = 0.1 + 0.3 * q, -0.2 - 0.6 * q, 1e-4, 3.0, -2.0
    w1, w2 = (0.01, -2e-4) if at_velocity else (12.5, -7.25)
    acc = np.array([0.5, -0.25]) if est.accelerometer is not None else ekf._NO_READING
    out = []
    for fn in (ekf._filter_sample, python(ekf._filter_sample)):
        u = np.zeros(2)
        out.append((*filter_sample(fn, est, u, s1, s2, kappa, f1, f2, w1, w2, at_velocity,
                                   acc, predict, consider), u))
    for a, b in zip(out[0], out[1]):
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL)
    # by hand: the friction model's scalar form, Python's rounding
    scale = f.identified_fraction
    u = np.zeros(2)
    if predict:
        u = (np.array([f1 - stribeck_scalar(f, w1, scale), f2 - stribeck_scalar(f, w2, scale)])
             if at_velocity else np.array([f1 - w1, f2 - w2]))
    y = [round(s1 / q) * q, round(s2 / q) * q, kappa]
    if est.accelerometer is not None:
        y += list(acc - (est.acc_c + est.acc_D @ u))
    H = est.H if est.accelerometer is None else est.Hm
    ref = ekf._kalman_sample(est.x, est.P, est.Phi, est.GB, est.c, est.Qd, u, predict,
                             np.array(y), H, est.R, consider, est.layout.mass)
    x, P, r, nis, status, refresh, e_out, row, u_out = out[0]
    np.testing.assert_array_equal(u_out, u)  # the same operations in the same order
    assert_same((x, P, r, nis), ref[:4])
    assert status == 0 and not refresh  # one sample after a refresh
    # and E of the new estimate on the current chord, in place and in the log row
    E, E_t, P_E = ekf.end_effector_outputs(ref[0], ref[1], est.JE, *est._chord[:3],
                                           est.dyn.geometry)
    assert_same((e_out[0:2], e_out[2:4], e_out[4:8].reshape(2, 2)), (E, E_t, P_E))
    np.testing.assert_array_equal(row[1:9], e_out)
    assert row[0] == 0.25 and row[9] == nis
    np.testing.assert_array_equal(row[10:], x)


def filter_sample(fn, est, u, s1, s2, kappa, f1, f2, w1, w2, at_velocity, acc, predict,
                  consider, since=1, const=None, outlying=None, out=None):
    """One ``_filter_sample`` at t = 0.25 s on copies of the estimator's state (and
    of ``out``, the last sample's [E, E', cov E], default the estimator's): the new
    x, P, innovations, NIS, status, refresh flag, [E, E', cov E] and log row."""
    H = est.H if est.accelerometer is None else est.Hm
    x, P, r = est.x.copy(), est.P.copy(), np.zeros(H.shape[0])
    e_out = (est._out if out is None else out).copy()
    outlying = np.zeros(H.shape[0], dtype=np.int64) if outlying is None else outlying
    log = np.full((3, est._log.shape[1]), np.nan)
    nis, status, refresh = fn(
        x, P, r, outlying, e_out, log, 1, 0.25, since, est.Phi, est.GB, est.c,
        est.Qd, H, est.R, u, est._const if const is None else const, est._ref, s1, s2,
        kappa, f1, f2, w1, w2, at_velocity, acc, est.acc_c, est.acc_D, predict, consider,
        est.JE, *est._chord[:3])
    assert np.isnan(log[[0, 2]]).all()  # row 1 alone
    return x, P, r, nis, status, refresh, e_out, log[1]


@pytest.mark.parametrize("compiled", [True, False])
def test_filter_sample_counts_outliers_and_decides_the_refresh(estimator, compiled):
    """The outlier counts: a channel beyond the bound for the hold time is reported
    (the first in order), one within it resets its count; the refresh: not before
    ``relinearise`` samples, then when the movers or E have moved, and after
    ``relinearise_max`` samples anyway; E, E', cov E stay the last sample's for it."""
    est = estimator
    fn = ekf._filter_sample if compiled else python(ekf._filter_sample)
    s1, s2 = float(est.x[0]), float(est.x[1])
    acc = np.zeros(2) if est.accelerometer is not None else ekf._NO_READING
    args = (s1, s2, float(est.H[2] @ est.x), 0.0, 0.0, 0.0, 0.0, False, acc, True, True)
    const = est._const.copy()
    const[2] = 0.0  # every innovation is outlying
    hold = int(est._const[3])
    m = est.R.shape[0]
    outlying = np.full(m, hold - 2, dtype=np.int64)
    status = filter_sample(fn, est, np.zeros(2), *args, const=const, outlying=outlying)[4]
    assert status == 0 and (outlying == hold - 1).all()
    status = filter_sample(fn, est, np.zeros(2), *args, const=const, outlying=outlying)[4]
    assert status == 1 and (outlying == hold).all()
    filter_sample(fn, est, np.zeros(2), *args, outlying=outlying)  # the default bound
    assert (outlying == 0).all()
    relin, relin_max = est.relinearise, est.relinearise_max
    assert not filter_sample(fn, est, np.zeros(2), *args, since=relin - 1)[5]
    # at the last refresh's pose and E: only the maximum interval refreshes
    ref = est._ref.copy()
    ny = est.layout.ny
    est._ref[0:2], est._ref[2:4], est._ref[4:6] = est.x[0:2], est.x[ny:ny + 2], est.E
    try:
        assert not filter_sample(fn, est, np.zeros(2), *args, since=relin)[5]
        out = filter_sample(fn, est, np.zeros(2), *args, since=relin_max)
        assert out[5]
        np.testing.assert_array_equal(out[6], est._out)  # left for the refresh
        for i, d in enumerate(1.01 * np.array([ekf.REFRESH_MOTION] * 2
                                              + [ekf.REFRESH_RATE] * 2
                                              + [ekf.REFRESH_MOTION] * 2)):
            est._ref[i] -= d
            assert filter_sample(fn, est, np.zeros(2), *args, since=relin)[5], i
            est._ref[i] += d
        # the decision is on the last sample's E (``out``), not on the new one: E moved
        # by 1 mm since the last refresh, but not since the sample before
        moved = est._out.copy()
        moved[0] += 1e-3
        est._ref[4:6] = moved[0:2]
        out = filter_sample(fn, est, np.zeros(2), *args, since=relin, out=moved)
        assert not out[5] and abs(out[6][0] - est._out[0]) < 1e-6  # the new E
        est._ref[4:6] = est._out[0:2]
        assert filter_sample(fn, est, np.zeros(2), *args, since=relin, out=moved)[5]
    finally:
        est._ref[:] = ref


@pytest.mark.parametrize("compiled", [True, False])
def test_filter_sample_refreshes_on_the_encoders_and_the_gauges_innovations(estimator,
                                                                           compiled):
    """``refresh_nis``: a gauge innovation far beyond its standard deviation refreshes
    at once, but not on the sample right after a refresh; an accelerometer's own
    innovations do not count (and by default the trigger is off with one)."""
    est = estimator
    fn = ekf._filter_sample if compiled else python(ekf._filter_sample)
    acc = est.accelerometer is not None
    assert est._const[16] == (np.inf if acc else 3 * ekf.REFRESH_NIS)
    H = est.Hm if acc else est.H
    S = H @ est.P @ H.T + est.R
    kappa0 = float(est.H[2] @ est.x)
    # the reading that makes the accelerometer's innovation zero (no prediction: u = 0)
    acc0 = est.acc_c + est.Hm[3:] @ est.x if acc else ekf._NO_READING
    const = est._const.copy()
    const[15] = np.inf  # no refresh on the mass (with an accelerometer)
    const[16] = 3 * 2.0

    def refresh(kappa, reading, since):
        out = filter_sample(fn, est, np.zeros(2), float(est.x[0]), float(est.x[1]), kappa,
                            0.0, 0.0, 0.0, 0.0, False, reading, False, False,
                            since=since, const=const)
        return out[3], out[5]

    far = kappa0 + 10.0 * np.sqrt(S[2, 2])  # a NIS of about 100
    assert refresh(far, acc0, 2) == (pytest.approx(100.0, rel=0.2), True)
    assert not refresh(far, acc0, 1)[1]  # a refresh shows a sample later
    assert not refresh(kappa0, acc0, 2)[1]
    if acc:
        nis, fired = refresh(kappa0, acc0 + 10.0 * np.sqrt(np.diag(S)[3:]), 2)
        assert nis > 100.0 and not fired


def test_estimator_log_grows(params, monkeypatch):
    """More samples than the log's initial rows: the same estimates as in one block."""
    ff = cached_feedforward(params, "line-0.5", "elastic", params.drive.sample_time)
    h = params.drive.sample_time
    logs = []
    for rows in (ekf.LOG_ROWS, 7):
        monkeypatch.setattr(ekf, "LOG_ROWS", rows)
        est = ekf.EndEffectorEstimator(params, ff, h)
        for k in range(40):
            assert est.update(float(ff.t[k]), tuple(ff.s[k]), float(ff.kappa[k]),
                              (float(ff.F[k, 0]), float(ff.F[k, 1])))
        logs.append(est.result())
    assert len(logs[1].t) == 40
    for name in ("t", "E", "E_t", "P_E", "q_e", "mass", "bias", "nis"):
        np.testing.assert_array_equal(getattr(logs[0], name), getattr(logs[1], name))


def test_estimator_input_and_e_on_a_refresh(params):
    """Without the compensated velocities the input is the force less numpy's Stribeck
    curve at the desired velocity of the step that ended (its exp and tanh differ
    from the scalar ones in the last bit); on a refresh sample E, E' and cov E are
    those of the new linearisation's chord; a non-finite estimate is a divergence."""
    from lambda_exu.models.friction import stribeck
    ff = cached_feedforward(params, "line-0.5", "elastic", params.drive.sample_time)
    h = params.drive.sample_time
    est = ekf.EndEffectorEstimator(params, ff, h)
    u_ff = stribeck(params.friction, ff.v, params.friction.identified_fraction)
    j0 = int(np.argmax(np.abs(ff.v).max(axis=1) > 0.1))  # in the motion
    refreshed = []
    for k in range(j0 + 60):  # the movers on the feedforward, its forces
        force = (float(ff.F[k, 0]), float(ff.F[k, 1]))
        k_lin = est.k_lin
        assert est.update(float(ff.t[k]), tuple(ff.s[k]), float(ff.kappa[k]), force)
        if k < j0:
            continue
        np.testing.assert_array_equal(est.u_prev, np.subtract(force, u_ff[k - 1]))
        if est.k_lin != k_lin:  # refreshed at this sample
            refreshed.append(k)
            out = ekf.end_effector_outputs(est.x, est.P, est.JE, *est._chord[:3],
                                           est.dyn.geometry)
            for a, b in zip((est.E, est.E_t, est.P_E), out):
                np.testing.assert_array_equal(a, b)
    # in the motion every ``relinearise`` samples, exactly
    assert len(refreshed) >= 4
    assert set(np.diff(refreshed)) == {est.relinearise}
    est.x[est.layout.mass] = np.nan
    assert not est.update(float(ff.t[j0 + 60]), tuple(ff.s[j0 + 60]), 0.0, (0.0, 0.0))
    assert "the estimate is not finite" in est.failure


@pytest.mark.parametrize("accelerometer", [False, True])
def test_a_moving_mass_refreshes_the_linearisation_with_an_accelerometer(
        params, accelerometer):
    """With an accelerometer a mass estimate MASS_REFRESH off the last refresh's
    refreshes at once (the reading learns the mass in tens of ms, the expansion about
    the old mass then bends the estimate), up or down; less does not, nor does it
    without one. The mover disturbances walk at the accelerometer's own rate."""
    from lambda_exu.models.parameters import Accelerometer
    ff = cached_feedforward(params, "line-0.5", "elastic", params.drive.sample_time)
    h = params.drive.sample_time
    est = ekf.EndEffectorEstimator(params, ff, h,
                                   accelerometer=Accelerometer() if accelerometer else None)
    s0 = (float(ff.s[0, 0]), float(ff.s[0, 1]))
    reading = (0.0, 0.0) if accelerometer else None
    k = 0
    while k < 3 or est.k_lin != est.k:  # up to a refresh
        assert est.update(k * h, s0, 1e-4, (0.0, 0.0), reading)
        k += 1
    walk = (est.settings.accelerometer_disturbance_walk if accelerometer
            else est.settings.disturbance_walk)
    np.testing.assert_array_equal(est.q_walk[est.layout.dist], walk**2)
    for shift, refreshes in ((0.5, False), (1.5, accelerometer), (-1.5, accelerometer)):
        est._ref[6] = est.x[est.layout.mass] - shift * ekf.MASS_REFRESH
        assert est.update(k * h, s0, 1e-4, (0.0, 0.0), reading)
        k += 1
        assert (est.k_lin == est.k) == refreshes, shift


def test_kalman_sample_rejects_an_indefinite_innovation_covariance(estimator):
    args = list(sample_args(estimator, False))
    args[10] = -np.eye(args[10].shape[0])  # S = H P H^T + R is not positive definite
    for fn in {ekf._kalman_sample, python(ekf._kalman_sample)}:
        with pytest.raises(np.linalg.LinAlgError):
            fn(*args)


def test_end_effector_outputs_compiled_equal_python_and_full_newton(estimator):
    est = estimator
    G, g, ci, _ = est._chord
    args = (est.x, est.P, est.JE, G, g, ci, est.dyn.geometry)
    out = ekf.end_effector_outputs(*args)
    assert_same(out, python(ekf.end_effector_outputs)(*args))
    assert_same(out[:1], (python(ekf.chord_end_effector)(G, g, ci, est.dyn.geometry,
                                                           est.x[:est.layout.ny]),))
    # the chord step's E is the nonlinear kinematics' one
    ny = est.layout.ny
    z = est.dyn.full_coordinates(est.x[None, :ny], est.alpha[None], 8)
    # one chord step from a converged point: round-off (1e-16 m measured)
    np.testing.assert_allclose(out[0], est.dyn.end_effector(z)[0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("steps", [1, 3])
def test_linearisation_batch_equals_the_batched_model(params, steps, monkeypatch):
    """The compiled linearisation (state by state) against the batched numpy of
    ``accelerations`` it replaces, over states off the feedforward, with a load mass
    and from an angle guess that needs the Newton steps."""
    ff = cached_feedforward(params, "line-0.5", "elastic", params.drive.sample_time)
    dyn = model.ConstrainedDynamics(params)
    rng = np.random.default_rng(7)
    b, j = 18, 1500  # the linearisation's batch, mid-motion
    y = np.r_[ff.s[j], ff.q_e[j]] + 1e-4 * rng.normal(size=(b, dyn.layout.ny))
    yd = np.r_[ff.v[j], ff.q_e_t[j]] + 1e-2 * rng.normal(size=(b, dyn.layout.ny))
    alpha = ff.alpha[j] + 1e-4 * rng.normal(size=(b, 2))
    u, m = rng.normal(size=(b, 2)), rng.uniform(0.0, 0.6, b)
    ydd, z, sens, T, _ = dyn.accelerations(y, yd, alpha, u, m, True, steps)
    r, C_alpha = dyn.loop_and_jacobian(z[0])
    ref = (ydd, sens[0], z, T[0], dyn.end_effector_jacobian(z[:1], T[:1])[0],
           np.linalg.inv(C_alpha)[0])
    for fn in {model.linearisation_batch, python(model.linearisation_batch)}:
        out = fn(*dyn.constants, y, yd, alpha, u, m, steps)
        # the same equations in another order: round-off of accelerations up to
        # 2e4 (the stiff coordinates), 1e-12 relative measured
        for a, e in zip(out, ref):
            np.testing.assert_allclose(a, e, rtol=1e-9, atol=1e-9 * np.abs(e).max())
        # the residual after the steps: 1e-4 rad off converges to round-off in 3
        assert out[-1] == pytest.approx(np.abs(r).max(), abs=1e-15)
    assert (out[-1] < 1e-12) == (steps == 3)
    # and the estimator's entry point takes the kernel or the numpy by COMPILED alike
    both = []
    for compiled in (True, False):
        monkeypatch.setattr(model, "COMPILED", compiled)
        both.append(dyn.linearisation_terms(y, yd, alpha, u, m, steps))
    for a, e in zip(both[0][:-1], both[1][:-1]):
        np.testing.assert_allclose(a, e, rtol=1e-9, atol=1e-9 * np.abs(e).max())  # as above
    assert both[0][-1] is None and both[1][-1] is None  # no accelerometer readings


def test_linearisation_batch_and_expansion_compiled_equal_python_and_their_definition(
        estimator):
    """The refresh's two assembly kernels: the perturbed batch and the first-order
    expansion x' = A x + Baug u + f built from its y''."""
    est, lay = estimator, estimator.layout
    ny, x0, idx, u0 = lay.ny, estimator.x, estimator._idx, np.array([1.5, -0.5])
    G, g = est._chord[0][4:6], est._chord[1][4:6]
    slots = est._slots
    batch = ekf._perturbed_states(x0, idx, slots, u0, G, g)
    assert_same(batch, python(ekf._perturbed_states)(x0, idx, slots, u0, G, g))
    y, yd, alpha, u, m, eps = batch
    X = np.c_[y, yd]
    dx = X[1:] - X[0]
    dx_m = m[1:] - m[0]
    # one coordinate per row, by 1e-7 of it (the elastic ones at least 1e-10, the
    # rest 1e-7); the perturbed value's round-off: 1e-16 of |x| against 1e-7 |x|
    want = 1e-7 * np.maximum(np.r_[1.0, 1.0, np.full(ny - 2, 1e-3), np.ones(ny + 1)],
                             np.abs(x0[idx]))
    np.testing.assert_array_equal(eps, want)  # the same operations elementwise
    step = np.zeros((idx.size, idx.size))
    step[:, :2 * ny], step[:, 2 * ny] = dx, dx_m
    np.testing.assert_allclose(step, np.diag(eps), rtol=1e-8, atol=0)
    np.testing.assert_array_equal(X[0], x0[:2 * ny])
    assert m[0] == x0[lay.mass]
    np.testing.assert_array_equal(u, u0 + np.r_[x0[lay.dist]][None].repeat(idx.size + 1, 0))
    # the angles' linear prediction; rtol: two BLAS builds may round its sums apart
    np.testing.assert_allclose(alpha, y @ G.T + g, rtol=1e-15)
    # before the first refresh (no chord yet) the angles are the estimator's own
    first = ekf._perturbed_states(x0, idx, slots, u0, np.zeros_like(G), est.alpha)
    np.testing.assert_array_equal(first[2], np.repeat(est.alpha[None], idx.size + 1, 0))
    ydd, sens, *_ = est.dyn.linearisation_terms(y, yd, alpha, u, m, 1)
    args = (est._A, est._Qc, x0, u0, ydd, sens, eps, idx, slots, est._noise, est.h)
    out = ekf._expansion(*args)
    assert_same(out, python(ekf._expansion)(*args))
    A, Baug, f, Qc = out[:4]
    # the expansion reproduces the model at x0, u0: x' = [y', y'', b', 0, ...]
    F0 = np.zeros(lay.nx)
    F0[:ny], F0[ny:2 * ny], F0[lay.bias] = x0[ny:2 * ny], ydd[0], x0[lay.bias_rate]
    np.testing.assert_allclose(A @ x0 + Baug @ u0 + f, F0, rtol=1e-9,
                               atol=1e-9 * np.abs(F0).max())  # cancellation in f
    # its columns: the forward differences, the load's on the link's rows only
    cols = ((ydd[1:] - ydd[0]) / eps[:, None]).T
    cols[0:2, -1] = 0.0
    np.testing.assert_array_equal(A[ny:2 * ny, idx], cols)
    np.testing.assert_array_equal(A[ny:2 * ny, lay.dist], sens[:, :2])
    np.testing.assert_array_equal(Baug[ny:2 * ny], sens[:, :2])
    # and the rest as the estimator's fixed parts (kinematic and drift rows: x' = y',
    # b' the bias rate) and zeros
    link = np.zeros(A.shape, dtype=bool)
    link[ny:2 * ny, idx], link[ny:2 * ny, lay.dist] = True, True
    np.testing.assert_array_equal(A[~link], est._A[~link])
    np.testing.assert_array_equal(A[0:ny, ny:2 * ny], np.eye(ny))
    assert A[lay.bias, lay.bias_rate] == 1.0
    assert not Baug[:ny].any() and not Baug[2 * ny:].any()
    # white forces on the movers and the load through their input sensitivities
    st = est.settings
    Bu, BL = sens[:, :2], sens[:, 2:4]
    Q = est._Qc.copy()
    Q[ny:2 * ny, ny:2 * ny] += (st.mover_force_noise**2 * Bu @ Bu.T
                                + st.load_force_noise**2 * BL @ BL.T)
    # rtol: two BLAS builds may round the outer products' two-term sums apart
    np.testing.assert_allclose(Qc, Q, rtol=1e-15, atol=0)
    assert_same(out[4:], ekf._trapezoidal_step(A, Baug, f, Qc, est.h))


def test_trapezoidal_step_compiled_equals_python(estimator):
    args = (*estimator._expansion, 0.7e-3)
    out = ekf._trapezoidal_step(*args)
    assert_same(out, python(ekf._trapezoidal_step)(*args))
    A, Baug, f, Qc, dt = args
    # the definition: (I - A dt/2) (Phi - I) = dt A
    lhs = (np.eye(A.shape[0]) - 0.5 * dt * A) @ (out[0] - np.eye(A.shape[0]))
    np.testing.assert_allclose(lhs, dt * A, rtol=1e-9, atol=1e-12 * np.abs(dt * A).max())


def test_lqr_acceleration_compiled_equals_python_and_the_bilinear_gain(params):
    ff = cached_feedforward(params, "line-0.5", "elastic", params.drive.sample_time)
    ctrl = ee_feedback.EEFeedbackController(params, ff, params.drive.sample_time,
                                            StrainGaugeBridge(params.gauge))
    k, i, v, w = ee_feedback._grid(ctrl._const, 0.03, 0.3)
    assert (k, v) == (1, pytest.approx(0.5))  # 0.3 kg: halfway between 0.2 and 0.4
    y_ff = ctrl.y_ff[100]
    rng = np.random.default_rng(3)
    y_est = np.concatenate([y_ff, np.zeros(5)]) + 1e-4 * rng.normal(size=21)
    s_c, v_c = np.array([1e-4, -2e-4]), np.array([1e-3, 0.0])
    a, x = [], []
    for fn in (ee_feedback._lqr_acceleration, python(ee_feedback._lqr_acceleration)):
        xf = np.zeros(8)
        xf[6:] = [1e-5, -2e-5]
        a.append(fn(ctrl._table, k, i, v, w, y_est, y_ff, xf, s_c, v_c, 2.0, 3.0))
        x.append(xf)
    assert_same(a + x, a[::-1] + x[::-1])
    # against the schedule's own gains and modal projections, interpolated by hand,
    # and the feedback state built from the deviations
    sch = ctrl.schedule

    def bilinear(A):
        return ((1 - v) * ((1 - w) * A[k][i] + w * A[k][i + 1])
                + v * ((1 - w) * A[k + 1][i] + w * A[k + 1][i + 1]))
    K = bilinear(sch.K)
    p = bilinear([m.projection for m in sch.models])
    d, ny = y_est[:16] - y_ff, 8
    x_ref = np.concatenate([d[0:2], d[ny:ny + 2], [p @ d[2:ny], p @ d[ny + 2:]],
                            [1e-5, -2e-5]])
    np.testing.assert_allclose(x[0], x_ref, rtol=1e-12, atol=1e-18)  # round-off
    kf, cf = ctrl._kf, ctrl._cf
    pull = np.zeros((2, 8))
    pull[[0, 1], [0, 1]], pull[[0, 1], [2, 3]] = kf, cf
    expected = -(K - pull) @ x_ref - 2.0 * s_c - 3.0 * v_c
    # the table holds K - pull: another order of the same sums
    np.testing.assert_allclose(a[0], expected, rtol=1e-12, atol=1e-15)


@pytest.fixture
def controller(params):
    ff = cached_feedforward(params, "line-0.5", "elastic", params.drive.sample_time)
    return ee_feedback.EEFeedbackController(params, ff, params.drive.sample_time,
                                            StrainGaugeBridge(params.gauge))


def test_controller_constants_are_read_only(controller):
    """What the compiled sample takes packed at construction cannot be reassigned
    (an assignment would be ignored by the sample)."""
    const = controller._const.copy()
    for name, value in (("h", 2e-3), ("stroke", 0.1),
                        ("design", ee_feedback.EEFeedbackDesign(integral_time=1.0))):
        with pytest.raises(AttributeError):
            setattr(controller, name, value)
    np.testing.assert_array_equal(controller._const, const)
    assert controller.stroke == controller._const[8]
    assert controller.h == controller._const[7]


@pytest.mark.parametrize("case", ["step", "clip", "latch", "release", "idle"])
def test_ee_sample_compiled_equals_python(controller, case):
    """The controller's sample after the estimate, compiled and Python, in each of
    its branches: an LQR step, a correction clipped at the stroke, the hold latching,
    a hold released, and the loop not engaged."""
    ctrl = controller
    est, rng = ctrl.estimator, np.random.default_rng(5)
    j = ctrl.y_ff.shape[0] - 1 if case in ("latch", "release") else 700
    x_est = np.concatenate([ctrl.y_ff[j], np.zeros(5)]) + 1e-5 * rng.normal(size=21)
    E_d = ctrl.E_d[j]
    E = E_d + (np.array([1e-5, -1e-5]) if case != "release" else np.array([3e-3, 0.0]))
    E_t = np.zeros(2) if case == "latch" else np.array([1e-3, 2e-3])
    s_ff = (ctrl.stroke - 1e-6, -0.1) if case == "clip" else (0.0, -0.1)
    v_c0 = np.array([0.5 if case == "clip" else 1e-3, -1e-3])
    hold0 = np.array([case == "release", False])
    E_d_all = ctrl.E_d.copy()
    E_d_all[j] = E_d
    results = []
    for fn in (ee_feedback._ee_sample, python(ee_feedback._ee_sample)):
        state = [ctrl.x.copy(), np.array([1e-5, 2e-5]), v_c0.copy(), np.zeros(2),
                 np.zeros(2, dtype=np.int64), hold0.copy()]
        log = np.full((3, 3), np.nan)
        out = np.r_[E, E_t, (1e-12 * np.eye(2)).ravel()]  # the estimator's [E, E', cov E]
        c = fn(ctrl._table, ctrl._const, *ctrl._hold_omega, x_est, est.P, out, E_d_all,
               ctrl.y_ff, j, *state, *s_ff, sum(s_ff), ctrl._at_rest, case != "idle",
               ctrl._im, log, 1, 0.5)
        assert np.isnan(log[[0, 2]]).all()
        np.testing.assert_array_equal(log[1], [0.5, *c[:2]])
        # the returned a and v_c are the arrays' values after the sample
        np.testing.assert_array_equal(c[2:], [*state[3], *state[2]])
        results.append((np.array(c), *state))
    for a, b in zip(*results):
        # the LQR step's two products (BLAS in both, in another order): round-off
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL)
    c, x, s_c, v_c, a, clipped, hold = results[0]
    np.testing.assert_array_equal(c[:2], s_c)  # the corrections it returns are s_c
    if case == "clip":  # the first axis at the bound, still, and counted
        assert s_ff[0] + s_c[0] == pytest.approx(ctrl.stroke, abs=1e-15)
        assert v_c[0] == a[0] == 0.0 and tuple(clipped) == (1, 0)
        assert (x[6:8] == 0.0).all()  # no integration while clipped
    else:
        assert tuple(clipped) == (0, 0)
    assert hold[0] == (case == "latch") and hold[1] == (case == "release")
    if case == "latch":
        assert (v_c == 0.0).all() and (a == 0.0).all()
    if case == "idle":  # not engaged: nothing moves
        np.testing.assert_array_equal(s_c, [1e-5, 2e-5])
        np.testing.assert_array_equal(v_c, v_c0)
    if case == "step":  # the E error is integrated
        assert (x[6:8] != 0.0).all()


def test_spd_solve_both_ways():
    rng = np.random.default_rng(0)
    B = rng.normal(size=(3, 3))
    S, rhs = B @ B.T + np.eye(3), rng.normal(size=(3, 22))
    # a well-conditioned 3 x 3 system: round-off
    np.testing.assert_allclose(ekf._spd_solve_lapack(S, rhs), np.linalg.solve(S, rhs),
                               rtol=1e-12)
    np.testing.assert_allclose(ekf._spd_solve(S, rhs), np.linalg.solve(S, rhs),
                               rtol=1e-12)
    for fn in (ekf._spd_solve_lapack, ekf._spd_solve):
        with pytest.raises(np.linalg.LinAlgError):
            fn(-S, rhs)


def test_kernels_are_compiled_when_numba_is_installed():
    """The test extra installs numba: the suite runs what users of ``fast`` run."""
    pytest.importorskip("numba")
    assert _jit.COMPILED == (not _jit.numba.config.DISABLE_JIT)
    if _jit.COMPILED:
        assert hasattr(ekf._kalman_sample, "py_func")
        assert hasattr(ee_feedback._lqr_acceleration, "py_func")


def test_kernels_inline_only_kernels_of_their_own_module():
    """numba's disk cache notices a change of a kernel's own file only: a kernel that
    inlined one from another file would keep running the old code after an edit."""
    pytest.importorskip("numba")
    if not _jit.COMPILED:
        pytest.skip("numba disabled")
    for mod in (ekf, model, ee_feedback):
        kernels = {k: v for k, v in vars(mod).items() if hasattr(v, "py_func")}
        assert kernels, mod.__name__
        for name, k in kernels.items():
            for ref in k.py_func.__code__.co_names:
                other = vars(mod).get(ref)
                if hasattr(other, "py_func"):
                    assert other.py_func.__module__ == mod.__name__, (name, ref)


def test_compiled_hypot_is_pythons_bit_for_bit():
    """The EE sample's norms: the compiled ``_hypot`` gives Python's ``math.hypot``
    bits (the numbers a run without numba gives), which the C library's hypot of
    numba does not always; over errors of nm to m, with zeros, subnormals, inf and
    NaN."""
    import math
    rng = np.random.default_rng(11)
    a = rng.normal(size=20000) * 10.0 ** rng.uniform(-9, 0, 20000)
    b = rng.normal(size=20000) * 10.0 ** rng.uniform(-9, 0, 20000)
    pairs = list(zip(a.tolist(), b.tolist())) + [
        (0.0, 0.0), (-0.0, 3e-3), (5e-324, 1e-320), (1e-310, -2e-309), (1e300, 1e300),
        (math.inf, math.nan), (math.nan, 1.0)]
    want = [math.hypot(x, y) for x, y in pairs]
    if _jit.COMPILED:
        import numba
        # what a compiled kernel calls by the name (a kernel itself, or whatever it
        # is bound to: math.hypot there would be the C library's)
        hypot = numba.njit(lambda x, y: ee_feedback._hypot(x, y))
        libm = numba.njit(lambda x, y: math.hypot(x, y))
        # the C library's differs somewhere in these (else the test is moot)
        assert any(libm(x, y) != w for (x, y), w in zip(pairs[:20000], want))
    else:
        hypot = ee_feedback._hypot
    got = [hypot(x, y) for x, y in pairs]
    assert got[:-1] == want[:-1] and math.isnan(got[-1])


def test_a_failed_update_leaves_the_estimator_as_it_was(params):
    """An innovation covariance that is not positive definite (LinAlgError in the
    sample): the update reports the divergence and changes nothing, neither the
    estimate nor E nor the log."""
    ff = cached_feedforward(params, "line-0.5", "elastic", params.drive.sample_time)
    h = params.drive.sample_time
    est = ekf.EndEffectorEstimator(params, ff, h)
    for k in range(5):
        assert est.update(k * h, tuple(ff.s[0]), 0.0, (0.0, 0.0))
    before = (est.x.copy(), est.P.copy(), est._out.copy(), est._log[:6].copy(), est.k)
    est.R = -np.eye(3)
    assert not est.update(5 * h, tuple(ff.s[0]), 0.0, (0.0, 0.0))
    assert "innovation covariance not positive definite" in est.failure
    after = (est.x, est.P, est._out, est._log[:6], est.k)
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)
    assert len(est.result().t) == 5
