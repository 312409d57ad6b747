"""The assembled Exudyn model: statics, loop closure, energy, references, bad input."""
from pathlib import Path

import exudyn as exu
import numpy as np
import pytest

from lambda_exu.experiments.demo import example_mover_motion
from lambda_exu.models import kinematics
from lambda_exu.models.assembly import build_model
from lambda_exu.models.evaluation import SystemEvaluator
from lambda_exu.models.linear import linearize, linearize_model, mover_mass_matrix
from lambda_exu.models.simulation import SimulationResult, integrate

REF = Path(__file__).parent / "reference"


@pytest.fixture(scope="module")
def example_run(params):
    s0, motion = example_mover_motion(params)
    return integrate(build_model(params, s0=s0, motion=motion), 2.0)


def test_rest_with_locked_movers(params, pose_s):
    model = build_model(params, s0=pose_s[1])
    res = integrate(model, 0.5)
    E0 = kinematics.forward(params, *pose_s[1]).E
    assert np.abs(res.E - E0).max() < 1e-9  # issue 2: E stays put to 1e-9 m
    assert np.abs(res.q_modal).max() < 1e-9


def test_initial_state_matches_kinematics(params, pose_s):
    model = build_model(params, s0=pose_s[2], actuation="force")
    res = integrate(model, 0.01)
    pose = kinematics.forward(params, *pose_s[2])
    assert np.abs(res.E[0] - pose.E).max() < 1e-12
    assert np.abs(res.J[0] - pose.J).max() < 1e-12
    assert np.abs(res.s[0] - pose_s[2]).max() < 1e-12
    # markers 40 mm apart on the link axis, centred on E
    assert np.linalg.norm(res.marker2[0] - res.marker1[0]) == pytest.approx(0.04)
    assert np.abs(0.5 * (res.marker1[0] + res.marker2[0]) - pose.E).max() < 1e-12


def test_loop_closure_during_motion(params, example_run):
    res = example_run
    assert np.abs(res.J - res.J_short).max() < 1e-9  # issue 2 bound
    # the motion really bends the link and the movers follow the prescription
    assert np.abs(res.kappa).max() > 1e-3
    s0, motion = example_mover_motion(params)
    expected = np.array([motion(t) for t in res.t])
    assert np.abs(res.s - expected).max() < 1e-12


def test_energy_conservation_without_damping(params, pose_s):
    model = build_model(params, s0=pose_s[0], damping=0.0)
    lin = linearize_model(model)
    _, X = lin.modes()
    sd = model.mbs.systemData
    q0 = np.array(sd.GetODE2Coordinates(exu.ConfigurationType.Initial))
    # first locked mode, 2 mm at E: constraint violation is second order (~1e-6 m)
    x = np.linalg.lstsq(lin.N, X[:, 0], rcond=None)[0]
    amp = 2e-3 / np.abs(lin.C_E @ x).max()
    sd.SetODE2Coordinates(q0 + amp * X[:, 0], exu.ConfigurationType.Initial)
    states = []
    model.mbs.SetPreStepUserFunction(lambda mbs, t: states.append(
        (np.array(sd.GetODE2Coordinates()), np.array(sd.GetODE2Coordinates_t()))) or True)
    integrate(model, 2.0)
    ev = SystemEvaluator(model)
    energy = np.array([ev.mechanical_energy(q, qt) for q, qt in states[1::10]])
    assert energy[0] > 1e-5
    assert np.ptp(energy) / energy[0] < 0.005  # issue 2: drift below 0.5 % over 2 s


def test_damping_ratio_of_first_mode(params, pose_s):
    lin = linearize(params, *pose_s[0])
    p = lin.poles()
    p = p[p.imag > 1.0]
    first = p[np.argmin(np.abs(p))]
    assert -first.real / abs(first) == pytest.approx(params.long_link.damping_ratio, rel=1e-3)


def test_reference_frequencies(params):
    ref = np.load(REF / "model_frequencies.npz")
    for E, f_ref in zip(ref["poses"], ref["f_hz"]):
        pose = kinematics.inverse(params, E)
        f = linearize(params, float(pose.s1), float(pose.s2)).frequencies(6)
        # deterministic model: only eigen-solver round-off differs between machines
        np.testing.assert_allclose(f, f_ref, rtol=1e-6)


def test_reference_example_motion(example_run):
    ref = np.load(REF / "example_motion.npz")
    res = example_run
    np.testing.assert_allclose(res.t[::10], ref["t"], atol=1e-12)
    # 0.1 um / 1e-7 1/m: round-off of the sparse solves and of the CB eigenvectors
    np.testing.assert_allclose(res.E[::10], ref["E"], rtol=0, atol=1e-7)
    np.testing.assert_allclose(res.kappa[::10], ref["kappa"], rtol=0, atol=1e-7)


def test_example_script_runs(tmp_path):
    import subprocess
    import sys

    script = Path(__file__).parents[1] / "examples" / "simulate_mover_motion.py"
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "results" / "example_motion.png").stat().st_size > 1000


def test_result_save_load_round_trip(tmp_path, example_run):
    path = example_run.save(tmp_path / "run.npz")
    back = SimulationResult.load(path)
    np.testing.assert_array_equal(back.E, example_run.E)
    assert back.meta["params"]["rails"]["stroke"] == 0.3
    assert "lambda-exu" in back.meta["versions"]
    assert not list(tmp_path.glob("*.tmp*"))  # nothing left of the atomic write


def test_extra_load_lowers_first_frequency(params, pose_s):
    f0 = linearize(params, *pose_s[0]).frequencies(1)[0]
    f1 = linearize(params, *pose_s[0], load=True).frequencies(1)[0]
    assert f1 < 0.9 * f0


@pytest.mark.parametrize("pose, load", [(0, 0.0), (1, 0.0), (1, 0.4)])
def test_rigid_model_has_same_mass_properties(params, pose_s, pose, load):
    # the 2 x 2 mass matrix the drives feel depends on the mass, centre of mass and
    # inertia of every body of the linkage; two poses give 6 equations for the three
    # properties of the long link with E mass (and load)
    kw = dict(s0=pose_s[pose], actuation="force", sensors=False, load=load)
    Mf = mover_mass_matrix(build_model(params, **kw))
    Mr = mover_mass_matrix(build_model(params, flexible=False, **kw))
    assert Mr[0, 0] > params.rails.mover_mass + 0.1  # the links really contribute
    # the same FE mass matrix in both: linear-algebra round-off
    np.testing.assert_allclose(Mr, Mf, rtol=1e-8, atol=1e-8 * np.abs(Mf).max())


@pytest.mark.parametrize("kw, match", [
    ({"actuation": "torque"}, "actuation"),
    ({"node_type": "2d"}, "node_type"),
    ({"load": -0.1}, "load"),
    ({"damping": -1e-4}, "damping"),
    ({"s0": (0.4, 0.0)}, "stroke"),
    ({"method": "pod"}, "method"),
])
def test_bad_build_arguments(params, kw, match):
    with pytest.raises(ValueError, match=match):
        build_model(params, **kw)


def test_saved_files_follow_the_umask(tmp_path, example_run):
    """The .npz written atomically gets the mode of the JSON beside it (mkstemp's
    temporary files are 0600: a shared results folder would hide the arrays)."""
    import os

    old = os.umask(0o022)
    try:
        npz = example_run.save(tmp_path / "run.npz")
        (tmp_path / "x.json").write_text("{}")
    finally:
        os.umask(old)
    assert npz.stat().st_mode & 0o777 == (tmp_path / "x.json").stat().st_mode & 0o777 == 0o644


def test_one_read_gives_the_separate_readings(params):
    """A controller sample with the curvature reads the state once: the same numbers,
    bit for bit, as the two separate reads (here mid-motion of a simulation)."""
    import lambda_exu as lx

    model = lx.build_model(params, load=0.4)
    lx.integrate(model, 0.05)  # the link swings: nonzero curvature
    s1, s2, kappa = model.mover_positions_and_curvature()
    assert (s1, s2) == model.mover_positions() and kappa == model.current_curvature()
    assert kappa != 0.0
    # the modal coordinates' view gives the curvature of their indexed copy, bit for
    # bit (the same dot product)
    assert isinstance(model.modal_selection, slice)
    q = np.asarray(model.mbs.systemData.GetODE2Coordinates())
    assert kappa == float(q[model.modal_indices] @ model.reduced.gauge_row)
    np.testing.assert_array_equal(q[model.modal_selection], q[model.modal_indices])
    rigid = lx.build_model(params, flexible=False)
    assert rigid.mover_positions_and_curvature()[2] == 0.0
