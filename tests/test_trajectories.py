import numpy as np
import pytest

from lambda_exu.inversion import trajectories as tr
from lambda_exu.inversion.trajectories import TrajectoryError


def test_rest_to_rest_law():
    s, ds, dds, ddds = tr.rest_to_rest(np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(s, [0.0, 0.5, 1.0], atol=1e-15)
    for d in (ds, dds, ddds):
        assert d[0] == 0.0 and abs(d[2]) < 1e-12  # C3 at both rests


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_reference_trajectories(name):
    traj = tr.get_trajectory(name)
    t0, t1 = traj.window
    assert t0 == 1.0 and traj.t_end == pytest.approx(t1 + 1.5)
    assert traj.T == float(name.split("-")[1])
    r, r1, r2, r3 = traj.evaluate(np.array([0.0, t1 + 0.1]))
    start = (-0.6, -0.5) if name.startswith("line") else (-0.8, -0.3)
    np.testing.assert_allclose(r[0], start, atol=1e-15)
    assert np.all(r1 == 0) and np.all(r2 == 0) and np.all(r3 == 0)


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_derivatives_match_finite_differences(name):
    traj = tr.get_trajectory(name)
    # inside the motion window: the jerk has a corner at the rests (C3, not C4)
    t0, t1 = traj.window
    t = np.linspace(t0 + 1e-3, t1 - 1e-3, 4001)
    dt = t[1] - t[0]
    r, r1, r2, r3 = traj.evaluate(t)
    for y, dy in ((r, r1), (r1, r2), (r2, r3)):
        fd = (y[2:] - y[:-2]) / (2 * dt)
        # central differences: O(dt^2) ~ 1e-7 relative on this grid
        assert np.abs(fd - dy[1:-1]).max() <= 1e-5 * np.abs(dy).max()


def test_ellipse_geometry():
    traj = tr.get_trajectory("ellipse-2")
    r = traj.position(np.linspace(1.0, 3.0, 2001))
    c = np.array([-0.65, -0.30])
    q = ((r[:, 0] - c[0]) / 0.15) ** 2 + ((r[:, 1] - c[1]) / 0.10) ** 2
    np.testing.assert_allclose(q, 1.0, atol=1e-12)
    # counter-clockwise: from the left end the path goes down first
    assert r[100, 1] < -0.3
    np.testing.assert_allclose(r[-1], r[0], atol=1e-12)


def test_custom_path():
    traj = tr.Trajectory("custom", tr.line_path((-0.7, -0.4), (-0.7, -0.35)), T=1.0)
    assert traj.kind == "custom"
    assert traj.time_grid(0.01).size == int(round(traj.t_end / 0.01)) + 1


@pytest.mark.parametrize("make, match", [
    (lambda: tr.get_trajectory("line-9"), "unknown trajectory 'line-9'; known"),
    (lambda: tr.line((-0.6, -0.5), (-0.75, -0.25), T=0.0), "T = 0.0 s must be > 0"),
    (lambda: tr.line((-0.6, -0.5), (-0.75, -0.25), T=float("nan")), "finite"),
    (lambda: tr.line((np.nan, -0.5), (-0.75, -0.25), T=1.0), "finite"),
    (lambda: tr.get_trajectory("line-2").time_grid(-1e-3), "dt"),
])
def test_invalid_trajectories(make, match):
    with pytest.raises(TrajectoryError, match=match):
        make()


def _arc(wrong):
    """A quarter arc of 0.1 m; ``wrong`` names the derivative it returns as zeros."""
    def path(sigma):
        a = 0.5 * np.pi * np.asarray(sigma, dtype=float)
        c, s = np.cos(a), np.sin(a)
        k = 0.5 * np.pi
        out = [np.stack([-0.6 + 0.1 * c, -0.5 + 0.1 * s], -1),
               0.1 * k * np.stack([-s, c], -1), 0.1 * k**2 * np.stack([-c, -s], -1),
               0.1 * k**3 * np.stack([s, -c], -1)]
        if wrong is not None:
            out[wrong] = np.zeros_like(out[0])
        return tuple(out)
    return path


@pytest.mark.parametrize("wrong, name", [(1, "r'"), (2, "r''"), (3, "r'''")])
def test_wrong_path_derivatives_are_refused(wrong, name):
    """Zeros for r' ran without a word (e_max 1.94 against 0.153 mm, case 1)."""
    tr.Trajectory("arc", _arc(None), T=1.0)  # the exact derivatives pass
    # so do a spline's, whose r''' jumps at the knots (which fall on the checked points),
    # and constants as (2,) arrays, which the trajectory broadcasts
    from scipy.interpolate import CubicSpline

    x = np.linspace(0.0, 1.0, 101)
    cs = CubicSpline(x, _arc(None)(x)[0])
    tr.Trajectory("spline", lambda s: tuple(cs(s, k) for k in range(4)), T=1.0)
    zero = np.zeros(2)
    tr.Trajectory("still", lambda s: (np.zeros((np.size(s), 2)) + [-0.6, -0.5], zero, zero,
                                      zero), T=1.0)
    with pytest.raises(TrajectoryError, match=rf"^path of 'arc': {name} at sigma = 0.13 is "
                                              r"\(0, 0\) m, the difference quotient of"):
        tr.Trajectory("arc", _arc(wrong), T=1.0)


def test_workspace_errors_name_time_point_and_limit(params):
    far = tr.line((-0.6, -0.5), (-0.3, -0.2), T=1.0, name="far")
    with pytest.raises(TrajectoryError, match=r"'far'.*s1 = .* m at t = .* s exceeds the "
                                             r"stroke \[-0.3, 0.3\] m"):
        tr.check_workspace(params, far)
    high = tr.line((-0.6, -0.5), (-0.6, 0.1), T=1.0, name="high")
    with pytest.raises(TrajectoryError, match=r"E = \(-0.6, .*\) m at t = .* s is unreachable"):
        tr.check_workspace(params, high)
    toggle = tr.line((-0.6, -0.5), (-0.5, -0.62), T=1.0, name="toggle")
    with pytest.raises(TrajectoryError, match="toggle"):
        tr.check_workspace(params, toggle)
    stretched = tr.line((-0.8, -0.3), (-0.98, -0.15), T=1.0, name="stretched")
    with pytest.raises(TrajectoryError, match="stretched|stroke"):
        tr.check_workspace(params, stretched)


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_reference_trajectories_in_workspace(params, name):
    pose = tr.check_workspace(params, tr.get_trajectory(name))
    s_sum = pose.s1 + pose.s2
    # docs/parameters.md: along the reference trajectories s1 + s2 stays in [-0.06, 0.15] m
    assert s_sum.min() > -0.065 and s_sum.max() < 0.155


def test_custom_paths_get_names_of_their_own():
    """The default name of a custom line or ellipse carries its geometry: runs, cache
    entries and feedforward checks tell trajectories apart by name."""
    assert tr.line(*tr.REFERENCE_LINE, 0.5).name == "line-0.5"
    assert tr.ellipse(*tr.REFERENCE_ELLIPSE, 2.0).name == "ellipse-2"
    other = tr.line((-0.6, -0.5), (-0.70, -0.30), 0.5)
    assert other.name == "line-0.5-from--0.6_-0.5-to--0.7_-0.3"
    flat = tr.ellipse((-0.65, -0.30), 0.15, 0.05, 2.0)
    assert flat.name == "ellipse-2-at--0.65_-0.3-0.15x0.05-phase3.14159"
    assert tr.ellipse(*tr.REFERENCE_ELLIPSE, 2.0, phase0=0.0).name != "ellipse-2"
    # other rests: named apart, so the reference path with them is not refused
    assert tr.line(*tr.REFERENCE_LINE, 2.0, t0=0.5, rest_after=2.0).name == \
        "line-2-t0-0.5-rest-2"


@pytest.mark.parametrize("make", [
    lambda: tr.line((-0.6, -0.5), (-0.70, -0.30), 0.5, name="line-0.5"),  # path
    lambda: tr.line(*tr.REFERENCE_LINE, 0.7, name="line-2"),  # duration
    lambda: tr.line(*tr.REFERENCE_LINE, 2.0, name="line-2", t0=0.5),  # timing
    lambda: tr.ellipse(*tr.REFERENCE_ELLIPSE, 2.0, name="ellipse-2", phase0=0.0),
    # the kind sets the camera's frame rate
    lambda: tr.Trajectory("ellipse-2", tr.ellipse_path(*tr.REFERENCE_ELLIPSE, np.pi), 2.0)])
def test_a_reference_name_on_another_trajectory_is_refused(make):
    with pytest.raises(TrajectoryError, match="is a reference trajectory's"):
        make()
    # the reference itself, built the same way, keeps its name
    assert tr.line(*tr.REFERENCE_LINE, 2.0, name="line-2").name == "line-2"


def test_grid_spacing_range():
    """Below the controllers' shortest sample time the grid would only fill memory."""
    line = tr.get_trajectory("line-0.5")
    with pytest.raises(TrajectoryError, match=r"dt = 1e-06 s is outside the allowed "
                                              r"range \[1e-05, 0.05\] s for 'line-0.5'"):
        line.time_grid(1e-6)
    with pytest.raises(TrajectoryError, match="dt = inf s is outside"):
        line.time_grid(float("inf"))
    assert line.time_grid(np.float32(1e-3)).size == 3001  # numpy numbers are numbers
    assert line.time_grid(1e-5).size == 300001
