import numpy as np
import pytest

from lambda_exu.models import kinematics as kin

# rows of the table in docs/parameters.md: E, s1, s2, alpha1, alpha2 [deg]
TABLE = [((-0.60, -0.50), 0.0340, 0.1114, -150.0, -53.1),
         ((-0.75, -0.25), 0.0818, -0.1164, -165.5, -23.6),
         ((-0.80, -0.30), 0.1461, -0.1574, -162.5, -28.7)]


@pytest.mark.parametrize("E, s1, s2, a1, a2", TABLE)
def test_inverse_reproduces_table(params, E, s1, s2, a1, a2):
    p = kin.inverse(params, E)
    # the table is printed to 1e-4 m and 0.1 deg
    assert abs(p.s1 - s1) < 1e-4 and abs(p.s2 - s2) < 1e-4
    assert abs(np.degrees(p.alpha1) - a1) < 0.1
    assert abs(np.degrees(p.alpha2) - a2) < 0.1


def test_forward_inverse_round_trip(params):
    rng = np.random.default_rng(1)
    E = np.column_stack([rng.uniform(-0.85, -0.55, 200), rng.uniform(-0.55, -0.2, 200)])
    p = kin.inverse(params, E)
    f = kin.forward(params, p.s1, p.s2)
    # both directions are closed form: only round-off remains
    assert np.abs(f.E - E).max() < 1e-12
    assert np.abs(f.alpha2 - p.alpha2).max() < 1e-12
    # loop closes: |J - P2| = b
    assert np.allclose(np.linalg.norm(f.J - f.P2, axis=-1), params.short_link.length,
                       atol=1e-12)


def test_toggle(params):
    assert kin.toggle_sum(params) == pytest.approx(0.4216, abs=1e-4)
    assert kin.toggle_distance(params) == pytest.approx(np.sqrt(0.6**2 - 0.375**2))
    # beyond the toggle in y the short link cannot reach J
    with pytest.raises(kin.KinematicsError, match="toggle"):
        kin.inverse(params, (-0.7, -0.63), check=False)


@pytest.mark.parametrize("E, match", [((-0.6, 0.1), "below the rails"),
                                      ((-0.6, -1.2), "unreachable"),
                                      ((-0.3, -0.2), "stroke"),
                                      ((np.nan, -0.3), "NaN"),
                                      # numpy's conversion error, an IndexError before
                                      ("a", r"^E = 'a' must be numbers \(x, y\) \[m\]$"),
                                      (3.0, r"shape \(\.\.\., 2\), got shape \(\)$")])
def test_unreachable_points(params, E, match):
    with pytest.raises(kin.KinematicsError, match=match):
        kin.inverse(params, E)


def test_stroke_message_names_value_and_limit(params):
    with pytest.raises(kin.KinematicsError, match=r"s2 = 0.35 m exceeds the stroke \[-0.3, 0.3\]"):
        kin.forward(params, 0.0, 0.35)
    with pytest.raises(kin.KinematicsError, match="cannot close the loop"):
        kin.forward(params, -0.2, -0.2)


def test_forward_valid_across_toggle(params):
    # the mechanism passes the toggle smoothly; only the IK selects the working mode
    ts = kin.toggle_sum(params)
    p = kin.forward(params, np.array([ts / 2 - 0.05, ts / 2 + 0.05]), np.full(2, ts / 2))
    assert np.all(np.isfinite(p.E))


def test_inverse_motion_matches_finite_differences(params):
    t = np.linspace(0.0, 1.0, 2001)
    E = np.column_stack([-0.7 + 0.05 * np.sin(3 * t), -0.4 + 0.08 * np.cos(2 * t)])
    dE = np.column_stack([0.15 * np.cos(3 * t), -0.16 * np.sin(2 * t)])
    ddE = np.column_stack([-0.45 * np.sin(3 * t), -0.32 * np.cos(2 * t)])
    mm = kin.inverse_motion(params, E, dE, ddE)
    dt = t[1] - t[0]
    for x, dx, ddx in ((mm.pose.s1, mm.v1, mm.a1), (mm.pose.s2, mm.v2, mm.a2),
                       (mm.pose.alpha1, mm.dalpha1, mm.ddalpha1),
                       (mm.pose.alpha2, mm.dalpha2, mm.ddalpha2)):
        fd1 = (x[2:] - x[:-2]) / (2 * dt)
        fd2 = (x[2:] - 2 * x[1:-1] + x[:-2]) / dt**2
        # central differences are O(dt^2) = 2.5e-7 relative here; 1e-6 leaves margin
        assert np.abs(fd1 - dx[1:-1]).max() <= 1e-6 * np.abs(dx).max()
        assert np.abs(fd2 - ddx[1:-1]).max() <= 1e-6 * np.abs(ddx).max()
