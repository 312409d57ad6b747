"""Rigid feedforward: inverse kinematics/dynamics, replay on the rigid and flexible model."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lambda_exu.inversion import trajectories as tr
from lambda_exu.inversion.feedforward import Feedforward
from lambda_exu.inversion.replay import path_error, replay
from lambda_exu.inversion.rigid import rigid_feedforward
from lambda_exu.inversion.trajectories import TrajectoryError
from lambda_exu.models import kinematics

REF = Path(__file__).parent / "reference"


@pytest.fixture(scope="module")
def ff_line(params):
    return rigid_feedforward(params, "line-0.5")


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_kinematics_consistent_with_trajectory(params, name):
    dt = 1e-4
    ff = rigid_feedforward(params, name, dt=dt)
    pose = kinematics.forward(params, ff.s[:, 0], ff.s[:, 1])
    assert np.abs(pose.E - ff.E).max() < 1e-12  # closed form both ways
    # central differences are O(dt^2) ~ 1e-7 relative on a 0.1 ms grid; accelerations
    # from the (position-checked) velocities: a second difference of positions would
    # be round-off limited (1e-15 m / dt^2) at 1e-6
    fd_v = (ff.s[2:] - ff.s[:-2]) / (2 * dt)
    fd_a = (ff.v[2:] - ff.v[:-2]) / (2 * dt)
    assert np.abs(fd_v - ff.v[1:-1]).max() < 1e-6 * np.abs(ff.v).max()
    assert np.abs(fd_a - ff.a[1:-1]).max() < 1e-6 * np.abs(ff.a).max()
    np.testing.assert_allclose(ff.i, ff.F / params.drive.force_constant)


def test_rests_are_at_rest(ff_line):
    t0, t1 = 1.0, 1.5
    rest = (ff_line.t < t0) | (ff_line.t > t1)
    assert np.all(ff_line.v[rest] == 0) and np.all(ff_line.F[rest] == 0)


def test_replay_rigid_model_reaction_forces(params, ff_line):
    res = replay(params, ff_line, flexible=False)
    F = np.column_stack([np.interp(res.t, ff_line.t, ff_line.F[:, k]) for k in range(2)])
    # issue 3: mover reaction forces of the prescribed motion within 1e-3 relative
    assert np.abs(res.F - F).max() < 1e-3 * np.abs(ff_line.F).max()


def test_replay_rigid_model_open_loop_forces(params, ff_line):
    res = replay(params, ff_line, actuation="force", flexible=False)
    # issue 3: open-loop forces keep E within 0.1 mm of the path over line-0.5
    assert path_error(res, ff_line).max() < 1e-4


def test_friction_adds_the_stribeck_force(params):
    ff0 = rigid_feedforward(params, "line-2")
    ff1 = rigid_feedforward(params, "line-2", friction=True)
    moving = np.abs(ff0.v[:, 1]) > 0.1
    extra = (ff1.F - ff0.F)[moving, 1]
    # above 0.1 m/s: Coulomb 10 N (Stribeck term decayed to e^-25) + 15 N s/m * v
    np.testing.assert_allclose(extra, 10.0 * np.sign(ff0.v[moving, 1])
                               + 15.0 * ff0.v[moving, 1], rtol=1e-6)


def test_flexible_replay_reference(params):
    ref = np.load(REF / "rigid_replay.npz")
    for name in tr.TRAJECTORY_NAMES:
        ff = rigid_feedforward(params, name)
        res = replay(params, ff)
        key = name.replace("-", "_").replace(".", "p")
        e = path_error(res, ff)
        # flexible-body vibration makes the rigid feedforward miss by mm, not um
        assert e.max() > 1e-4
        # deterministic model; 0.1 um covers solver round-off
        assert e.max() == pytest.approx(float(ref[f"{key}_e_max"]), abs=1e-7)
        np.testing.assert_allclose(res.E[::10], ref[f"{key}_E"], rtol=0, atol=1e-7)


def test_save_load_round_trip(tmp_path, ff_line):
    path = ff_line.save(tmp_path / "ff.npz")
    back = Feedforward.load(path)
    assert back.model == "rigid" and back.trajectory == "line-0.5"
    np.testing.assert_array_equal(back.F, ff_line.F)
    assert back.q_e is None
    assert back.meta["params"]["drive"]["force_constant"] == 60.0
    png = ff_line.plot(tmp_path / "ff.png")
    assert png.stat().st_size > 1000


def test_too_fast_trajectory_exceeds_current(params):
    fast = tr.line(*tr.REFERENCE_LINE, T=0.05, name="fast")
    with pytest.raises(TrajectoryError, match=r"current i2 = .* A at t = .* s exceeds the "
                                             r"limit \+-15 A"):
        rigid_feedforward(params, fast)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "lambda_exu.cli", *args],
                          capture_output=True, text=True, timeout=300)


def test_cli_feedforward(tmp_path):
    out = tmp_path / "ff.npz"
    r = _cli("feedforward", "--trajectory", "line-0.5", "--model", "rigid", "--out",
             str(out), "--json")
    assert r.returncode == 0, r.stderr
    peak = json.loads(r.stdout)["peak"]
    assert set(peak) == {"s", "v", "a", "F", "i"}
    assert Feedforward.load(out).trajectory == "line-0.5"
    # the text: peaks to 4 digits per mover, and where the file went
    r = _cli("feedforward", "--trajectory", "line-0.5", "--model", "rigid", "--out",
             str(out))
    assert r.returncode == 0, r.stderr
    first, second = r.stdout.splitlines()
    s1, s2 = peak["s"]
    assert f"peak |s| {s1:.4g} / {s2:.4g} m," in first and first.endswith("(movers 1 / 2)")
    assert second == f"  --out: {out}"


@pytest.mark.parametrize("traj", ["line-9", "nan"])
def test_cli_invalid_trajectory_writes_nothing(tmp_path, traj):
    out = tmp_path / "ff.npz"
    r = _cli("feedforward", "--trajectory", traj, "--out", str(out))
    assert r.returncode == 2 and "unknown trajectory" in r.stderr
    assert not out.exists()
