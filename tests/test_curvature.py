"""Curvature control (issue 7)."""
import json
from pathlib import Path

import numpy as np
import pytest

from lambda_exu.cli import main
from lambda_exu.controllers.closed_loop import cached_feedforward, run_closed_loop
from lambda_exu.controllers.curvature import (HIGH_PASS, LQR_AGGRESSIVENESS,
                                              STROKE_MARGIN, CurvatureController,
                                              curvature_schedule, design_mode,
                                              design_system,
                                              p_closed_loop_damping, state_maxima)
from lambda_exu.inversion.rigid import rigid_feedforward
from lambda_exu.inversion.trajectories import get_trajectory
from lambda_exu.models.sensors import StrainGaugeBridge
from lambda_exu.models.kinematics import toggle_sum
from lambda_exu.models.linear import locked_frequencies

REF = Path(__file__).parent / "reference"


@pytest.fixture(scope="module")
def schedule(params):
    ff = cached_feedforward(params, "line-0.5", "elastic", params.drive.sample_time)
    return curvature_schedule(params, state_maxima(design_mode(params), ff))


def test_decoupled_frequency_matches_full_linearisation(params, schedule):
    m = schedule.mode
    assert m.sums.size == 101
    for k in (0, 25, 50, 75, 100):
        s = m.sums[k]
        f_full = locked_frequencies(params, s / 2, s / 2, n=1)[0]  # Exudyn, movers locked
        assert m.f_hz[k] == pytest.approx(f_full, rel=0.01)  # issue 7: within 1 %


def test_q21_changes_sign_at_the_toggle(params, schedule):
    m = schedule.mode
    crossings = m.sums[:-1][np.diff(np.sign(m.Q21)) != 0]
    assert crossings.size == 1
    # mover 2 has no first-order influence on J (and so on the link) at the toggle
    assert abs(crossings[0] - toggle_sum(params)) < 0.03
    np.testing.assert_allclose(m.Q11**2 + m.Q21**2, 1.0, rtol=1e-12)  # QR: unit column
    assert np.all(m.r > 0) and np.all(m.c_m > 0) and np.all(m.d_m > 0)


def test_p_control_raises_damping_tenfold(schedule):
    m = schedule.mode
    along = (m.sums >= -0.06) & (m.sums <= 0.15)  # s1 + s2 of the reference trajectories
    zeta0, zeta = p_closed_loop_damping(m, 1.0)
    assert np.all(zeta[along] >= 10 * zeta0[along])
    # near critical at the stretched end of the stroke (large r)
    assert zeta[0] > 0.7


def test_p_damping_agrees_with_python_control_closed_loop(schedule):
    """Eq. (9) against u_cc = Pcc (kappa_ff' - kappa') closed by python-control."""
    import control

    m = schedule.mode
    _, zeta = p_closed_loop_damping(m, 1.0)
    for j in (0, 10, 30, 60, 100):  # j = 0 is overdamped: damp reports 1 for real poles
        loop = control.feedback(design_system(m, j), [[0.0, 1.0]], sign=1)  # Pcc = 1
        _, z, _ = control.damp(loop, doprint=False)
        assert min(z) == pytest.approx(min(zeta[j], 1.0), rel=1e-9)  # round-off only


def test_lqr_gains_negative_and_scheduled(schedule):
    k = schedule.k_lqr
    assert np.all(k < 0)  # as in the paper
    assert np.ptp(k[:, 0]) > 0.1 * np.abs(k[:, 0]).max()  # really scheduled


@pytest.fixture(scope="module")
def matched(params):
    from lambda_exu.controllers.tuning import match_lqr_corrections

    return match_lqr_corrections(params, "line-0.5", load=0.4)


@pytest.fixture(scope="module")
def loaded(params, matched):
    # the LQR tuned as in the paper: largest mover correction equal to the P controller's
    lqr = {"aggressiveness": matched.aggressiveness}
    return {cc: run_closed_loop(case=1, trajectory="line-0.5", load=0.4, curvature=cc,
                                params=params, **(lqr if cc == "lqr" else {}))
            for cc in ("off", "p", "lqr")}


def test_default_lqr_is_the_match(matched):
    # when the model changes, re-tune: 1 % search tolerance plus rounding of the constant
    assert LQR_AGGRESSIVENESS == pytest.approx(matched.aggressiveness, rel=0.02)


def test_lqr_matched_to_p_corrections(matched, loaded):
    # the search's relative tolerance on the aggressiveness is 1 %; the correction
    # grows about linearly with it, so 2 % on the correction
    assert matched.correction_lqr == pytest.approx(matched.correction_p, rel=0.02)
    assert max(loaded["lqr"].metrics.max_correction) == pytest.approx(
        matched.correction_p, rel=0.02)
    # one P run, at least the two LQR runs of a bracket, Brent's few more
    assert 0.05 < matched.aggressiveness < 20 and 3 <= matched.runs <= 12


def test_curvature_control_lowers_e_max_and_overshoot_with_load(loaded):
    # issue 7 / paper section 4.2, Fig. 9-11: both controllers, the load unknown to them
    off = loaded["off"]
    for cc in ("p", "lqr"):
        assert loaded[cc].metrics.e_max < off.metrics.e_max, cc
        # the largest error in the evaluation's last 0.5 s, after the motion
        assert loaded[cc].metrics.end_overshoot < off.metrics.end_overshoot, cc


def test_end_correction_grows_with_the_high_pass_corner(params):
    """A quasi-static curvature error of a rest-to-rest motion (proportional to its
    acceleration) integrates to zero over the motion: the P correction left at its
    end is the high-pass's doing, about 0.9 w T of the peak, and it leaks away."""
    ff = rigid_feedforward(params, "line-0.5")
    h, T, t0 = 1e-3, 0.5, 1.0
    tau = np.clip((np.arange(6000) * h - t0) / T, 0.0, 1.0)
    acc = 420 * tau**2 - 1680 * tau**3 + 2100 * tau**4 - 840 * tau**5  # sigma''
    kappa = 0.1 * acc / np.abs(acc).max()
    end = round((t0 + T) / h)
    share = {}
    for f in (0.5, HIGH_PASS, 0.1):
        ctrl = CurvatureController(params, "p", ff, StrainGaugeBridge(params.gauge), h,
                                   high_pass=f)
        s = np.array([ctrl.update(min(j, ff.t.size - 1), k, (0.0, 0.0), 0.0)[0]
                      for j, k in enumerate(kappa)])
        share[f] = abs(s[end]) / np.abs(s).max()
        assert np.abs(s[-500:]).max() < 0.1 * np.abs(s).max(), f  # drift-free
    assert share[0.5] > share[HIGH_PASS] > share[0.1]
    # first order in w T: 0.9 w T; the 0.1 Hz band-pass of the gauge adds to it
    w = 2 * np.pi * HIGH_PASS
    assert share[HIGH_PASS] == pytest.approx(0.9 * w * T, rel=0.25)


def test_curvature_control_cuts_residual_vibration(loaded):
    off = loaded["off"].metrics
    for cc in ("p", "lqr"):
        m = loaded[cc].metrics
        assert m.curvature_settled and not off.curvature_settled  # 0.5 % damping
        assert m.curvature_settling_time < 0.3 * off.curvature_settling_time
        assert m.kappa_max < 0.7 * off.kappa_max
        late = loaded[cc].t > 2.5
        assert loaded[cc].e[late].max() < loaded["off"].e[late].max()
        assert m.clipped_corrections == (0, 0)


def test_corrections_clipped_at_the_stroke(params):
    """Mover 1 parked 1.5 mm from its stroke end, a curvature rate error pushing it
    out: the correction stops at the margin and is counted."""
    ff = rigid_feedforward(params, "line-2")
    ctrl = CurvatureController(params, "p", ff, StrainGaugeBridge(params.gauge), 1e-3,
                               Pcc=5.0)
    s_ff = (params.rails.stroke - 1.5e-3, 0.0)
    direction = np.sign(ctrl.mode.at("Q11", 0.0))
    for j in range(400):
        kappa = -direction * 0.05 * j * 1e-3  # a steady curvature rate, sign chosen
        s1, _ = ctrl.update(j, kappa, s_ff, 0.0)  # so that mover 1 moves outwards
        assert abs(s_ff[0] + s1) <= params.rails.stroke - STROKE_MARGIN + 1e-15
    assert ctrl.clipped[0] > 0


def test_reference_p_control_with_load(loaded):
    ref = np.load(REF / "curvature_p_load_line_0p5.npz")
    run = loaded["p"]
    # the reference was made with the default settings: a changed default needs a new one
    assert (run.settings.Pcc, run.settings.high_pass) == (ref["Pcc"], ref["high_pass"])
    # Exudyn halves the step where Newton fails on the steep friction once the movers
    # stick, so the output grids may differ after that: compare at the reference times
    E = np.column_stack([np.interp(ref["t"], run.t, run.result.E[:, k]) for k in (0, 1)])
    kappa = np.interp(ref["t"], run.t, run.result.kappa)
    moving = ref["t"] <= get_trajectory("line-0.5").window[1]
    # encoder quantisation and friction make the run sensitive to round-off once the
    # movers come to rest: shifting the feedforward by 1e-12 to 1e-11 m (10 runs) moved
    # E by up to 0.66 um and kappa by 1.3e-5 1/m during the motion, and by 39 um and
    # 1.3e-3 1/m after it (measured); 3x margin
    np.testing.assert_allclose(E[moving], ref["E"][moving], rtol=0, atol=2e-6)
    np.testing.assert_allclose(kappa[moving], ref["kappa"][moving], rtol=0, atol=4e-5)
    np.testing.assert_allclose(E, ref["E"], rtol=0, atol=1.2e-4)
    np.testing.assert_allclose(kappa, ref["kappa"], rtol=0, atol=4e-3)


def test_bad_curvature_settings(params):
    with pytest.raises(ValueError, match="curvature = 'pid'"):
        run_closed_loop(case=1, trajectory="line-2", curvature="pid", params=params)
    with pytest.raises(ValueError, match="Pcc = -1"):
        run_closed_loop(case=1, trajectory="line-2", curvature="p", Pcc=-1.0, params=params)
    with pytest.raises(ValueError, match=r"high_pass = 0.0 Hz is outside the allowed range \(0, "):
        run_closed_loop(case=1, trajectory="line-2", curvature="p", high_pass=0.0, params=params)
    with pytest.raises(ValueError, match="high_pass = 50.0 Hz"):
        run_closed_loop(case=1, trajectory="line-2", curvature="p", high_pass=50.0, params=params)
    with pytest.raises(ValueError, match="x_max = .*two finite values > 0"):
        run_closed_loop(case=1, trajectory="line-2", curvature="lqr", x_max=(1e-3, -1.0), params=params)
    # a rigid feedforward has no curvature trajectory to take Bryson's scales from
    ff = cached_feedforward(params, "line-2", "rigid", params.drive.sample_time)
    with pytest.raises(ValueError, match="rigid feedforward has no curvature.*pass x_max"):
        state_maxima(design_mode(params), ff)


def test_lqr_on_a_rigid_feedforward_takes_the_elastic_ones_scales(params):
    """A run with the rigid feedforward designs its LQR on the elastic feedforward's
    first-mode maxima (same model and path), as a sweep did, and records them; the
    API and ``simulate`` refused it while a sweep ran it."""
    x_max = state_maxima(design_mode(params), cached_feedforward(
        params, "line-2", "elastic", params.drive.sample_time))
    run = run_closed_loop(case=4, trajectory="line-2", curvature="lqr", params=params)
    assert tuple(run.meta["settings"]["x_max"]) == x_max
    given = run_closed_loop(case=4, trajectory="line-2", curvature="lqr", params=params,
                            x_max=x_max)
    assert run.metrics == given.metrics


def test_cli_reports_the_scales_a_run_derived(capsys):
    """simulate --json printed x_max = null for an LQR on the rigid feedforward while
    the run used the elastic feedforward's scales."""
    assert main(["simulate", "--case", "4", "--trajectory", "line-2", "--curvature",
                 "lqr", "--json"]) == 0
    x_max = json.loads(capsys.readouterr().out)["settings"]["x_max"]
    assert len(x_max) == 2 and all(v > 0 for v in x_max)


def test_cli_schedule(tmp_path, capsys):
    png = tmp_path / "fig8.png"
    assert main(["schedule", "--json", "--plot", str(png)]) == 0
    table = json.loads(capsys.readouterr().out)
    assert len(table["s_sum"]) == 101 and len(table["k_lqr"]) == 101
    assert png.stat().st_size > 1000


def test_match_without_p_corrections_is_refused(params):
    from lambda_exu.controllers.tuning import match_lqr_corrections

    with pytest.raises(ValueError, match="P controller makes no correction.*nothing to match"):
        match_lqr_corrections(params, "line-2", load=0.0, Pcc=0.0)


def test_online_schedule_lookup_is_linear_interpolation(params):
    ff = rigid_feedforward(params, "line-2")
    ctrl = CurvatureController(params, "lqr", ff, StrainGaugeBridge(params.gauge), 1e-3,
                               x_max=(5e-3, 0.07))
    m, k = ctrl.schedule.mode, ctrl.schedule.k_lqr
    tables = (m.c_m, m.Q11, m.Q21, k[:, 0], k[:, 1])
    for s in np.linspace(m.sums[0] - 0.05, m.sums[-1] + 0.05, 301):  # ends held
        expected = [np.interp(s, m.sums, tab) for tab in tables]
        # index arithmetic instead of a search: round-off of the tables' size (~200)
        np.testing.assert_allclose(ctrl._scheduled(s), expected, rtol=1e-12, atol=1e-12)
