"""End-effector estimator (EKF on the reduced flexible model): model, accuracy,
consistency, convergence, divergence detection."""

import dataclasses
import warnings

import numpy as np
import pytest
from scipy.stats import chi2

from lambda_exu.controllers.closed_loop import ControlError, run_closed_loop
from lambda_exu.inversion.cache import cached_feedforward
from lambda_exu.estimation import (ConstrainedDynamics, EndEffectorEstimator,
                                   EstimatorSettings)
from lambda_exu.estimation.filter import chord_end_effector
from lambda_exu.exceptions import ParameterError
from lambda_exu.models.sensors import StrainGaugeBridge
from lambda_exu.plotting import plot_estimate

TRAJ = "line-0.5"
MOTION = (1.0, 1.5)  # line-0.5: 1 s rest, 0.5 s motion


@pytest.fixture(scope="module")
def ff(params):
    return cached_feedforward(params, TRAJ, "elastic", params.drive.sample_time)


@pytest.fixture(scope="module")
def loaded(params, ff):
    """Case 1 with the unknown 0.4 kg load, estimator observing (no feedback)."""
    return run_closed_loop(case=1, trajectory=TRAJ, load=0.4, params=params, feedforward=ff, feedback="observe")


@pytest.fixture(scope="module")
def unloaded(params, ff):
    return run_closed_loop(case=1, trajectory=TRAJ, params=params, feedforward=ff, feedback="observe")


def measured(params, run, seed=0):
    """The run's gauge signal through a fresh bridge (noise, drift, ADC) and the forces
    held over each step, for offline replays."""
    bridge = StrainGaugeBridge(params.gauge, np.random.default_rng([seed, 1]),
                               params.drive.sample_time)
    bridge.calibrate()
    kappa = np.array([bridge.measure(k) for k in run.result.kappa])
    force = np.vstack([np.zeros(2), run.result.F[1:]])
    return kappa, force


def test_model_reproduces_the_inversion(params, ff):
    """On the feedforward trajectory, with its forces, the independent-coordinate model
    returns the inversion's mover accelerations and E (the inversion solves the same
    equations in dependent coordinates with a BVP)."""
    dyn = ConstrainedDynamics(params)
    y = np.column_stack([ff.s, ff.q_e])
    yd = np.column_stack([ff.v, ff.q_e_t])
    ydd, z, _, _, _ = dyn.accelerations(y, yd, ff.alpha + 1e-3, ff.F, np.zeros(len(y)))
    # Newton from a 1 mrad guess converges to round-off
    assert np.abs(z[:, 2:4] - ff.alpha).max() < 1e-12
    # 1e-9 of the peak 6 m/s^2: the BVP tolerance is 1e-8 on scaled states
    assert np.abs(ydd[:, :2] - ff.a).max() < 1e-6 * np.abs(ff.a).max()
    assert np.abs(dyn.end_effector(z) - ff.E).max() < 1e-12


def test_accelerometer_reading_is_the_second_derivative_of_E(params, ff):
    """The model's accelerometer reading on the feedforward trajectory, with its
    forces, is the inversion's E'' (a cubic spline through its 1 ms samples, twice
    differentiated) in the axes of the E section."""
    from scipy.interpolate import CubicSpline
    dyn = ConstrainedDynamics(params)
    y = np.column_stack([ff.s, ff.q_e])
    yd = np.column_stack([ff.v, ff.q_e_t])
    _, z, _, _, reading = dyn.accelerations(y, yd, ff.alpha, ff.F, np.zeros(len(y)),
                                            with_sensor=True)
    aE = CubicSpline(ff.t, ff.E).derivative(2)(ff.t)
    phi = dyn.sensor_angle(z)
    c, s = np.cos(phi), np.sin(phi)
    ref = np.stack([c * aE[:, 0] + s * aE[:, 1], -s * aE[:, 0] + c * aE[:, 1]], -1)
    # the spline's O(h^2) error over 1 ms samples: 3.6e-4 of a 8.8 m/s^2 peak measured
    assert np.abs(reading - ref)[5:-5].max() < 1e-4 * np.abs(ref).max()


def test_accelerometer_sharpens_the_unloaded_estimate(params, ff, unloaded):
    """An accelerometer at E (the switch, default data sheet) on the unloaded run:
    the estimate's rms error during the motion falls below half of the encoders' and
    gauge's alone (measured 0.0083 against 0.024 mm), consistently (mean NEES 0.8)."""
    run = run_closed_loop(case=1, trajectory=TRAJ, params=params, feedforward=ff,
                          feedback="observe", accelerometer=True)
    assert run.estimate.meta["refresh_nis"] == np.inf  # off with an accelerometer
    assert run.estimate.meta["channels"] == 5
    assert run.metrics.estimate_e_rms < 0.5 * unloaded.metrics.estimate_e_rms
    assert run.metrics.estimate_nees < 2.0  # chi-square mean of 2 dof when consistent


def test_accelerometer_estimate_is_consistent_with_the_load(params, ff):
    """With an accelerometer and the unknown 0.4 kg load (EE feedback, seed 0), over
    the motion and 0.5-1.5 s after it. Over the motion the reading learns the mass
    within some 50 ms, and a mass that moved 0.01 kg refreshes the linearisation
    (mean NEES 1.5, without the refresh 3.8). After the motion the rails' stick-slip
    under the loop's corrections is a force the reading sees at once: with the
    disturbance walk of the runs without an accelerometer (5 N/sqrt(s)) the estimate
    drifted 123 um off (NEES 112), with the accelerometer's 20 it stays 11 um off
    (NEES 0.7). The bounds: consistent is 2 (a chi-square mean of 2 dof), the errors
    are correlated over tens of ms, so one run's mean scatters by about a third,
    hence 3 over the motion and 4 after it; the errors' bounds lie between this run
    and the failures (motion rms 13 um against 21 without the refresh; after the
    motion 11 um against 34 without the refresh and 123 with the walk of 5)."""
    run = run_closed_loop(case=1, trajectory=TRAJ, load=0.4, params=params,
                          feedforward=ff, feedback="ee", accelerometer=True)
    assert run.metrics.estimate_nees < 3.0
    assert run.metrics.estimate_e_rms < 17e-6
    est = run.estimate
    after = (est.t >= MOTION[1] + 0.5) & (est.t <= MOTION[1] + 1.5)
    assert est.error(run.t, run.result.E)[after].mean() < 30e-6
    assert est.nees(run.t, run.result.E)[after].mean() < 4.0


def test_accelerometer_modal_noise_keeps_a_softer_link_stable(params, ff):
    """A 5 % softer link, unloaded, EE feedback with an accelerometer: at the default
    (the runs' modal noise, 1e-4) the loop diverges after the motion (at 2.52 s, the
    accelerometer's innovation; seeds 1 and 2 at 2.82 and 2.81 s); with
    ``accelerometer_modal_noise = 3e-3`` it stays stable and consistent (mean NEES
    over the motion 1.04, measured) and beats no feedback (ideal e_max 0.648 against
    0.775 mm). The NEES bound 3 as in the loaded test above."""
    soft = params.updated({"long_link": {"youngs_modulus":
                                         0.95 * params.long_link.youngs_modulus}})
    kw = dict(case=1, trajectory=TRAJ, params=params, plant=soft, feedforward=ff)
    with pytest.raises(ControlError, match="estimator diverged"):
        run_closed_loop(feedback="ee", accelerometer=True, **kw)
    run = run_closed_loop(feedback="ee", accelerometer=True,
                          estimator=EstimatorSettings(accelerometer_modal_noise=3e-3), **kw)
    assert run.estimate.meta["settings"]["accelerometer_modal_noise"] == 3e-3
    assert run.metrics.estimate_nees < 3.0
    assert run.metrics.ideal_e_max < run_closed_loop(**kw).metrics.ideal_e_max


def test_accelerometer_on_a_stiffer_link(params, ff):
    """A 5 % stiffer link, unloaded, with an accelerometer: the filter reads the
    stiffness error as a negative load mass, clipped at zero. It is overconfident
    there (mean NEES 13 over the motion, 1.7 without the accelerometer; the
    estimate 39 um rms off) but does not run away: moving the states correlated with
    the mass onto m = 0 as well read 109-130 (0.7.3's first version). The bound 40
    lies between the two."""
    import dataclasses
    link = params.long_link
    stiff = dataclasses.replace(params, long_link=dataclasses.replace(
        link, youngs_modulus=1.05 * link.youngs_modulus))
    run = run_closed_loop(case=1, trajectory=TRAJ, params=params, plant=stiff,
                          feedforward=ff, feedback="ee", accelerometer=True)
    assert run.metrics.estimate_nees < 40.0
    assert run.metrics.estimate_e_rms < 80e-6  # 39 um, with the projection 123 um


def test_accelerometer_needs_the_estimator():
    from lambda_exu.exceptions import ParameterError
    with pytest.raises(ParameterError, match="accelerometer = True feeds the estimator"):
        run_closed_loop(case=1, trajectory=TRAJ, accelerometer=True)


def test_load_model_matches_first_mode_table(params):
    """A point mass at 0.98 m lowers the locked first mode to 3.87 / 3.31 / 2.93 Hz at
    0.2 / 0.4 / 0.6 kg (the toolkit's FE linearisation with the load in the mass
    matrix); the estimator's load state uses the same point-mass terms."""
    from lambda_exu.controllers.ee_feedback import ee_design_model

    f = [ee_design_model(params, np.array([0.06]), m).f_hz[0] for m in (0.2, 0.4, 0.6)]
    # the table's 3 digits; the point mass ignores the section's own rotary inertia
    np.testing.assert_allclose(f, [3.87, 3.31, 2.93], rtol=5e-3)


def test_estimate_without_load(unloaded):
    """rms |E_est - E| during the motion <= 0.1 mm (issue target)."""
    m = unloaded.metrics
    assert m.estimate_e_rms <= 1e-4
    assert abs(m.estimate_mass_end) < 0.05  # no load to find: 50 g


def test_estimate_with_unknown_load(loaded):
    """<= 1 mm with the unknown 0.4 kg load (issue target), and the load mass is found
    (within 10 %: the point-mass model of the load)."""
    m = loaded.metrics
    assert m.estimate_e_rms <= 1e-3
    assert m.estimate_mass_end == pytest.approx(0.4, rel=0.1)
    est = loaded.estimate
    # learnt during the motion, within 0.3 s of its start
    k = np.searchsorted(est.t, MOTION[0] + 0.3)
    assert est.mass[k] == pytest.approx(0.4, rel=0.2)


def test_covariance_is_consistent(loaded, unloaded):
    """NEES of E over the motion, and unloaded the following 0.5 s as well (the
    vibration after the stop): the share of samples beyond the chi-square(2) 99 %
    quantile stays below 5 % (1 % if consistent; overconfidence shows as heavy tails),
    and the mean NEES is within a factor 2 of its expectation 2 (a factor 1.4 on the
    standard deviation; the errors are correlated over tens of ms, so the window holds
    only some 20-50 independent samples and a chi-square test on the mean of 1500
    would be meaningless). An observed 0.4 kg that swings freely after the motion is
    overconfident (docs/ee-feedback.md); there the refresh on the innovations keeps it
    bounded (with the loop closed it is consistent: test_ee_feedback.py)."""
    q99 = chi2.ppf(0.99, 2)
    for run, end in ((loaded, MOTION[1]), (unloaded, MOTION[1] + 0.5)):
        est = run.estimate
        w = (est.t >= MOTION[0]) & (est.t <= end)
        nees = est.nees(run.t, run.result.E)[w]
        # 0-1.2 % measured over seeds 0-2 and both loads
        assert np.mean(nees > q99) < 0.05
        assert 1.0 <= nees.mean() <= 4.0
    est = loaded.estimate
    swing = (est.t >= MOTION[1] + 0.5) & (est.t < MOTION[1] + 1.0)
    # 3.2-4.8 measured over seeds 0-2; 45-51 on the periodic refreshes alone
    assert est.nees(loaded.t, loaded.result.E)[swing].mean() < 10.0


def test_converges_from_5mm(params, ff, loaded):
    """Offline replay of the loaded run with the elastic coordinates off by a first-mode
    shape that moves E by 5 mm (prior standard deviation 5 mm): within 0.1 mm before
    the motion starts, and the run's accuracy afterwards."""
    kappa, force = measured(params, loaded)
    ref = EndEffectorEstimator(params, ff, params.drive.sample_time)
    from lambda_exu.controllers.ee_feedback import ee_design_model

    mode = ee_design_model(params, np.array([ff.s[0].sum()]))
    v = np.linalg.solve(ref.dyn.pm.Mqq, mode.projection[0])  # mode shape ~ M^-1 p
    dE = np.linalg.norm(ref.JE[:, 2:] @ v)
    est = EndEffectorEstimator(params, ff, params.drive.sample_time,
                               EstimatorSettings(initial_E_std=5e-3),
                               initial_offset=5e-3 / dE * v)
    assert np.linalg.norm(est.E - ff.E[0]) == pytest.approx(5e-3, rel=0.05)
    log = est.replay(loaded.t, loaded.result.s, kappa, force)
    err = log.error(loaded.t, loaded.result.E)
    assert err[np.searchsorted(log.t, 0.9)] < 1e-4
    w = (log.t >= MOTION[0]) & (log.t <= MOTION[1])
    assert np.sqrt(np.mean(err[w] ** 2)) <= 1e-3


def test_irregular_samples_are_predicted_over_their_interval(params, ff, loaded):
    """Replay of the loaded run with every other sample of the motion missing (2 ms
    intervals, the forces averaged over them): as accurate as with all samples
    (0.024 mm rms measured; predicting over 1 ms instead diverged at 1.39 s)."""
    kappa, force = measured(params, loaded)
    t = loaded.t
    keep = ~((t > MOTION[0]) & (t < MOTION[1]) & (np.arange(t.size) % 2 == 1))
    idx = np.flatnonzero(keep)
    held = np.array([force[idx[k - 1] + 1:idx[k] + 1].mean(axis=0) if k else force[0]
                     for k in range(idx.size)])
    est = EndEffectorEstimator(params, ff, params.drive.sample_time)
    log = est.replay(t[idx], loaded.result.s[idx], kappa[idx], held)
    assert est.failure is None
    err = log.error(t, loaded.result.E)[(log.t >= MOTION[0]) & (log.t <= MOTION[1])]
    assert np.sqrt(np.mean(err**2)) < 0.05e-3  # twice the run's 0.025 mm


def test_linearisation_solves_the_loop_after_a_jump(params, ff):
    """The linearisation starts Newton from the angles predicted at the last refresh
    and takes one step; after a jump of the estimate (20 mm of s1, where one step
    leaves 1.4e-7 m) it solves the loop fully, to round-off."""
    from lambda_exu.estimation.filter import LOOP_TOLERANCE
    est = EndEffectorEstimator(params, ff, params.drive.sample_time)
    est.x[0] += 0.02
    est._linearise(np.zeros(2))
    residual = est._chord[3]
    assert residual < LOOP_TOLERANCE
    # and the E of the chord step agrees with a full Newton solve at the new state
    dyn, ny = est.dyn, est.layout.ny
    z = dyn.full_coordinates(est.x[None, :ny], est.alpha[None], 8)
    G, g, ci, _ = est._chord
    np.testing.assert_allclose(chord_end_effector(G, g, ci, dyn.geometry, est.x[:ny]),
                               dyn.end_effector(z)[0], rtol=0, atol=1e-12)  # round-off


def test_samples_must_come_in_order(params, ff, loaded):
    kappa, force = measured(params, loaded)
    est = EndEffectorEstimator(params, ff, params.drive.sample_time)
    s = loaded.result.s
    est.update(0.0, tuple(s[0]), kappa[0], tuple(force[0]))
    with pytest.raises(ValueError, match="not after the previous sample"):
        est.update(0.0, tuple(s[1]), kappa[1], tuple(force[1]))


def test_divergence_stops_the_replay(params, ff, loaded):
    """A bridge whose calibration is off by a factor 3 (a broken gauge) makes the
    gauge innovations stay beyond the bound: the filter reports the channel and the
    time, during the motion."""
    kappa, force = measured(params, loaded)
    est = EndEffectorEstimator(params, ff, params.drive.sample_time)
    est.replay(loaded.t, loaded.result.s, 3.0 * kappa, force)
    assert est.failure is not None and "gauge curvature" in est.failure
    t_fail = float(est.failure.split("t = ")[1].split(" s")[0])
    assert MOTION[0] < t_fail < MOTION[1] + 0.5


def test_divergence_stops_the_closed_loop(params, ff):
    """In the loop: an estimator whose model puts the gauge at 0.2 m instead of 0.5 m
    (a mounting error; the reduced link changes with it, the gauge is one of the
    reduction's outputs) sees gauge innovations beyond the bound once the link bends, and
    the run stops with a ControlError naming the time and the signal. (The filter
    is robust to a 3x too stiff link model: that run neither diverges nor trips.)"""
    from dataclasses import replace

    wrong = replace(params, gauge=replace(params.gauge, position=0.2))
    with pytest.raises(ControlError, match=r"estimator diverged at t = 1\.[0-4][0-9]* s: "
                                           r"gauge curvature innovation beyond 6 standard"
                                           r" deviations for \d+ ms \(last [+-][\d.e+-]+ "
                                           r"standard deviations\); stopped$"):
        run_closed_loop(case=1, trajectory=TRAJ, load=0.4, params=wrong, plant=params,
                        feedforward=ff, feedback="observe")


@pytest.mark.parametrize("kw, match", [
    ({"relinearise": 0}, "relinearise"), ({"mass_prior": -1.0}, "mass_prior"),
    ({"bias_walk": float("nan")}, "bias_walk"),
    ({"accelerometer_disturbance_walk": -1.0}, "accelerometer_disturbance_walk"),
    ({"refresh_nis": 0.0}, r"refresh_nis = 0.0 is outside the allowed range \(0, inf\]")])
def test_settings_are_validated(kw, match):
    with pytest.raises(ValueError, match=match):
        EstimatorSettings(**kw)


def test_feedback_choice_is_validated():
    with pytest.raises(ValueError, match="feedback = 'x'"):
        run_closed_loop(case=1, trajectory=TRAJ, feedback="x", t_end=0.01)
    with pytest.raises(ValueError, match="replaces curvature control"):
        run_closed_loop(case=1, trajectory=TRAJ, feedback="ee", curvature="p", t_end=0.01)


def test_nees_and_error_refuse_a_true_E_that_does_not_span_the_log(unloaded):
    """The true E is interpolated onto the estimate's samples: a shorter record would
    be extrapolated (the end values held), and times out of order read wrongly, into
    silently wrong errors."""
    est, t, E = unloaded.estimate, unloaded.t, unloaded.result.E
    assert np.all(np.isfinite(est.nees(t, E))) and est.error(t, E).size == est.t.size
    swapped = t.copy()
    swapped[[100, 101]] = swapped[[101, 100]]
    for f in (est.nees, est.error):
        with pytest.raises(ParameterError, match="does not span the estimate's samples"):
            f(t[:10], E[:10])
        with pytest.raises(ParameterError, match=rf"true E of shape \({t.size}, 2\) at "
                                                 rf"times of shape \({t.size - 5},\)"):
            f(t[:-5], E)
        with pytest.raises(ParameterError, match="not finite and non-decreasing"):
            f(swapped, E)


def test_a_covariance_that_is_not_positive_definite_has_no_nees(unloaded, tmp_path):
    """A singular or indefinite covariance of E (what a diverged filter leaves) reads
    NaN at its samples and the others are unchanged; the batched solve raised for the
    whole log before, and plot_estimate with it."""
    est, t, E = unloaded.estimate, unloaded.t, unloaded.result.E
    P = est.P_E.copy()
    P[5] = 0.0
    P[6] = [[1e-8, 2e-8], [2e-8, 1e-8]]  # indefinite
    P[7] = -np.eye(2) * 1e-8  # negative definite: no sigma either
    broken = dataclasses.replace(est, P_E=P)
    nees = broken.nees(t, E)
    assert np.isnan(nees[[5, 6, 7]]).all()
    keep = np.ones(nees.size, dtype=bool)
    keep[[5, 6, 7]] = False
    np.testing.assert_array_equal(nees[keep], est.nees(t, E)[keep])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the CLI prints a warning as its own line
        plot_estimate(dataclasses.replace(unloaded, estimate=broken), tmp_path / "e.png")
    assert (tmp_path / "e.png").stat().st_size > 0


def test_refreshing_twice_as_often_carries_the_estimate_to_a_heavier_load(params, ff):
    """0.8 kg, beyond the issue's loads: refreshed every 5 samples the estimate is
    consistent in every seed; every 10 it is overconfident in seed 0 (mean NEES 5.0;
    1.7-1.8 in seeds 1-2, 168 without the innovation trigger; docs/ee-feedback.md)."""
    run = run_closed_loop(case=1, trajectory=TRAJ, load=0.8, params=params, feedforward=ff,
                          feedback="ee", estimator=EstimatorSettings(relinearise=5))
    m = run.metrics
    # chi-square with 2 degrees of freedom has mean 2; measured 1.2-1.5 over seeds 0-2
    assert m.estimate_nees < 3.0
    assert m.estimate_e_rms < 50e-6  # 22-25 um measured (26 every 10 samples, seed 0)
    assert m.estimate_mass_end == pytest.approx(0.8, abs=0.02)  # 0.803-0.804 measured


def test_an_innovation_triggered_refresh_keeps_a_swinging_heavy_load_observed(params, ff):
    """Observing 0.6 kg that swings freely after the motion, the filter diverges
    there on the periodic refreshes alone (``refresh_nis=inf``: 0.4-0.5 s after the
    motion, every seed); the default ``refresh_nis`` refreshes a stale linearisation
    in time on the innovations."""
    run = run_closed_loop(case=1, trajectory=TRAJ, load=0.6, params=params, feedforward=ff,
                          feedback="observe")
    est = run.estimate
    after = est.t >= 1.5
    # not consistent yet (8.5 measured over 1.5-3 s, seed 0), but bounded: without
    # the trigger the run stops at 1.97 s with the gauge's innovation beyond 6 sigma
    assert est.nees(run.t, run.result.E)[after].mean() < 15.0
    assert est.error(run.t, run.result.E)[after].max() < 0.5e-3  # [m] 0.2 mm measured


def test_the_refresh_trigger_is_off_with_an_accelerometer_by_default(unloaded):
    """The accelerometer's innovations follow the rails' stick-slip, which a refresh
    does not mend (docs/ee-feedback.md); a value given is used with one as well, on
    the encoders' and the gauge's NIS (test_kernels.py checks that share)."""
    from lambda_exu.estimation.filter import REFRESH_NIS
    assert unloaded.estimate.meta["refresh_nis"] == REFRESH_NIS
    assert EstimatorSettings().refresh_bound(False) == REFRESH_NIS
    assert EstimatorSettings().refresh_bound(True) == np.inf
    assert EstimatorSettings(refresh_nis=3.0).refresh_bound(True) == 3.0


def test_the_refreshes_keep_their_time_at_another_sample_time(unloaded):
    """relinearise and relinearise_max default to 10 and 50 ms of the sample time,
    not to 10 and 50 samples: at a 2 ms controller sample ten samples let the
    linearisation go 20 ms stale and the loaded estimate read a mean NEES of 6.7 over
    the motion (seed 0; 3.1-5.0 in seeds 1-2), at 10 ms 1.6-1.9."""
    assert unloaded.estimate.meta["relinearise"] == 10  # the drives' 1 ms
    assert unloaded.estimate.meta["relinearise_max"] == 50
    st = EstimatorSettings()
    assert st.refresh_samples(2e-3) == (5, 25) and st.refresh_samples(0.5e-3) == (20, 100)
    assert st.refresh_samples(0.03) == (1, 2)  # at least one sample
    assert EstimatorSettings(relinearise=7).refresh_samples(2e-3) == (7, 25)
    with pytest.raises(ParameterError, match=r"relinearise = 30 samples exceeds "
                                             r"relinearise_max = 25 samples at the sample "
                                             r"time 0.002 s"):
        EstimatorSettings(relinearise=30).refresh_samples(2e-3)
    for kw in ({"relinearise": True}, {"relinearise_max": 0},
               {"relinearise": 5, "relinearise_max": 4}):
        with pytest.raises(ParameterError, match="relinearise"):
            EstimatorSettings(**kw)
    runs = [run_closed_loop(case=1, trajectory=TRAJ, load=0.4, feedback="ee", step=2e-3,
                            estimator=est) for est in
            (EstimatorSettings(), EstimatorSettings(relinearise=10, relinearise_max=50))]
    assert runs[0].estimate.meta["relinearise"] == 5
    # chi-square with 2 degrees of freedom has mean 2: 1.85 measured, 6.7 stale
    assert runs[0].metrics.estimate_nees < 3.0 < 4.0 < runs[1].metrics.estimate_nees
