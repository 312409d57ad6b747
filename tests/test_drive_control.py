"""Drive control inside Exudyn (issue 5)."""
import dataclasses
import json
from pathlib import Path

import control
import numpy as np
import pytest

from lambda_exu.cli import main
from lambda_exu.controllers.cascade import CascadeGains
from lambda_exu.controllers.cases import CASES, ControlCase, get_case
from lambda_exu.controllers.closed_loop import (CascadePair, ControlError, run_closed_loop)
from lambda_exu.controllers.scheduling import gain_schedule, velocity_loop_poles
from lambda_exu.inversion import trajectories as tr
from lambda_exu.inversion.feedforward import Feedforward
from lambda_exu.inversion.rigid import rigid_feedforward, rigid_mass_matrix
from lambda_exu.models.assembly import build_model
from lambda_exu.models.parameters import Drive
from lambda_exu.models.simulation import integrate

REF = Path(__file__).parent / "reference"


def _reference(t, s):
    z = np.zeros((t.size, 2))
    return Feedforward(t=t, s=s, v=z.copy(), a=z.copy(), F=z.copy(), i=z.copy(),
                       alpha=z.copy(), E=z.copy(), model="test", trajectory="test")


@pytest.mark.parametrize("shape", ["step", "ramp"])
def test_single_drive_matches_linear_closed_loop(params, pose_s, shape):
    """Mover 1 on the rigid mechanism with mover 2 locked, friction and quantisation
    off, against the discrete closed loop T = L / (1 + L), L = G C_v (E + Pp)."""
    h, tau = params.drive.sample_time, params.drive.current_time_constant
    kF = params.drive.force_constant
    gains = CascadeGains(Pp=18.33, Pv=5.0, Iv=400.0)
    case = ControlCase(0, False, False, gains, "rigid")
    s0 = pose_s[0]
    t = np.arange(0, 0.6 + h / 2, h)
    r = (1e-3 * (t >= 0.1)) if shape == "step" else 0.01 * np.clip(t - 0.1, 0, None)
    s_ref = np.column_stack([s0[0] + r, np.full(t.size, s0[1])])
    ctrl = CascadePair(params, case, _reference(t, s_ref), h, quantise=False)
    model = build_model(params, s0=s0, actuation="force", controller=ctrl, flexible=False,
                        lock=(2,))
    res = integrate(model, t[-1], h / 10)  # substeps resolve the zero-order hold
    m = rigid_mass_matrix(params, np.array(s0[0] + s0[1]))[0, 0]  # mover 2 locked
    G = control.c2d(control.tf([kF], [m * tau, m, 0, 0]), h, "zoh")
    z = control.tf([1, 0], [1], h)
    a = h / (1e-3 + h)
    Est = a * (1 - z**-1) / h / (1 - (1 - a) * z**-1)
    Cv = gains.Pv + gains.Iv * h * z / (z - 1)
    L = G * Cv * (Est + gains.Pp)
    T = control.feedback(L, 1)
    _, y = control.forced_response(T, t, r)
    on_samples = np.isin(np.round(res.t / h, 6), np.round(t / h, 6))
    err = np.abs((res.s[on_samples, 0] - s0[0]) - y[:on_samples.sum()]).max()
    scale = np.abs(r).max()
    # issue 5: within 2 % (the held mean current vs the continuous lag differs slightly)
    assert err < 0.02 * scale


def test_scheduled_velocity_loop_keeps_its_poles(params):
    gs = gain_schedule(params)
    g = CASES[1].gains
    ref = np.abs(velocity_loop_poles(params, g, gs.nominal_mass[0])).max()
    window = (gs.sums > -0.06) & (gs.sums < 0.45)  # the stroke away from stretched pose
    sched, fixed = [], []
    for s_sum, m in zip(gs.sums[window], gs.mass[window, 0]):
        sched.append(np.abs(velocity_loop_poles(params, gs.gains(g, 0, s_sum), m)).max())
        fixed.append(np.abs(velocity_loop_poles(params, g, m)).max())
    sched, fixed = np.array(sched) / ref, np.array(fixed) / ref
    # scheduled: natural frequency within +-1 %; fixed gains leave that band
    assert np.all(np.abs(sched - 1) < 0.01)
    assert np.abs(fixed - 1).max() > 0.05


@pytest.fixture(scope="module")
def runs(params):
    out = {}
    for name in tr.TRAJECTORY_NAMES:
        for case in (1, 2):
            out[case, name] = run_closed_loop(case=case, trajectory=name, params=params)
        comp_only = dataclasses.replace(CASES[1], gain_scheduling=False)
        out["comp", name] = run_closed_loop(case=comp_only, trajectory=name, params=params)
    return out


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_case1_movers_beat_case2_with_friction(runs, name):
    c1 = np.array(runs[1, name].metrics.mover_e_rms)
    c2 = np.array(runs[2, name].metrics.mover_e_rms)
    comp = np.array(runs["comp", name].metrics.mover_e_rms)
    assert np.all(c1 < c2)
    assert np.all(comp < c2)  # friction compensation alone already helps


def test_elastic_beats_rigid_feedforward(params, runs):
    r4 = run_closed_loop(case=4, trajectory="line-0.5", params=params)
    assert runs[1, "line-0.5"].metrics.e_max < 0.1 * r4.metrics.e_max


def test_reference_closed_loop(runs):
    ref = np.load(REF / "closed_loop_case1_line_0p5.npz")
    run = runs[1, "line-0.5"]
    # Exudyn halves steps where Newton fails on the steep friction, so the output grid
    # can shift: compare at the reference times
    E = np.column_stack([np.interp(ref["t"], run.t, run.result.E[:, k]) for k in (0, 1)])
    err = np.column_stack([np.interp(ref["t"], run.t, run.mover_error[:, k])
                           for k in (0, 1)])
    # deterministic, but encoder quantisation (1 um) and friction amplify round-off:
    # shifting the feedforward by 1e-12 to 1e-10 m moved E by up to 1.3 um and the mover
    # errors by 0.5 um (measured); about 4x margin
    np.testing.assert_allclose(E, ref["E"], rtol=0, atol=5e-6)
    np.testing.assert_allclose(err, ref["mover_error"], rtol=0, atol=2e-6)


def test_saturation_and_anti_windup(params):
    """A trajectory too fast for the 15 A limit: the feedforward is made with a larger
    limit, the drives saturate, and anti-windup limits the damage."""
    fast = tr.line(*tr.REFERENCE_LINE, T=0.08, name="too-fast")
    big = params.replace(drive=Drive(current_limit=100.0))
    ff = rigid_feedforward(big, fast)
    assert np.abs(ff.i).max() > params.drive.current_limit
    case = get_case(4)
    kw = dict(params=params, feedforward=ff, flexible=False, friction=False)
    with pytest.warns(RuntimeWarning, match="current at the controller's limit"):  # said
        with_aw = run_closed_loop(case=case, trajectory=fast, **kw)
        without = run_closed_loop(case=case, trajectory=fast, anti_windup=False, **kw)
    assert max(with_aw.metrics.saturated_steps) > 5
    assert np.abs(with_aw.i).max() == pytest.approx(params.drive.current_limit)
    e_aw = max(with_aw.metrics.mover_e_max)
    e_no = max(without.metrics.mover_e_max)
    assert e_aw < e_no  # windup overshoots after the saturation


def test_unstable_loop_is_stopped_and_reported(params):
    wild = ControlCase(9, False, False, CascadeGains(Pp=3000.0, Pv=60.0, Iv=0.0), "rigid")
    with pytest.raises(ControlError, match=r"mover \d error .* unstable .* stopped"):
        run_closed_loop(case=wild, trajectory="line-2", params=params, friction=False)


def test_bad_case_is_rejected():
    with pytest.raises(ValueError, match="case = 7; allowed: 1, 2, 3, 4"):
        get_case(7)
    with pytest.raises(ValueError, match="Pv"):
        CascadeGains(Pp=1.0, Pv=-1.0, Iv=0.0)
    # a case of one's own: a dict of gains ran until the cascade asked it for .Pv
    with pytest.raises(TypeError, match=r"^ControlCase.gains must be CascadeGains \(e\.g\. "
                                        r"CascadeGains\(Pp=18.33, Pv=5.0, Iv=400.0\)\), "
                                        r"not dict$"):
        ControlCase(7, True, True, {"Pp": 1.0, "Pv": 1.0, "Iv": 1.0}, "elastic")
    with pytest.raises(TypeError, match=r"^ControlCase.gain_scheduling = 1 must be a bool$"):
        ControlCase(7, 1, True, CASES[1].gains, "elastic")
    with pytest.raises(TypeError, match=r"^ControlCase.number = 'a' must be an integer$"):
        ControlCase("a", True, True, CASES[1].gains, "elastic")


def test_run_save_and_cli(tmp_path, capsys, runs):
    out = runs[1, "line-0.5"].save(tmp_path / "run")
    for f in ("run.npz", "run.json", "path.png", "error.png", "mover_error.png"):
        assert (out / f).stat().st_size > 100
    meta = json.loads((out / "run.json").read_text())
    assert meta["case"] == 1 and "lambda-exu" in meta["versions"]
    assert main(["simulate", "--case", "4", "--trajectory", "line-2", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert set(m["metrics"]) >= {"e_rms", "e_max", "mover_e_rms", "mover_e_max",
                                 "peak_current"}
    assert main(["simulate", "--case", "4", "--trajectory", "line-2", "--measure",
                 "camera", "--seeds", "2", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["settings"]["measure"] == "camera" and m["score"]["n"] == 2


def test_a_weaker_plant_amplifier_clips_the_applied_current(params):
    """A plant whose amplifier limit (0.5 A) is below the model's (15 A) and below the
    0.7 A that line-0.5 needs: the controller commands beyond it, not knowing, and
    the motors' force stays within the plant's limit (the current loop lags a clipped
    command, so the mean current over a step never exceeds it)."""
    weak = params.updated({"drive": {"current_limit": 0.5}})
    # said: the amplifier clips most of the motion
    with pytest.warns(RuntimeWarning, match=r"^drive [12]: current at the plant amplifier's "
                                            r"limit for \d+ ms"):
        run = run_closed_loop(case=1, trajectory="line-0.5", params=params, plant=weak)
    nominal = run_closed_loop(case=1, trajectory="line-0.5", params=params)
    assert np.abs(run.i).max() > 0.6  # the command: the controller's clip is 15 A
    # the applied force, kF i with |i| <= 0.5 A (1e-9 N: round-off of the lag)
    assert np.abs(run.result.F).max() <= weak.drive.force_constant * 0.5 + 1e-9
    assert np.abs(nominal.result.F).max() > weak.drive.force_constant * 0.6
    assert run.metrics.e_max > 10 * nominal.metrics.e_max
    assert run.meta["plant_difference"] == {"drive.current_limit": [0.5, 15.0]}
    # reported: the controller's own clip (15 A) is a different count
    assert min(run.metrics.amplifier_clipped_steps) > 100
    assert nominal.metrics.amplifier_clipped_steps == (0, 0)


def test_believed_force_is_the_models_on_the_unclipped_command():
    """The force a drive controller believes it applies: its own drive data (force
    constant, current loop) on its command before a weaker amplifier clips it; the
    applied force when the motor is the drive it was designed with (the same bits)."""
    from lambda_exu.controllers.cascade import CurrentLoop, DriveController
    from lambda_exu.models.parameters import Drive

    model = Drive()
    motor = Drive(force_constant=50.0, current_time_constant=2e-3, current_limit=1.0)
    h = 1e-3
    ctrl = DriveController(model, h, 0.0, quantise=False, motor=motor)
    same = DriveController(model, h, 0.0, quantise=False)
    model_loop, motor_loop = CurrentLoop(model.current_time_constant, h), \
        CurrentLoop(motor.current_time_constant, h)
    for k, r in enumerate((0.0, 1e-3, 5e-3, 5e-3, -2e-3)):  # commands beyond 1 A
        applied = ctrl.step(0.0, r, 0.0, 100.0, 300.0, 0.0)
        i = ctrl.i_cmd
        assert ctrl.believed_force == pytest.approx(
            model.force_constant * model_loop.step(i), rel=1e-15)
        assert applied == pytest.approx(
            motor.force_constant * motor_loop.step(max(-1.0, min(1.0, i))), rel=1e-15)
        f = same.step(0.0, r, 0.0, 100.0, 300.0, 0.0)
        assert same.believed_force == f  # bit for bit
    assert abs(ctrl.i_cmd) > 1.0 and ctrl.amplifier_clipped_steps >= 3


class _Rig:
    """Stands in for the Exudyn model: mover positions off the encoders' grids."""

    def __init__(self, s):
        self.s = s

    def mover_positions_and_curvature(self):
        return self.s[0], self.s[1], 0.0


@pytest.mark.parametrize("plant_encoder", [None, 1e-5, "ideal"])
def test_the_plants_encoders_are_what_the_drives_and_the_estimator_read(params,
                                                                        plant_encoder):
    """A plant encoder of 10 um under a model of 1 um: the drives and the end-effector
    estimator read positions rounded to 10 um (the estimator, built for the rig's
    readings, does not round them again to the model's 1 um); the model's own
    encoder rounds to 1 um; without quantisation both take the true positions."""
    from lambda_exu.controllers.ee_feedback import EEFeedbackController
    from lambda_exu.inversion.cache import cached_feedforward
    from lambda_exu.models.sensors import StrainGaugeBridge

    h = params.drive.sample_time
    ff = cached_feedforward(params, "line-0.5", "elastic", h)
    plant = params if plant_encoder in (None, "ideal") else \
        params.updated({"drive": {"encoder_resolution": plant_encoder}})
    q = {None: 1e-6, "ideal": 0.0}.get(plant_encoder, plant_encoder)
    ee = EEFeedbackController(params, ff, h, StrainGaugeBridge(params.gauge),
                              quantise=False)
    read = []
    update = ee.update
    ee.update = lambda t, j, s, *a: read.append(s) or update(t, j, s, *a)
    ctrl = CascadePair(params, get_case(1), ff, h, quantise=plant_encoder != "ideal",
                       motor=plant.drive, ee=ee)
    for k, off in enumerate((3.7e-6, -6.2e-6, 1.24e-5, 4.9e-6)):
        s = (float(ff.s[0, 0]) + off, float(ff.s[0, 1]) - 2 * off)
        ctrl(_Rig(s), float(ff.t[k]))
        want = s if q == 0 else tuple(round(x / q) * q for x in s)
        assert read[-1] == want
        assert (ctrl.drive[0].s_prev, ctrl.drive[1].s_prev) == want
    # the estimator given a reading rounds it no further, and rounds a raw position
    # to the same reading as the encoder
    est = ee.estimator
    assert est._const[0] == 0.0
    if q == 1e-6:
        from lambda_exu.estimation.filter import EndEffectorEstimator
        rounding = EndEffectorEstimator(params, ff, h)
        raw = EndEffectorEstimator(params, ff, h, quantise=False)
        s = (float(ff.s[0, 0]) + 3.7e-6, float(ff.s[0, 1]) - 7.4e-6)
        rounding.update(0.0, s, 0.0, (0.0, 0.0))
        raw.update(0.0, tuple(round(x / q) * q for x in s), 0.0, (0.0, 0.0))
        np.testing.assert_array_equal(rounding.x, raw.x)


def test_a_trajectory_that_ends_too_soon_is_named(params):
    """t_end was blamed when the user had set none: the trajectory's own rest after the
    motion is shorter than the evaluation window's tail."""
    import lambda_exu as lx
    from lambda_exu.controllers.closed_loop import check_run

    traj = lx.Trajectory("short", lx.get_trajectory("line-0.5").path, 0.5, rest_after=0.0)
    with pytest.raises(ValueError, match=r"^t_end = 1.5 s \(the trajectory's end: its "
                                         r"rest_after = 0 s is shorter than the 0.5 s "
                                         r"needed after the motion\) ends before"):
        check_run(lx.RunSettings(trajectory=traj), params, params)
    traj = lx.Trajectory("short", lx.get_trajectory("line-0.5").path, 0.5, rest_after=0.5)
    with pytest.raises(ValueError, match=r"^t_end = 2 s \(the trajectory's end: its "
                                         r"rest_after = 0.5 s is shorter than the 0.5\d* s "
                                         r"needed after the motion\) with measure = "
                                         r"'camera'"):
        check_run(lx.RunSettings(trajectory=traj, measure="camera"), params, params)
    with pytest.raises(ValueError, match=r"^t_end = 1.5 s ends before"):  # one's own
        check_run(lx.RunSettings(t_end=1.5), params, params)


def test_a_loop_that_runs_saturated_says_so(params):
    """A case of one's own with high gains sat at the current limit in most samples and
    ran 0.45 m off without a word, and a plant amplifier's limit went unsaid; Table 1's
    cases never saturate (none warns)."""
    import warnings

    hot = ControlCase(7, True, True, CascadeGains(Pp=300.0, Pv=60.0, Iv=2000.0), "elastic")
    with pytest.warns(RuntimeWarning, match=r"^drive [12]: current at the controller's "
                                            r"limit for \d+ ms \(\d+ samples\): the cascade "
                                            r"ran open there"):
        run_closed_loop(case=hot, trajectory="line-2", params=params)
    # 50 ms of a 3 s run (e_max 6.95 against 0.03 mm) was below a share of the run
    brief = ControlCase(8, True, True, CascadeGains(Pp=150.0, Pv=30.0, Iv=1200.0), "elastic")
    with pytest.warns(RuntimeWarning, match=r"controller's limit for \d+ ms"):
        run_closed_loop(case=brief, trajectory="line-0.5", params=params)
    # and the plant amplifier's limit (0.65 A with 0.4 kg: 61 % of the run, e_max 75 mm)
    weak = params.updated({"drive": {"current_limit": 0.65}})
    with pytest.warns(RuntimeWarning, match=r"the plant amplifier's limit for \d+ ms"):
        run_closed_loop(case=1, trajectory="line-0.5", params=params, plant=weak, load=0.4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run_closed_loop(case=1, trajectory="line-2", params=params, load=0.4)


def test_the_own_path_example_runs(tmp_path, monkeypatch, capsys):
    """examples/own_path_and_case.py: a path and a case of one's own, the stiffer gains
    track closer, the run loads back with its trajectory and is drawn."""
    import runpy
    from pathlib import Path

    script = Path(__file__).parents[1] / "examples" / "own_path_and_case.py"
    monkeypatch.chdir(tmp_path)
    g = runpy.run_path(str(script), run_name="__main__")
    case1, stiff = (g["runs"][k].metrics for k in ("Table 1 case 1", "stiffer gains"))
    assert stiff.e_max < case1.e_max  # what the script shows
    assert g["back"].metrics == case1 and g["back"].settings.trajectory is g["path"]
    assert (tmp_path / "results" / "own_path" / "middle.png").stat().st_size > 10_000
    assert "loaded results/own_path/case1: Run(case=1, trajectory='quarter-arc'" in \
        capsys.readouterr().out
