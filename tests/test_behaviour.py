"""Behavioural tests of details that used to be caught only by a stored reference run
(issue 16): camera pixels and clock, REPORT verdicts, the drive cascade's current lead,
gain scheduling, friction compensation, encoder rounding, the plant's Stribeck
friction and the LQR's Bryson weights.

Each test states its expectation independently of the code under test (a formula, a
second Exudyn evaluation or a Riccati solution) and none reads a stored run.
"""
import math
import re

import numpy as np
import pytest
import scipy.linalg as sla

from lambda_exu.controllers.cascade import CascadeGains, DriveController
from lambda_exu.controllers.cases import ControlCase
from lambda_exu.controllers.closed_loop import CascadePair, camera_error, run_closed_loop
from lambda_exu.controllers.curvature import LQR_AGGRESSIVENESS, curvature_schedule
from lambda_exu.controllers.scheduling import gain_schedule
from lambda_exu.experiments.paper import write_report
from lambda_exu.inversion.feedforward import Feedforward
from lambda_exu.inversion.trajectories import REFERENCE_LINE, TRAJECTORY_NAMES, \
    get_trajectory
from lambda_exu.models import kinematics
from lambda_exu.models.assembly import build_model
from lambda_exu.models.friction import stribeck, stribeck_scalar
from lambda_exu.models.linear import mover_mass_matrix
from lambda_exu.models.parameters import Camera, Drive
from lambda_exu.models.sensors import calibrate_camera, camera_frames
from lambda_exu.models.simulation import SimulationResult, integrate

#: values of the reference rig (docs/parameters.md), written out here so that a changed
#: default in parameters.py fails a test instead of silently changing every result
RIG_PIXEL = 0.33e-3           # camera pixel in the plane [m]
RIG_CENTROID_NOISE = 0.1      # marker centroid noise [pixel rms]
RIG_ENCODER = 1e-6            # encoder resolution [m]
RIG_IDENTIFIED = 0.9          # friction compensation: 90 % of the plant's Stribeck model
RIG_FRICTION = dict(Fc=10.0, Fs=15.0, vs=0.02, dv=15.0, v_reg=1e-4)  # plant, SI


def rig_stribeck(v):
    """The plant's Stribeck curve as the rig documentation writes it [N]."""
    f = RIG_FRICTION
    v = np.asarray(v, dtype=float)
    return ((f["Fc"] + (f["Fs"] - f["Fc"]) * np.exp(-(v / f["vs"]) ** 2))
            * np.tanh(v / f["v_reg"]) + f["dv"] * v)


class _MoverStub:
    """Stands in for the Exudyn model in the controller protocol of ``build_model``
    (``controller(model, t)`` reads ``model.mover_positions()``): movers held at
    ``s``."""

    def __init__(self, s):
        self.s = np.asarray(s, dtype=float)

    def mover_positions(self):
        return float(self.s[0]), float(self.s[1])

    def current_curvature(self):
        return 0.0

    def mover_positions_and_curvature(self):
        return (*self.mover_positions(), 0.0)


def _feedforward(t, s, v=None, i=None):
    z = np.zeros((t.size, 2))
    return Feedforward(t=t, s=s, v=z.copy() if v is None else v, a=z.copy(), F=z.copy(),
                       i=z.copy() if i is None else i, alpha=z.copy(), E=z.copy(),
                       model="test", trajectory="test")


# -- camera ------------------------------------------------------------------------
@pytest.mark.parametrize("camera, pixel", [(Camera(), RIG_PIXEL),
                                           (Camera(pixel_size=1e-3), 1e-3)])
@pytest.mark.parametrize("noisy", [False, True])
def test_camera_quantisation_statistics(camera, pixel, noisy):
    """A marker in slow uniform motion over many pixels: rounding to whole pixels leaves
    an error uniform over one pixel in each camera axis, rms |e| = p / sqrt(6); centroid
    noise of sigma pixels per axis adds 2 sigma^2 p^2. Pixels in metres through the
    scale of the reference calibration, as on the rig."""
    rng = np.random.default_rng(7) if noisy else None
    cal = calibrate_camera(camera, REFERENCE_LINE, rng)
    t = np.arange(0.0, 20.0, 1e-3)
    # 20 mm in 20 s at an angle: about 0.1 pixel per frame, no rational relation to the
    # pixel grid, so the fractional pixel positions are equidistributed
    P = np.array([-0.7, -0.4]) + np.outer(t, [7.3e-4, -6.1e-4])
    tf, px, _ = camera_frames(camera, camera.fps_line, t, P, P + [0.04, 0.0], rng)
    measured = cal.to_plane(px)
    true = np.array([np.interp(tf, t, P[:, k]) for k in range(2)]).T
    err = measured - true
    # the translation is unknown to the camera, and the calibration's scale carries a
    # rounding error of about 1 pixel over its 0.29 m baseline: remove offset and trend
    A = np.column_stack([np.ones_like(tf), tf])
    err -= A @ np.linalg.lstsq(A, err, rcond=None)[0]
    sigma = RIG_CENTROID_NOISE if noisy else 0.0
    expected = pixel * math.sqrt(1 / 6 + 2 * sigma**2)
    rms = math.sqrt(np.mean(np.sum(err**2, axis=1)))
    # about 2000 frames: the rms of a uniform error scatters by ~1 %; 3 % separates
    # 0.33 mm from 0.30 mm pixels (-9 %) and noise 0.1 px from none (+6 %)
    assert rms == pytest.approx(expected, rel=0.03)
    # and the calibration recovers the pixel size (rounding over 880 pixels)
    assert cal.scale == pytest.approx(pixel, rel=3e-3)


def _result(t, E):
    """A SimulationResult holding only what the camera looks at."""
    z2, z1 = np.zeros((t.size, 2)), np.zeros(t.size)
    half = np.array([0.02, 0.0])
    return SimulationResult(t, E, E.copy(), E.copy(), E - half, E + half, z2, z2, z2,
                            np.zeros((t.size, 0)), z1)


def test_camera_clock_synchronised_on_the_simulated_end_effector(params):
    """E lags the desired path by 100 ms (a sluggish loop). The camera measures the
    simulated E, so its error must show that lag; synchronising the video against the
    desired path instead would shift the lag away."""
    traj = get_trajectory("line-2")
    lag = 0.1
    t = np.arange(0.0, traj.t_end + 1e-9, 1e-3)
    E_d = traj.position(t)
    E = traj.position(np.clip(t - lag, 0.0, None))
    true = np.linalg.norm(E - E_d, axis=1)
    window = (t >= traj.window[0]) & (t <= traj.window[1])
    for seed in range(3):
        e = camera_error(params, traj, _result(t, E), E_d, np.random.default_rng(seed))
        ok = window & np.isfinite(e)
        assert ok.sum() > 0.9 * window.sum()
        # camera error: pixels (0.33 mm) plus the 2 mm rule's timing error (a few ms
        # at the slow onset) times the speed; measured up to 0.73 mm over these seeds,
        # 2x margin. The lag itself is 30 mm, which the wrong clock would hide
        assert np.abs(e[ok] - true[ok]).max() < 1.5e-3
        assert e[ok].max() == pytest.approx(true[window].max(), rel=0.05)


# -- REPORT.md verdicts ------------------------------------------------------------
def _report_rows(agree: bool):
    """Synthetic tables in which every claim of the report holds (or fails)."""
    good, bad = (1.0, 2.0) if agree else (2.0, 1.0)  # "better" is smaller
    # e_rms [mm] per case; line-0.5 and the ellipse: cases 1 and 3 beat the rigid case
    # 4; line-2: case 1 beats line-0.5's case 1, the rigid case 4 beats case 3
    fast = {1: 1.0, 2: 1.5, 3: 1.5, 4: 2.0} if agree else {1: 3.0, 2: 1.5, 3: 3.5, 4: 2.0}
    slow = {1: 0.5, 2: 0.6, 3: 2.0, 4: 1.0} if agree else {1: 4.0, 2: 0.6, 3: 2.0, 4: 3.0}
    table1 = []
    for name in TRAJECTORY_NAMES:
        for case, v in (slow if name == "line-2" else fast).items():
            table1.append({"trajectory": name, "case": case, "e_rms": v * 1e-3,
                           "e_rms_std": 0.0, "e_max": 2 * v * 1e-3,
                           "ideal_e_rms": v * 1e-3, "ideal_e_max": 2 * v * 1e-3})
    fig5, fig6 = [], []
    for name in TRAJECTORY_NAMES:
        for case, v in ((1, good), (2, bad)):
            fig5.append({"trajectory": name, "case": case, "e_rms": v * 1e-4,
                         "e_max": v * 1e-4})
            fig6.append({"trajectory": name, "case": case, "mover1_e_rms": v * 1e-5,
                         "mover2_e_rms": 2 * v * 1e-5})
    fig11 = []
    for name, load in (("line-0.5", 0.4), ("line-0.5", 0.0), ("ellipse-2", 0.0)):
        for cc in ("off", "p", "lqr"):
            v = 1.5 if cc == "off" else (good if cc == "p" else 0.9 * good + 0.1 * bad)
            fig11.append({"trajectory": name, "load": load, "curvature": cc,
                          "e_rms": v * 1e-3, "e_rms_std": 0.0, "e_max": 10 * v * 1e-3,
                          "e_max_std": 0.0, "end_overshoot": 5 * v * 1e-3,
                          "ideal_e_rms": v * 1e-3, "ideal_e_max": 10 * v * 1e-3,
                          "settling_time": v, "settled": True, "kappa_max": 0.1})
    return table1, fig5, fig6, fig11


def _verdicts(path):
    """(verdict, claim text with its numbers) of every claim line."""
    return re.findall(r"^- \*\*(agrees|does not agree)\*\*: (.*)$", path.read_text(),
                      re.M)


@pytest.mark.parametrize("agree", [True, False])
def test_report_verdicts_follow_the_numbers(tmp_path, params, agree):
    rows = _report_rows(agree)
    verdicts = _verdicts(write_report(tmp_path, *rows, seeds=(0,), params=params))
    assert len(verdicts) == 22
    wrong = [text for v, text in verdicts if (v == "agrees") != agree]
    assert not wrong, f"verdicts against the numbers: {wrong}"


def test_report_unsettled_run_does_not_shorten_the_vibration(tmp_path, params):
    table1, fig5, fig6, fig11 = _report_rows(True)
    for r in fig11:
        if r["curvature"] == "p" and r["load"] == 0.4:
            r["settled"] = False  # shorter time, but only a lower bound
    claim = "with the 0.4 kg load, P curvature control shortens the residual vibration"
    verdicts = [v for v, text in _verdicts(
        write_report(tmp_path, table1, fig5, fig6, fig11, (0,), params))
        if text.startswith(claim)]
    assert verdicts == ["does not agree"]


# -- drive cascade -----------------------------------------------------------------
NO_EXTRAS = ControlCase(0, False, False, CascadeGains(Pp=18.33, Pv=5.0, Iv=400.0),
                        "elastic")


def test_current_feedforward_arrives_in_the_middle_of_the_held_step(params, pose_s):
    """Mover at its reference, so the loops are idle: the mean current over each held
    step must equal the feedforward current at the middle of that step, through the
    0.5 ms current lag (exact for a ramp once the lag's transient has decayed)."""
    h = params.drive.sample_time
    kF = params.drive.force_constant
    t = np.arange(0.0, 0.2 + h / 2, h)
    slope = np.array([50.0, -30.0])  # A/s, below the 15 A limit over 0.2 s
    ff = _feedforward(t, np.tile(pose_s[0], (t.size, 1)), i=np.outer(t, slope))
    ctrl = CascadePair(params, NO_EXTRAS, ff, h, quantise=False)
    stub = _MoverStub(pose_s[0])
    F = np.array([ctrl(stub, tk) for tk in t[:150]])
    expected = np.outer(t[:150] + h / 2, slope)
    # after 20 steps the lag's transient is e^-40; the rest is round-off. Without the
    # lead the current would be (h/2 + tau) * slope = 0.05 A late
    np.testing.assert_allclose(F[20:] / kF, expected[20:], rtol=0, atol=1e-9)


def test_samples_off_the_grid_are_counted(params, pose_s):
    """Steps that arrive half a step late (after Exudyn halved one) are samples off the
    controller's grid; substeps between grid points are held, not counted."""
    h = params.drive.sample_time
    t = np.arange(0.0, 0.05 + h / 2, h)
    ff = _feedforward(t, np.tile(pose_s[0], (t.size, 1)))
    ctrl = CascadePair(params, NO_EXTRAS, ff, h, quantise=False)
    stub = _MoverStub(pose_s[0])
    # a halved step at 2 h, then full steps again: shifted by h / 2 from there on
    for tk in (0.0, h / 2, h, 2 * h, 2.5 * h, 3.5 * h, 4.5 * h):
        ctrl(stub, tk)
    assert ctrl.off_grid_samples == 2  # 3.5 h and 4.5 h; h / 2 and 2.5 h are held


@pytest.mark.parametrize("v", [0.002, 0.02, 0.06, -0.035])
def test_friction_compensation_is_90_percent_of_the_plant_at_the_desired_velocity(
        params, pose_s, v):
    """The compensation adds 90 % of the plant's Stribeck force at the feedforward's
    velocity; the measured velocity (zero here) must not enter."""
    h = params.drive.sample_time
    t = np.arange(0.0, 0.05 + h / 2, h)
    vel = np.tile([v, -v], (t.size, 1))
    ff = _feedforward(t, np.tile(pose_s[0], (t.size, 1)), v=vel)
    comp = ControlCase(0, False, True, NO_EXTRAS.gains, "elastic")
    ctrl = CascadePair(params, comp, ff, h, quantise=False)
    stub = _MoverStub(pose_s[0])
    F = [ctrl(stub, tk) for tk in t[:40]][-1]  # current loop settled (e^-78)
    np.testing.assert_allclose(F, RIG_IDENTIFIED * rig_stribeck([v, -v]), rtol=1e-9)
    plain = CascadePair(params, NO_EXTRAS, ff, h, quantise=False)
    assert [plain(stub, tk) for tk in t[:40]][-1] == (0.0, 0.0)


def test_encoder_rounds_to_whole_micrometres(params):
    """The quantised controller must act exactly as an unquantised one fed the
    positions rounded to the nearest micrometre."""
    h = params.drive.sample_time
    gains = NO_EXTRAS.gains
    k = np.arange(400)
    # sub-micrometre positions around a slow ramp, rounding up and down
    s = 1e-6 * (0.37 * k + 1.3 * np.sin(0.7 * k))
    r = s + 2e-6 * np.cos(0.05 * k)
    enc = DriveController(Drive(), h, 0.0, quantise=True)
    ideal = DriveController(Drive(), h, 0.0, quantise=False)
    raw = DriveController(Drive(), h, 0.0, quantise=False)
    out_enc = [enc.update(a, b, 0.0, gains) for a, b in zip(s, r)]
    out_ideal = [ideal.update(RIG_ENCODER * round(a / RIG_ENCODER), b, 0.0, gains)
                 for a, b in zip(s, r)]
    out_raw = [raw.update(a, b, 0.0, gains) for a, b in zip(s, r)]
    # round-off of the rounding itself only (forces are ~0.1-10 N here)
    np.testing.assert_allclose(out_enc, out_ideal, rtol=0, atol=1e-9)
    assert np.abs(np.subtract(out_enc, out_raw)).max() > 0.01  # quantisation is there


# -- gain scheduling ---------------------------------------------------------------
def _rigid_mass(params, s_sum, **kw):
    model = build_model(params, s0=(s_sum / 2, s_sum / 2), actuation="force",
                        flexible=False, sensors=False, **kw)
    return mover_mass_matrix(model)


def test_gain_schedule_divides_Pp_and_multiplies_Iv_by_the_mass_ratio(params):
    gs = gain_schedule(params)
    nominal = NO_EXTRAS.gains
    pose = kinematics.inverse(params, params.long_link.damping_pose)
    m_n = np.diag(_rigid_mass(params, float(pose.s1 + pose.s2)))
    for j in (3, 30, 60, 97):  # grid points: the schedule is exact there
        s_sum = float(gs.sums[j])
        m = np.diag(_rigid_mass(params, s_sum))  # effective masses from Exudyn
        for k in (0, 1):
            g = gs.gains(nominal, k, s_sum)
            ratio = m[k] / m_n[k]
            # two evaluations of the same rigid model (virtual work and Exudyn)
            assert g.Pp == pytest.approx(nominal.Pp / ratio, rel=1e-6)
            assert g.Iv == pytest.approx(nominal.Iv * ratio, rel=1e-6)
            assert g.Pv == nominal.Pv
    assert abs(np.diag(_rigid_mass(params, float(gs.sums[97])))[0] / m_n[0] - 1) > 0.05


# -- plant friction ----------------------------------------------------------------
def test_stribeck_functions_match_the_rig_curve(params):
    v = np.array([-0.3, -0.02, -1e-3, -5e-5, 0.0, 3e-5, 1e-3, 0.01, 0.02, 0.05, 0.3])
    np.testing.assert_allclose(stribeck(params.friction, v), rig_stribeck(v), rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose([stribeck_scalar(params.friction, x) for x in v],
                               rig_stribeck(v), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(stribeck(params.friction, v, RIG_IDENTIFIED),
                               RIG_IDENTIFIED * rig_stribeck(v), rtol=1e-12, atol=1e-12)


def test_plant_rails_resist_with_the_stribeck_curve(params, pose_s):
    """Rigid model, both movers prescribed so that the mechanism translates rigidly
    (s1 + s2 constant) at piecewise-constant speeds: no inertia forces, so each drive's
    force is the rail friction at its own velocity."""
    h = 1e-3
    levels = [0.004, 0.02, 0.05, -0.03]
    seg = 0.12  # s per level: 40 ms smooth change, then constant speed
    tt = np.arange(0.0, seg * len(levels) + h / 2, h / 10)
    v = np.zeros_like(tt)
    prev = 0.0
    for n, lv in enumerate(levels):
        tau = np.clip((tt - n * seg) / 0.04, 0.0, 1.0)
        on = tt >= n * seg
        v[on] = prev + (lv - prev) * (3 * tau[on] ** 2 - 2 * tau[on] ** 3)
        prev = lv
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(tt))])
    s1, s2 = pose_s[0]

    def motion(t):
        d = float(np.interp(t, tt, x))
        return s1 + d, s2 - d
    model = build_model(params, s0=pose_s[0], motion=motion, flexible=False,
                        friction=params.friction)
    res = integrate(model, tt[-1], h)
    for n, lv in enumerate(levels):
        k = np.argmin(np.abs(res.t - (n + 1) * seg + 0.01))  # 70 ms into the level
        assert res.v[k] == pytest.approx([lv, -lv], rel=1e-6)
        # rounding of the prescribed positions and the integrator's numerical damping
        # of the velocity jump's transient: far below the 10-15 N levels
        np.testing.assert_allclose(res.F[k], rig_stribeck([lv, -lv]), rtol=1e-4)


# -- curvature LQR -----------------------------------------------------------------
def test_lqr_gains_use_bryson_weights_on_the_right_states(params):
    """Position scale 5e-3, rate scale 0.07 1/s: Q = diag(1/5e-3^2, 1/0.07^2). The gains
    must be the Riccati solution of eq. (10) with these weights and the schedule's R."""
    x_max = (5e-3, 0.07)
    # called as CurvatureController calls it, so the two share the schedule's cache
    sch = curvature_schedule(params, x_max, 1.0, LQR_AGGRESSIVENESS)
    m = sch.mode
    Q = np.diag([1 / x_max[0] ** 2, 1 / x_max[1] ** 2])
    for j in (0, 25, 50, 75, 100):
        A = np.array([[0.0, 1.0], [-m.k_m[j], -m.d_m[j]]])
        B = np.array([[0.0], [-m.r[j]]])
        P = sla.solve_continuous_are(A, B, Q, np.array([[sch.R]]))
        K = (B.T @ P / sch.R).ravel()
        # two Riccati solvers on the same 2 x 2 problem: round-off
        np.testing.assert_allclose(sch.k_lqr[j], K, rtol=1e-6)
    swapped = np.diag(np.diag(Q)[::-1])
    A = np.array([[0.0, 1.0], [-m.k_m[50], -m.d_m[50]]])
    B = np.array([[0.0], [-m.r[50]]])
    K_sw = (B.T @ sla.solve_continuous_are(A, B, swapped, np.array([[sch.R]])) /
            sch.R).ravel()
    assert np.abs(K_sw - sch.k_lqr[50]).max() > 0.1 * np.abs(sch.k_lqr[50]).max()


def test_controller_samples_stay_on_the_grid_when_exudyn_shortens_steps(params):
    """With the 0.4 kg load, line-0.5's stick-slip makes Exudyn shorten steps (more
    steps than the grid has); no step crosses a sample time, so every sample is on the
    grid (before, about half of this run's samples came half a step late). Also with
    an end off the grid (it used to leave slivers of steps and fail) and with
    substeps."""
    h = params.drive.sample_time
    run = run_closed_loop(case=1, trajectory="line-0.5", load=0.4, params=params,
                          t_end=2.0005)
    assert run.result.solver.steps > round(2.0 / h) + 10
    assert run.metrics.off_grid_samples == 0
    assert run.t[-1] == pytest.approx(2.001)  # the end rounded up onto the grid
    run = run_closed_loop(case=1, trajectory="line-0.5", load=0.4, params=params,
                          t_end=2.0, substeps=3)
    assert run.metrics.off_grid_samples == 0


def test_sample_grid_is_validated(params):
    with pytest.raises(ValueError, match="sample_grid= applies to a controller"):
        build_model(params, actuation="force", sample_grid=(0.0, 1e-3))
    with pytest.raises(ValueError, match="period"):
        build_model(params, actuation="force", controller=lambda m, t: (0.0, 0.0),
                    sample_grid=(0.0, 0.0))
