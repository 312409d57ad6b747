"""Strain-gauge bridge, camera emulation and scoring (issue 6)."""
import dataclasses
import math

import numpy as np
import pytest

from lambda_exu.controllers.closed_loop import run_closed_loop
from lambda_exu.experiments.scoring import score, scored_runs
from lambda_exu.inversion.trajectories import REFERENCE_LINE, get_trajectory
from lambda_exu.models.parameters import Camera, StrainGauge
from lambda_exu.models.sensors import (MeasurementError, StrainGaugeBridge,
                                       calibrate_camera, camera_frames,
                                       camera_measurement)


def test_bridge_round_trip_without_noise(params):
    gauge = dataclasses.replace(params.gauge, adc_resolution=1e-15)  # ADC out of the way
    bridge = StrainGaugeBridge(gauge)
    bridge.calibrate()
    kappa = np.linspace(-0.05, 0.05, 11)
    # eq. (1) inverts the chain exactly: round-off only
    np.testing.assert_allclose(bridge.measure_signal(kappa), kappa, rtol=0, atol=1e-12)
    # the sign convention of eq. (1): compression at the +d_n face is kappa > 0
    U_o = bridge.output(0.01) / gauge.amplifier_gain
    assert U_o == pytest.approx(-0.01 * gauge.gauge_factor * gauge.distance
                                * gauge.excitation)


def test_bridge_samples_are_the_chain_with_one_draw_per_sample(params):
    """The bridge draws its noise in blocks: sample for sample the chain of its
    docstring with one standard-normal draw each, over more than a block and the
    calibration's 400 samples, to the last bit."""
    from lambda_exu.models.sensors import NOISE_BLOCK
    g = params.gauge
    bridge = StrainGaugeBridge(g, np.random.default_rng(11), 1e-3)
    bridge.calibrate()
    kappa = 0.02 * np.sin(np.linspace(0.0, 20.0, 2 * NOISE_BLOCK))
    got = np.array([bridge.measure(float(k)) for k in kappa])
    rng, offset, q = np.random.default_rng(11), 0.0, g.adc_resolution

    def sample(U_o):
        nonlocal offset
        offset += g.drift_rate * 1e-3
        return round((g.amplifier_gain * U_o + offset + g.noise_rms
                      * rng.standard_normal()) / q) * q
    cal = g.gauge_factor * g.calibration_strain * g.excitation
    zero = np.mean([sample(0.0) for _ in range(200)])
    gain = (np.mean([sample(cal) for _ in range(200)]) - zero) / cal
    U = np.array([sample(-g.gauge_factor * g.distance * g.excitation * k) for k in kappa])
    expected = -((U - zero) / gain) / (g.gauge_factor * g.distance * g.excitation)
    np.testing.assert_array_equal(got, expected)


def test_bridge_with_noise_within_three_sigma(params):
    gauge = dataclasses.replace(params.gauge, drift_rate=0.0)
    bridge = StrainGaugeBridge(gauge, np.random.default_rng(3))
    bridge.calibrate(n=2000)
    assert bridge.gain_estimate == pytest.approx(gauge.amplifier_gain, rel=0.01)
    # the whole chain in volts per curvature: amplifier gain times eq. (1)
    volts_per_kappa = (gauge.amplifier_gain * gauge.gauge_factor * gauge.distance
                       * gauge.excitation)
    noise = gauge.noise_rms / volts_per_kappa
    step = gauge.adc_resolution / volts_per_kappa  # ADC step in curvature [1/m]
    # Gaussian noise plus the ADC's rounding error, uniform over one step
    sigma = math.sqrt(noise**2 + step**2 / 12)
    kappa = 0.02 * np.sin(np.linspace(0, 20, 3000))
    err = bridge.measure_signal(kappa) - kappa
    # 99.73 % inside 3 sigma for a Gaussian; 3000 samples scatter that share by 0.1 %
    assert np.mean(np.abs(err) < 3 * sigma) > 0.99
    # the std of 3000 samples scatters by 1.3 %; the zero offset from 2000 noisy
    # samples (2 % of sigma) is the only bias
    assert err.std() == pytest.approx(sigma, rel=0.04)
    assert abs(err.mean()) < 0.1 * sigma


@pytest.fixture(scope="module")
def line_run(params):
    return run_closed_loop(case=1, trajectory="line-0.5", params=params)


@pytest.fixture(scope="module")
def ellipse_run(params):
    return run_closed_loop(case=1, trajectory="ellipse-2", params=params)


def test_camera_without_noise_below_quantisation_bound(params, line_run):
    cam = dataclasses.replace(params.camera, centroid_noise=0.0)
    traj = get_trajectory("line-0.5")
    r = line_run.result
    cal = calibrate_camera(cam, REFERENCE_LINE)
    meas = camera_measurement(cam, cam.fps_line, r.t, r.marker1, r.marker2, cal,
                              traj.position(0.0), r.t, r.E, traj.window[0])
    window = (r.t >= 1.0) & (r.t <= 2.0)
    # on the camera's clock, which is the simulation's here (offset 0): the
    # synchronisation's error, E's speed times the onset's, is not the pixels'
    e_cam = np.linalg.norm(meas.spline(r.t[window]) - r.E[window], axis=1)
    # rounding to whole pixels: 0.5 px per axis for the E mid-point (0.71 px), the same
    # for the translation from the start rest, and for each calibration point over the
    # 0.29 m calibration baseline scaled to the largest distance from the start
    baseline = np.linalg.norm(np.subtract(*REFERENCE_LINE))
    reach = np.linalg.norm(r.E[window] - r.E[0], axis=1).max()
    bound = cam.pixel_size * math.sqrt(0.5) * (2 + 2 * reach / baseline)
    assert e_cam.max() < bound
    assert e_cam.max() > 0  # the quantisation is really there


def test_time_offset_recovered_within_one_frame(params, line_run):
    cam = params.camera
    traj = get_trajectory("line-0.5")
    r = line_run.result
    cal = calibrate_camera(cam, REFERENCE_LINE)
    for shift in (0.0, 0.0137, 0.25):
        meas = camera_measurement(cam, cam.fps_line, r.t, r.marker1, r.marker2, cal,
                                  traj.position(0.0), r.t, r.E,
                                  traj.window[0], np.random.default_rng(1),
                                  clock_offset=shift)
        assert abs(meas.offset - shift) < 1.0 / cam.fps_line


def test_frames_on_the_camera_clock():
    """The camera exposes at whole frame periods of its own clock, so the clock offset
    decides where in the motion the frames fall (frames locked to the simulation's
    start gave every seed the same onset sampling, and one synchronisation error per
    path); each frame shows the markers at its instant on the simulation clock."""
    cam = Camera(exposure=0.0, pixel_size=1e-9, centroid_noise=0.0, rotation=0.0)
    fps = 100.0
    t = np.linspace(0.0, 1.0, 1001)
    P = np.stack([0.1 * np.sin(3 * t), 0.05 * t**2], axis=1)
    phases = []
    for offset in (0.0, 0.3 / fps, 0.71 / fps, 0.2537):
        tf, px, _ = camera_frames(cam, fps, t, P, P, clock_offset=offset)
        k = tf * fps
        np.testing.assert_allclose(k, np.round(k), rtol=0, atol=1e-9)  # whole periods
        ts = tf - offset  # on the simulation clock, all inside the run
        assert ts[0] >= t[0] and ts[-1] <= t[-1] and ts[0] < t[0] + 1 / fps
        # the markers interpolated at the frame instants, up to the 1e-9 m pixels
        expected = np.stack([np.interp(ts, t, P[:, j]) for j in range(2)], axis=1)
        np.testing.assert_allclose(px * cam.pixel_size, expected, rtol=0, atol=2e-9)
        phases.append(round((ts[0] * fps) % 1.0, 6))
    assert len(set(phases)) == 4  # each offset samples the motion at its own phase


def test_fitted_clock_removes_the_onset_rules_synchronisation_error(params, ellipse_run):
    """On ellipse-2 E starts slowly (0.04 m/s at 2 mm) and the start rest rounds to its
    pixel, so the paper's 2 mm rule finds the clock early: 3.0-5.0 ms in the four
    cases below, 0.9-7.3 ms over 60 random clock phases. Fitting the first 20 mm (with
    a translation for the rest's rounding) finds it within 0.63 ms here, 0.85 ms over
    the 60. Bounds: 1 ms, above the fit's largest of the 60; 2 ms, below the onset
    rule's error in these four cases."""
    cam = params.camera
    traj = get_trajectory("ellipse-2")
    r = ellipse_run.result
    cal = calibrate_camera(cam, REFERENCE_LINE)
    for seed, shift in enumerate((0.0, 0.004, 0.009, 0.2531)):
        err = {}
        for sync in ("onset", "fit"):
            meas = camera_measurement(cam, cam.fps_ellipse, r.t, r.marker1, r.marker2,
                                      cal, traj.position(0.0), r.t, r.E, traj.window[0],
                                      np.random.default_rng(seed), clock_offset=shift,
                                      sync=sync)
            err[sync] = abs(meas.offset - shift)
        assert err["onset"] > 2e-3 and err["fit"] < 1e-3
    with pytest.raises(MeasurementError, match="sync = 'best'; allowed: 'onset', 'fit'"):
        camera_measurement(cam, cam.fps_ellipse, r.t, r.marker1, r.marker2, cal,
                           traj.position(0.0), r.t, r.E, traj.window[0], sync="best")


def test_fitted_clock_is_searched_beyond_a_frame_at_high_frame_rates(params, ellipse_run):
    """The onset rule's error is the pixel rounding over E's speed at 2 mm, the same at
    any frame rate: at 1000 fps (exposure 0.5 ms) it is 1-6.4 ms over twelve seeds,
    and a search within a frame period of it ended on its bound. Searched over the
    reference's time to move 2 mm the fit is within 0.16 ms; bound 0.3 ms, twice
    that."""
    cam = dataclasses.replace(params.camera, exposure=0.5e-3)
    traj = get_trajectory("ellipse-2")
    r = ellipse_run.result
    cal = calibrate_camera(cam, REFERENCE_LINE)
    for seed in (1, 6, 9):  # onset 5.3, 6.4 and 6.0 ms early
        shift = np.random.default_rng(100 + seed).uniform(0.0, 1e-3)
        meas = camera_measurement(cam, 1000.0, r.t, r.marker1, r.marker2, cal,
                                  traj.position(0.0), r.t, r.E, traj.window[0],
                                  np.random.default_rng(seed), clock_offset=shift,
                                  sync="fit")
        assert abs(meas.offset - shift) < 0.3e-3


def _ramp_markers(t, t0, v, accel_time):
    """Markers 40 mm either side of an E that rests until t0 and then reaches the
    speed v [m/s] along x within accel_time [s]."""
    tau = np.clip(t - t0, 0.0, None)
    x = np.where(tau < accel_time, 0.5 * v / accel_time * tau ** 2,
                 v * (tau - 0.5 * accel_time))
    E = np.column_stack([-0.6 + x, np.full_like(t, -0.5)])
    return E, E + [0.0, 0.04], E - [0.0, 0.04]


@pytest.mark.parametrize("fps, accel_time, match", [
    (8.0, 0.05, "only 2 camera frames between 1 and 20 mm"),
    (70.0, 1e-3, "velocity hardly changes"),
])
def test_fitted_clock_refuses_starts_it_cannot_resolve(params, fps, accel_time, match):
    """A fit over fewer than three frames or over a start at nearly constant speed
    is refused (the translation absorbs the clock shift), while the onset rule
    still gives an offset for the same frames."""
    t = np.arange(0.0, 2.0, 1e-3)
    E, m1, m2 = _ramp_markers(t, 0.5, 0.1, accel_time)
    cal = calibrate_camera(params.camera, REFERENCE_LINE)
    args = (params.camera, fps, t, m1, m2, cal, E[0], t, E, 0.5)
    camera_measurement(*args, sync="onset")
    with pytest.raises(MeasurementError, match=match):
        camera_measurement(*args, sync="fit")


def test_fitted_clock_far_from_the_onset_rules_is_refused(params):
    """A fit whose best offset lies at the edge of its search window (the onset rule
    far off) is an error, not the window's edge returned as the clock."""
    from lambda_exu.models.sensors import _fitted_offset

    t = np.arange(0.0, 2.0, 1e-3)
    E, *_ = _ramp_markers(t, 0.5, 0.1, 0.3)
    tf = np.arange(0.0, 2.0, 1.0 / 70.0)
    D = np.interp(tf, t, E[:, 0] - E[0, 0])[:, None] * [1.0, 0.0]
    D_ref = E - E[0]
    assert abs(_fitted_offset(tf, D, t, D_ref, 0.004, 1.0 / 70.0)) < 1e-4
    with pytest.raises(MeasurementError, match="lies more than"):
        _fitted_offset(tf, D, t, D_ref, 0.15, 1.0 / 70.0)  # window 0.1 s


def test_camera_fit_scores_follow_the_ideal_measurement(params):
    """Unloaded ellipse-2, three seeds: the 2 mm rule's clock error at top speed makes
    the camera read e_max 3.8 mm against 0.26 mm ideal; with the fitted clock 0.73 mm,
    within pixel rounding of the ideal (the bound: twice the 0.33 mm pixel above it)."""
    metrics = {m: [run_closed_loop(case=1, trajectory="ellipse-2", params=params,
                                   measure=m, seed=seed).metrics for seed in range(3)]
               for m in ("camera", "camera-fit")}
    scores = {m: np.mean([r.e_max for r in ms]) for m, ms in metrics.items()}
    ideal = metrics["camera-fit"][0].ideal_e_max  # the same run scored exactly
    assert scores["camera-fit"] < ideal + 2 * params.camera.pixel_size
    assert scores["camera"] > 3 * scores["camera-fit"]


def test_seeds_mean_spread_and_reproducibility(params):
    summary, runs = scored_runs(1, "line-2", params=params)
    assert summary["n"] == 3 and summary["seeds"] == [0, 1, 2]
    assert summary["e_rms"]["std"] > 0  # different seeds differ
    assert summary["e_rms"]["min"] <= summary["e_rms"]["mean"] <= summary["e_rms"]["max"]
    again = run_closed_loop(case=1, trajectory="line-2", params=params, measure="camera", seed=1)
    assert again.metrics.e_rms == runs[1].metrics.e_rms  # bit-identical
    assert again.metrics.e_max == runs[1].metrics.e_max
    # the camera sees more error than the ideal measurement of the same run
    assert runs[0].metrics.e_rms > runs[0].metrics.ideal_e_rms


@pytest.mark.parametrize("make, match", [
    (lambda c, r: camera_frames(c, -100.0, r.t, r.marker1, r.marker2), "frame rate"),
    (lambda c, r: camera_frames(c, 500.0, r.t, r.marker1, r.marker2),
     "exposure .* shorter than the frame period"),
    (lambda c, r: camera_frames(c, 100.0, r.t[:0], r.marker1[:0], r.marker2[:0]),
     "empty"),
    (lambda c, r: camera_frames(c, 100.0, r.t, np.where(r.t[:, None] > 1.2, np.nan,
                                                        r.marker1), r.marker2), "NaN"),
])
def test_bad_camera_input(params, line_run, make, match):
    with pytest.raises(MeasurementError, match=match):
        make(params.camera, line_run.result)


def test_bad_parameters_and_scoring_input():
    with pytest.raises(ValueError, match="Camera.exposure"):
        Camera(exposure=0.02)
    with pytest.raises(ValueError, match="Camera.fps_line"):
        Camera(fps_line=-1.0)
    with pytest.raises(ValueError, match="StrainGauge.noise_rms"):
        StrainGauge(noise_rms=-1e-3)
    with pytest.raises(ValueError, match="empty list"):
        score([])
    with pytest.raises(MeasurementError, match="NaN"):
        StrainGaugeBridge(StrainGauge()).measure_signal(np.array([0.0, np.nan]))
