"""End-effector feedback on the estimated E: design model, closed-loop design, and the
issue's targets in closed loop (ideal E; the camera adds its own ~0.4 mm)."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from lambda_exu.controllers.closed_loop import run_closed_loop
from lambda_exu.inversion.cache import cached_feedforward
from lambda_exu.controllers.curvature import design_mode
from lambda_exu.controllers.ee_feedback import (EEFeedbackDesign, design_system,
                                                ee_design_model, ee_schedule)
from lambda_exu.experiments.beyond import settling_time, stiffer_plant

TRAJ = "line-0.5"
#: the runs end 0.6 s after the motion (1.5 s): the metrics' window and the 0.5 s
#: settling check end before, and a shorter run keeps the module fast
T_END = 2.1


@pytest.fixture(scope="module")
def ff(params):
    return cached_feedforward(params, TRAJ, "elastic", params.drive.sample_time)


@pytest.fixture(scope="module")
def runs(params, ff):
    """Case 1 at 0.2 and 0.4 kg with each controller (ideal measurement, seed 0)."""
    out = {}
    for load in (0.2, 0.4):
        for label, kw in (("off", {}), ("p", {"curvature": "p"}),
                          ("lqr", {"curvature": "lqr"}), ("ee", {"feedback": "ee"})):
            out[load, label] = run_closed_loop(case=1, trajectory=TRAJ, load=load, params=params,
                                        feedforward=ff, t_end=T_END, **kw)
    return out


def test_a_saved_run_loads_back_whole(runs, tmp_path):
    """Run.load gives back what Run.save wrote: every signal bit for bit, the
    estimate, the metrics and settings, the feedforward (computed again on the
    recorded model), the meta as JSON holds it; it plots. Before 0.8.4 a saved run
    could be read only as arrays (storage.load_npz) or drawn (animate --run)."""
    import lambda_exu as lx
    from lambda_exu.exceptions import ParameterError
    from lambda_exu.storage import from_json, load_npz, save_npz_atomic, to_json

    run = runs[0.4, "ee"]
    folder = run.save(tmp_path / "run", plots=False)
    back = lx.Run.load(folder)
    for name in ("t", "E", "J", "J_short", "marker1", "marker2", "s", "v", "F",
                 "q_modal", "kappa"):
        np.testing.assert_array_equal(getattr(back.result, name), getattr(run.result, name))
    for name in ("E_desired", "e", "s_ff", "i", "s_cc"):
        np.testing.assert_array_equal(getattr(back, name), getattr(run, name))
    for name in ("t", "E", "E_t", "P_E", "q_e", "mass", "bias", "nis"):
        np.testing.assert_array_equal(getattr(back.estimate, name),
                                      getattr(run.estimate, name))
    assert back.estimate.meta == from_json(to_json(run.estimate.meta))
    assert back.metrics == run.metrics and back.settings == run.settings
    assert back.meta == from_json(to_json(run.meta))  # tuples as JSON's lists
    assert back.result.meta == from_json(to_json(run.result.meta))
    np.testing.assert_array_equal(back.ff.s, run.ff.s)
    assert back.result.solver is None and repr(back) == repr(run)
    assert len(back.plot(tmp_path / "plots")) == 4
    with pytest.raises(ParameterError, match=r"holds no run.npz; allowed: a folder "):
        lx.Run.load(tmp_path / "plots")
    # a file's name would have become a folder
    with pytest.raises(ParameterError, match=r"^Run.save writes a folder \(run.npz, run.json, "
                                             r"feedforward.npz, PNGs inside\), but '.*x.npz' "
                                             r"names a .npz file"):
        run.save(tmp_path / "x.npz")
    with pytest.raises(ParameterError, match=r"^Run.plot writes a folder \(PNGs inside\)"):
        run.plot(tmp_path / "plots.png")
    assert not (tmp_path / "x.npz").exists() and not (tmp_path / "plots.png").exists()
    assert run.save(f"{tmp_path / 'v.png'}/", plots=False).is_dir()  # a slash: a folder
    arrays, meta = load_npz(folder / "run.npz")  # as 0.8.3 wrote it
    del arrays["J"], arrays["J_short"], meta["simulation"]
    save_npz_atomic(tmp_path / "old" / "run.npz", arrays, meta)
    with pytest.raises(ParameterError, match=r"lacks \['J', 'J_short', 'simulation'\]: "
                                             r"saved before 0.8.4"):
        lx.Run.load(tmp_path / "old")
    # run.npz copied alone: the cache's feedforward, which is the one it followed here
    (tmp_path / "alone").mkdir()
    (tmp_path / "alone" / "run.npz").write_bytes((folder / "run.npz").read_bytes())
    np.testing.assert_array_equal(lx.Run.load(tmp_path / "alone").ff.s, run.ff.s)
    assert repr(lx.Run.load(folder / "run.npz")) == repr(run)  # the file itself too
    # the plain result's loader named neither the file nor Run.load
    with pytest.raises(ParameterError, match=r"run.npz' is a closed-loop run's file: "
                                             r"lambda_exu.Run.load reads its folder$"):
        lx.SimulationResult.load(folder / "run.npz")
    # a feedforward of its own (a finer grid): the one the run followed, not the cache's
    ff = lx.rigid_feedforward(lx.ManipulatorParameters(), "line-2", dt=5e-4)
    # ... and a case of its own
    case = lx.ControlCase(9, True, True, lx.CascadeGains(Pp=20.0, Pv=5.0, Iv=300.0), "rigid")
    own = run_closed_loop(case=case, trajectory="line-2", feedforward=ff)
    back = lx.Run.load(own.save(tmp_path / "own", plots=False))
    assert back.settings == own.settings and back.metrics == own.metrics
    (tmp_path / "own" / "feedforward.npz").unlink()  # ... which the cache does not give
    with pytest.raises(ParameterError, match=r"lacks feedforward.npz, and the cache's "
                                             r"feedforward for the run's model is not"):
        lx.Run.load(tmp_path / "own")
    np.testing.assert_array_equal(back.ff.t, ff.t)
    np.testing.assert_array_equal(back.ff.i, ff.i)
    # a trajectory of its own: a file keeps its name, not its path function
    mine = lx.line((-0.62, -0.45), (-0.72, -0.30), 0.6, name="line-0.6")
    run_mine = run_closed_loop(case=4, trajectory=mine)
    run_mine.save(tmp_path / "mine", plots=False)
    with pytest.raises(ParameterError, match=r"is a run of a trajectory of its own "
                                             r"\('line-0.6'\); pass it: Run.load\(folder, "
                                             r"trajectory=\.\.\.\)$"):
        lx.Run.load(tmp_path / "mine")
    with pytest.raises(ParameterError, match=r"^trajectory 'line-2' is not the one the run "
                                             r"followed \('line-0.6'\)$"):
        lx.Run.load(tmp_path / "mine", trajectory="line-2")
    other = lx.line((-0.62, -0.45), (-0.72, -0.40), 0.9, name="line-0.6")  # the name only
    with pytest.raises(ParameterError, match=r"^trajectory 'line-0.6' is not the one the run "
                                             r"followed \('line-0.6', its desired E [\d.]+ mm "
                                             r"off\)$"):
        lx.Run.load(tmp_path / "mine", trajectory=other)
    back = lx.Run.load(tmp_path / "mine", trajectory=mine)
    assert back.settings.trajectory is mine and back.metrics == run_mine.metrics
    # a feedforward.npz of another path is not the run's
    (tmp_path / "mine" / "feedforward.npz").write_bytes((folder / "feedforward.npz")
                                                        .read_bytes())
    with pytest.raises(ParameterError, match=r"feedforward.npz' is the elastic feedforward "
                                             r"of 'line-0.5', but the run followed the "
                                             r"rigid one of 'line-0.6'"):
        lx.Run.load(tmp_path / "mine", trajectory=mine)


def test_a_run_records_the_loops_settings(runs):
    """run.meta (and so run.json) holds the estimator's settings and the design an EE
    run used; a run without the loop has neither."""
    import dataclasses

    from lambda_exu import EstimatorSettings

    meta = runs[0.4, "ee"].meta
    assert meta["ee_design"] == dataclasses.asdict(EEFeedbackDesign())
    assert meta["estimator"] == dataclasses.asdict(EstimatorSettings())
    assert "ee_design" not in runs[0.4, "lqr"].meta
    assert "estimator" not in runs[0.4, "lqr"].meta


def test_the_loops_estimate_is_consistent_through_and_after_the_motion(runs):
    """With the loop holding E the loaded estimate stays consistent in the 0.5 s after
    the motion too, where an observed load swings freely (test_estimation.py): share
    beyond the chi-square(2) 99 % quantile and mean NEES as there."""
    q99 = chi2.ppf(0.99, 2)
    for load in (0.2, 0.4):
        run = runs[load, "ee"]
        est = run.estimate
        w = (est.t >= 1.0) & (est.t <= 2.0)  # the motion 1-1.5 s and 0.5 s after it
        nees = est.nees(run.t, run.result.E)[w]
        # no sample beyond it measured (seeds 0-2), mean 1.2-1.3 at 0.4 kg
        assert np.mean(nees > q99) < 0.05
        assert 1.0 <= nees.mean() <= 4.0


def test_design_model_first_mode_matches_curvature_design(params):
    """The EE design model's first mode (own code path: generalized symmetric eigenproblem
    on the projected mass matrix) equals the curvature controller's (Cholesky, modal
    transformation) over the stroke, and so do the modal inputs (up to the sign)."""
    mode = design_mode(params)
    sums = mode.sums[::10]
    m = ee_design_model(params, sums)
    # angles by Newton here, closed-form kinematics and explicit inverses there
    np.testing.assert_allclose(m.f_hz, mode.f_hz[::10], rtol=1e-8)
    np.testing.assert_allclose(np.abs(m.b), np.abs(mode.b_m[::10]), rtol=1e-7, atol=1e-12)


def test_gains_stabilise_lighter_plants_over_stroke_and_loads(params):
    """Every scheduled gain gives a stable closed loop on its own design model and on
    every lighter one over the stroke (a load estimate above the true load is safe;
    below it, the loop relies on learning the load quickly: module docstring)."""
    sch = ee_schedule(params)
    for a in range(len(sch.loads)):
        for b, m in enumerate(sch.models[:a + 1]):
            for j in range(m.sums.size):
                sys = design_system(m, j)
                worst = np.linalg.eigvals(sys.A - sys.B @ sch.K[a, j]).real.max()
                assert worst < 0, (sch.loads[a], sch.loads[b], m.sums[j])


def test_gains_can_be_scheduled_at_the_load_upper_bound(params, ff):
    """With ``load_margin`` the gains sit that many standard deviations above the
    estimated load: before the load is learnt (prior 0.5 kg std) the heaviest of the
    grid; the default (0) schedules at the estimate itself."""
    from lambda_exu.controllers.ee_feedback import EEFeedbackController
    from lambda_exu.models.sensors import StrainGaugeBridge
    h, bridge = params.drive.sample_time, StrainGaugeBridge(params.gauge)
    # engaged from the first sample: the update below is one at rest
    ctrl = EEFeedbackController(params, ff, h, bridge,
                                EEFeedbackDesign(load_margin=2.0, engage_at_motion=False))
    assert ctrl.gain_load >= max(ee_schedule(params).loads)
    est, im = ctrl.estimator, ctrl.estimator.layout.mass
    est.x[im], est.P[im, im] = 0.3, 0.01**2
    assert ctrl.gain_load == pytest.approx(0.3 + 2.0 * 0.01)
    assert EEFeedbackController(params, ff, h, bridge).gain_load == 0.0
    # and the update schedules its gains there: its acceleration is the LQR step's
    # at the margin's load (from the first sample's state), not at the estimate's
    from lambda_exu.controllers import ee_feedback as eef
    s0 = (float(ff.s[0, 0]), float(ff.s[0, 1]))
    # encoder readings a few micrometres off the feedforward: a deviation to correct
    ctrl.update(0.0, 0, (s0[0] + 3e-6, s0[1] - 2e-6), 0.0, s0, sum(s0), (0.0, 0.0))

    def step_at(load):
        return eef._lqr_acceleration(ctrl._table, *eef._grid(ctrl._const, sum(s0), load),
                                     est.x, ctrl.y_ff[0], np.zeros(8), np.zeros(2),
                                     np.zeros(2), ctrl._kf, ctrl._cf)
    np.testing.assert_array_equal(ctrl.a, step_at(ctrl.gain_load))  # the same sums
    assert not np.allclose(ctrl.a, step_at(float(est.x[im])), rtol=1e-3, atol=0)


def test_design_is_validated():
    with pytest.raises(ValueError, match="EEFeedbackDesign.acceleration"):
        EEFeedbackDesign(acceleration=0.0)
    # a release bound inside the band would release a hold as it latches
    with pytest.raises(ValueError, match=r"EEFeedbackDesign.release_band = 4e-05 m is "
                       r"below hold_band = 5e-05 m; allowed: release_band >= hold_band"):
        EEFeedbackDesign(release_band=4e-5)
    # a wider band alone names the bound the user did not set, and how to fix it
    with pytest.raises(ValueError, match=r"release_band = 0.00015 m is below hold_band "
                       r"= 0.0002 m.*\(set both\)"):
        EEFeedbackDesign(hold_band=2e-4)
    with pytest.raises(ValueError, match=r"release_band = -1.0 is outside the allowed range \[0, inf\)"):
        EEFeedbackDesign(release_band=-1.0)
    EEFeedbackDesign(hold_band=2e-4, release_band=2e-4)


@pytest.mark.parametrize("load", [0.2, 0.4])
def test_beats_curvature_control(runs, load):
    """e_max and the end overshoot below no curvature control, P and LQR (issue)."""
    ee = runs[load, "ee"].metrics
    for other in ("off", "p", "lqr"):
        m = runs[load, other].metrics
        assert ee.e_max < m.e_max, other
        assert ee.end_overshoot < m.end_overshoot, other


def test_loaded_targets(runs):
    """0.4 kg: e_max <= 15 mm, end overshoot <= 8 mm, E within 1 mm of the end point
    within 0.5 s after the motion (issue targets, here with the ideal measurement)."""
    run = runs[0.4, "ee"]
    assert run.metrics.e_max <= 15e-3
    assert run.metrics.end_overshoot <= 8e-3
    assert settling_time(run) <= 0.5
    assert run.metrics.estimate_mass_end == pytest.approx(0.4, rel=0.1)


@pytest.fixture(scope="module")
def unloaded(params, ff):
    """Unloaded EE runs on the exact feedforward, three gauge-noise seeds."""
    return [run_closed_loop(case=1, trajectory=TRAJ, params=params, feedforward=ff,
                            feedback="ee", seed=seed, t_end=T_END) for seed in (0, 1, 2)]


def test_no_load_keeps_the_exact_feedforward(unloaded):
    """Without load: ideal e_rms <= 0.1 mm, mean of three gauge-noise seeds (issue
    target; case 1 alone 0.038 mm, measured 0.024 mm; 0.11-0.15 mm when nothing held
    the corrections at rest)."""
    assert np.mean([r.metrics.e_rms for r in unloaded]) <= 1e-4


def test_no_load_e_max_stays_that_of_the_feedforward(params, ff, unloaded):
    """Without load the loop does not spoil the exact feedforward's e_max: mean of
    three seeds below 1.15 times case 1 alone (measured 0.058 against 0.087 mm; 0.094
    before the in-position hold ended the limit cycle after the motion, 0.13 while
    the estimator took the drives' friction compensation of the corrections' rate at
    rest for a force on the movers)."""
    off = run_closed_loop(case=1, trajectory=TRAJ, params=params, feedforward=ff,
                          t_end=T_END)
    assert np.mean([r.metrics.e_max for r in unloaded]) < 1.15 * off.metrics.e_max


def _motion_start(run) -> float:
    return float(run.ff.t[np.flatnonzero(np.abs(run.ff.a).max(axis=1) > 0)[0]])


def test_loop_engages_with_the_motion(unloaded):
    """By default the corrections start with the motion: zero at rest before it (where
    they only made the drives stick and slip), nonzero once it has begun."""
    for run in unloaded:
        before = run.t < _motion_start(run)
        assert np.all(run.s_cc[before] == 0.0)
        # ten encoder counts: measured 60 um unloaded on the exact feedforward
        assert np.abs(run.s_cc[~before]).max() > 1e-5


def test_corrections_stay_put_while_the_drives_stick(params, ff):
    """Engaged from the start, before the motion E rests on the exact feedforward and
    the drives stick: the corrections stay within 50 um (measured 16-18 um; without
    the pull towards the movers 70-121 um, without the integrator's deadband
    103-142 um)."""
    design = EEFeedbackDesign(engage_at_motion=False)
    for seed in (0, 1, 2):
        run = run_closed_loop(case=1, trajectory=TRAJ, params=params, feedforward=ff,
                              feedback="ee", ee_design=design, seed=seed, t_end=T_END)
        before = run.t < _motion_start(run)
        assert np.abs(run.s_cc[before]).max() < 50e-6


def test_stiffer_plant(params, ff):
    """A 5 % stiffer link than the model (feedforward and EE design nominal): e_max
    below case 1 without feedback, in ideal E (0.68 against 0.77 mm) and with the
    camera's fitted clock over three seeds (0.66 against 0.95 mm over this 2.1 s run;
    seed by seed it does not always hold: seed 4 reads 0.84 against 0.71. The paper's
    2 mm rule adds a synchronisation error that reverses the mean, 1.38 against
    1.24; over 30 seeds of the 3 s run it reads -0.02 +- 0.21 mm at 95 %, not resolved,
    while the fitted clock reads -0.19 +- 0.06 mm)."""
    stiff = stiffer_plant(params, 1.05)
    e_max = {}
    for feedback in ("off", "ee"):
        runs = [run_closed_loop(case=1, trajectory=TRAJ, params=params, plant=stiff,
                                feedforward=ff, feedback=feedback, t_end=T_END,
                                measure="camera-fit", seed=seed) for seed in (0, 1, 2)]
        e_max[feedback] = (runs[0].metrics.ideal_e_max,
                           np.mean([r.metrics.e_max for r in runs]))
    assert e_max["ee"][0] < e_max["off"][0] and e_max["ee"][1] < e_max["off"][1]


def test_stiffer_plant_with_the_accelerometer(params, ff):
    """The same 5 % stiffer link with the optional accelerometer at E: the reading
    sees the link's own E, and the loop gains 0.33-0.40 mm in ideal E (0.37-0.44
    against 0.77 mm, seeds 0-2) instead of 0.09, which the camera resolves with the
    paper's 2 mm rule as well: mean e_max over seeds 0-2 0.97 against 1.24 mm on this
    2.1 s run (lower in each of seeds 0-9; 30 seeds of the 3 s run: -0.15 +- 0.11 mm
    at 95 %, lower in 25). Ideal bound: 0.65 of no feedback, above the measured
    0.49-0.57."""
    stiff = stiffer_plant(params, 1.05)
    runs = {fb: [run_closed_loop(case=1, trajectory=TRAJ, params=params, plant=stiff,
                                 feedforward=ff, t_end=T_END, measure="camera",
                                 seed=seed, **kw) for seed in (0, 1, 2)]
            for fb, kw in (("off", {}), ("ee", {"feedback": "ee", "accelerometer": True}))}
    off, ee = runs["off"], runs["ee"]
    assert np.mean([r.metrics.e_max for r in ee]) < np.mean([r.metrics.e_max for r in off])
    for r_ee, r_off in zip(ee, off):
        assert r_ee.metrics.ideal_e_max < 0.65 * r_off.metrics.ideal_e_max


def test_in_position_hold_ends_the_limit_cycle_at_rest(params, ff):
    """Unloaded, three gauge-noise seeds, from 0.5 s after the motion: without the
    in-position hold the loop and the rail stiction settle into an 8 Hz limit cycle
    (corrections 0.25-0.27 mm peak to peak, E 0.046 mm off on average, e_max 0.088
    mm; case 1 alone 0.022 and 0.087 mm). With it the corrections stop in every seed
    (with a release bound of twice the band seed 0 was released by the movers' creep
    and cycled again): E 0.025 mm off on average, e_max 0.058 mm. The bounds sit
    halfway between the measured values."""
    runs = {band: [run_closed_loop(case=1, trajectory=TRAJ, params=params, feedforward=ff,
                                   feedback="ee", seed=seed, t_end=3.0,
                                   ee_design=EEFeedbackDesign(hold_band=band))
                   for seed in (0, 1, 2)]
            for band in (EEFeedbackDesign().hold_band, 0.0)}
    held, free = runs

    def after(r):
        return r.t >= 2.0

    e = {b: np.mean([np.linalg.norm(r.result.E - r.E_desired, axis=1)[after(r)].mean()
                     for r in rs]) for b, rs in runs.items()}
    e_max = {b: np.mean([r.metrics.e_max for r in rs]) for b, rs in runs.items()}
    still = {b: sum(np.ptp(r.s_cc[after(r)], axis=0).max() == 0.0 for r in rs)
             for b, rs in runs.items()}
    assert still[free] == 0 and e[free] > 0.04e-3
    assert still[held] == 3 and e[held] < 0.035e-3 and e_max[held] < 0.075e-3


def test_in_position_hold_releases(params, ff):
    """A held loop resumes when E is out of position (here: the estimator at the
    start pose against the end point) or when a motion begins, and holds no second
    time in the same rest."""
    from lambda_exu.controllers.ee_feedback import EEFeedbackController
    from lambda_exu.models.sensors import StrainGaugeBridge
    h, s0 = params.drive.sample_time, (float(ff.s[0, 0]), float(ff.s[0, 1]))
    end = ff.t.size - 1
    for j, rest in ((end, True), (0, False)):
        ctrl = EEFeedbackController(params, ff, h, StrainGaugeBridge(params.gauge))
        assert bool(ctrl._at_rest[j]) is rest  # before the motion is no rest after it
        ctrl._hold[:] = True, False  # holding
        ctrl.update(0.0, j, s0, 0.0, s0, sum(s0), (0.0, 0.0))
        assert not ctrl.holding and ctrl._hold[1] == rest  # released (in this rest)
    # spent: with E in position and still, the loop stays on in this rest
    ctrl = EEFeedbackController(params, ff, h, StrainGaugeBridge(params.gauge),
                                EEFeedbackDesign(engage_at_motion=False))
    ctrl.update(0.0, end, s0, 0.0, s0, sum(s0), (0.0, 0.0))
    ctrl._hold[:] = False, True  # released once in this rest
    ctrl.E_d = np.tile(ctrl.estimator.E, (ff.t.size, 1))  # E exactly in position
    ctrl.update(h, end, s0, 0.0, s0, sum(s0), (0.0, 0.0))
    assert not ctrl.holding
    ctrl._hold[1] = False  # and without the release before, it holds
    ctrl.update(2 * h, end, s0, 0.0, s0, sum(s0), (0.0, 0.0))
    assert ctrl.holding


def test_rest_after_motion_keeps_a_settling_tail_in_the_rest():
    """The rest begins below REST_SPEED after a motion and ends only above
    MOTION_SPEED: the post-actuation tail crossing REST_SPEED stays in it."""
    from lambda_exu.controllers.ee_feedback import MOTION_SPEED, REST_SPEED, rest_after_motion
    v = np.zeros((9, 2))
    v[:, 0] = [0.5 * REST_SPEED, 2 * MOTION_SPEED, 0.5 * REST_SPEED, 1.5 * REST_SPEED,
               0.5 * REST_SPEED, 2 * MOTION_SPEED, 0.0, 0.0, 0.0]
    v[3, 1] = -1.2 * REST_SPEED  # either mover
    np.testing.assert_array_equal(rest_after_motion(v),
                                  [False, False, True, True, True, False, True, True, True])


def test_robust_to_the_link_damping(params, ff):
    """The link twice as damped as the model with the 0.4 kg load: the loop stays
    stable and beats no curvature control (e_max 11.0 against 32.4 mm). The default
    design was chosen for this: with E_error 0.5 mm, 30 % faster at 0.4 kg, the loop
    went unstable here."""
    ll = params.long_link
    damped = replace(params, long_link=replace(ll, damping_ratio=2 * ll.damping_ratio))
    runs = [run_closed_loop(case=1, trajectory=TRAJ, load=0.4, params=params,
                            plant=damped, feedforward=ff, t_end=T_END, **kw)
            for kw in ({}, {"feedback": "ee"})]
    # measured 0.34 of it; half still says the loop does its job on this plant
    assert runs[1].metrics.e_max < 0.5 * runs[0].metrics.e_max



def test_the_estimator_gets_the_force_the_controller_believes(params, ff, monkeypatch):
    """On a plant whose motors are 5 % weaker than the model's, the estimator's force
    input is the model's force constant on the commands (what a rig's controller
    knows), not the force the plant applies (before, the filter was handed the true
    force and never saw this model error): the two differ by the ratio of the force
    constants at every step (the same current loop)."""
    from lambda_exu.controllers.cascade import DriveController
    from lambda_exu.controllers.ee_feedback import EEFeedbackController

    weak = params.updated({"drive": {"force_constant": 0.95 * params.drive.force_constant}})
    steps, inputs = [], []
    step, update = DriveController.step, EEFeedbackController.update

    def recorded_step(drive, *args):
        force = step(drive, *args)
        steps.append((force, drive.believed_force))
        return force

    def recorded_update(ctrl, t, j, s, kappa, s_ff, s_sum, force, *rest):
        inputs.append(force)
        return update(ctrl, t, j, s, kappa, s_ff, s_sum, force, *rest)

    monkeypatch.setattr(DriveController, "step", recorded_step)
    monkeypatch.setattr(EEFeedbackController, "update", recorded_update)
    run_closed_loop(case=1, trajectory=TRAJ, params=params, plant=weak, feedforward=ff,
                    feedback="ee", t_end=T_END)
    applied, believed = (np.array(c).reshape(-1, 2) for c in zip(*steps))
    moving = np.abs(applied) > 1e-3
    # the same command through the same current loop: the ratio to round-off
    np.testing.assert_allclose(believed[moving] / applied[moving], 1 / 0.95, rtol=1e-12)
    inputs = np.array(inputs)  # a sample's input: the force of the step that ends then
    np.testing.assert_array_equal(inputs[1:], believed[:len(inputs) - 1])


def test_logs_grow_beyond_their_first_rows(params, ff, unloaded, monkeypatch):
    """The estimator's and the EE controller's sample logs from 7 and 5 rows, doubled
    as the run goes: the same run, bit for bit, as from one block."""
    from lambda_exu.controllers import ee_feedback
    from lambda_exu.estimation import filter as ekf

    monkeypatch.setattr(ekf, "LOG_ROWS", 7)
    monkeypatch.setattr(ee_feedback, "LOG_ROWS", 5)
    run = run_closed_loop(case=1, trajectory=TRAJ, params=params, feedforward=ff,
                          feedback="ee", seed=0, t_end=T_END)
    ref = unloaded[0]
    np.testing.assert_array_equal(run.s_cc, ref.s_cc)
    np.testing.assert_array_equal(run.result.E, ref.result.E)
    for name in ("t", "E", "P_E", "q_e", "mass", "nis"):
        np.testing.assert_array_equal(getattr(run.estimate, name),
                                      getattr(ref.estimate, name))


def test_the_cascade_refuses_an_estimator_that_rounds_the_readings_again(params, ff):
    """The cascade hands the EE controller the encoders' readings: one built to round
    positions itself would round a plant encoder's readings to the model's grid."""
    from lambda_exu.controllers.cases import get_case
    from lambda_exu.controllers.closed_loop import CascadePair
    from lambda_exu.controllers.ee_feedback import EEFeedbackController
    from lambda_exu.exceptions import ParameterError
    from lambda_exu.models.sensors import StrainGaugeBridge

    h = params.drive.sample_time
    ee = EEFeedbackController(params, ff, h, StrainGaugeBridge(params.gauge),
                              quantise=True)
    with pytest.raises(ParameterError, match="quantise=False"):
        CascadePair(params, get_case(1), ff, h, ee=ee)


def test_example_script_runs_and_the_loop_wins(tmp_path, monkeypatch, capsys):
    """examples/ee_feedback_unknown_load.py at 0.4 kg: each table row is the run its
    label names, the estimate's columns are the estimator's, and the figure has its
    three panels."""
    import re
    import runpy
    import sys
    from pathlib import Path

    # in this process: the module's runs have the design tables cached (a fresh
    # interpreter took 13 s, of it 10 s for imports and designs)
    script = Path(__file__).parents[1] / "examples" / "ee_feedback_unknown_load.py"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [str(script), "0.4"])
    g = runpy.run_path(str(script), run_name="__main__")
    out = capsys.readouterr().out
    rows = {m[1]: m[2].split(" | ") for m in
            re.finditer(r"^\| 0\.4 \| ([\w -]+?) \| (.+) \|$", out, re.M)}
    assert set(rows) == {"no curvature control", "curvature LQR",
                         "end-effector feedback"}, out
    e_max = {k: float(v[0]) for k, v in rows.items()}
    # 11 against 27 and 33 mm (seed 0): each row is the run its label names
    assert e_max["end-effector feedback"] < 0.5 * e_max["curvature LQR"]
    assert e_max["curvature LQR"] < e_max["no curvature control"]
    assert rows["curvature LQR"][2:] == ["-", "-", "-"]  # no estimator there
    rms, nees, mass = map(float, rows["end-effector feedback"][2:])
    assert 10 < rms < 50  # [um]: 24 measured, the estimator's 23-25 um at every load
    assert 0.5 < nees < 3.0  # 1.3 measured; 2 if consistent
    assert mass == pytest.approx(0.4, abs=0.02)  # 0.40 measured
    assert (tmp_path / "results" / "ee_feedback.png").is_file()
    # the figure's panels hold what they say: the three runs' errors, the estimate's
    # error (tens of um) and its NEES against 2
    ax, bx, cx = g["ax"], g["bx"], g["cx"]
    assert [ln.get_label() for ln in ax.lines] == list(rows)
    err = bx.lines[0].get_ydata()
    assert err.size > 2000 and 10 < np.sqrt(np.mean(err**2)) < 60  # [um], as above
    nees = cx.lines[0].get_ydata()
    assert nees.size > 2000 and 0.5 < np.mean(nees) < 3.0  # as above
