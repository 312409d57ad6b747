"""The 6-coordinate CB + Gramian model against a 20+-mode Craig-Bampton model,
assembled in the mechanism at the three reference poses (issue 2, item 5)."""
import numpy as np
import pytest

from lambda_exu.models.linear import linearize
from lambda_exu.models.reduction import reduce_link


@pytest.fixture(scope="module")
def systems(params, pose_s):
    out = []
    for s1, s2 in pose_s:
        row = {}
        for name, kw in (("g6", {}), ("cb", {"method": "cb"})):
            row[name, "locked"] = linearize(params, s1, s2, movers="locked", **kw)
            row[name, "free"] = linearize(params, s1, s2, movers="free", **kw)
        out.append(row)
    return out


def test_reduced_sizes(params):
    assert reduce_link(params).n_modes == 6
    assert reduce_link(params, "cb").n_modes >= 20


def test_locked_frequencies(systems):
    for row in systems:
        f6 = row["g6", "locked"].frequencies(3)
        fcb = row["cb", "locked"].frequencies(3)
        err = np.abs(f6 / fcb - 1)
        assert err[0] < 0.02 and err[1] < 0.02 and err[2] < 0.05  # issue 2 tolerances


def test_static_deflection_of_E(systems):
    for row in systems:
        c6 = row["g6", "locked"].static_compliance()
        ccb = row["cb", "locked"].static_compliance()
        # 1 % of the largest compliance (issue 2): static completeness of the CB stage
        assert np.abs(c6 - ccb).max() < 0.01 * np.abs(ccb).max()


def _lowest_zero_pairs(z):
    """The two lowest zero groups: modulus of the oscillatory pair, then the unstable
    and the stable member of the real pair."""
    real = z[np.abs(z.imag) <= 1.0].real
    return np.array([np.abs(z[np.abs(z.imag) > 1.0]).min(), real[real > 0].min(),
                     -real[real < 0].max()])


def test_transmission_zeros(systems):
    for row in systems:
        z6 = _lowest_zero_pairs(row["g6", "free"].zeros())
        zcb = _lowest_zero_pairs(row["cb", "free"].zeros())
        assert np.all(np.abs(z6 / zcb - 1) < 0.03)  # issue 2: within 3 %


def test_against_internal_dynamics_reference(systems):
    """docs/internal-dynamics.md: independent models; 'a few per cent'."""
    row = systems[0]  # E = (-0.6, -0.5)
    f_locked = row["g6", "locked"].frequencies(4)
    np.testing.assert_allclose(f_locked, [4.8, 31.8, 74.7, 120], rtol=0.03)
    f_free = row["g6", "free"].frequencies(3)
    assert f_free[2] == pytest.approx(5.1, rel=0.03)
    z = row["g6", "free"].zeros()
    # above ~1000 1/s the zeros depend on the discretisation (docs/internal-dynamics.md)
    z = z[np.abs(z) < 1000.0]
    unstable = z[z.real > 1.0]
    assert unstable.size == 1 and unstable[0].real == pytest.approx(184.5, rel=0.03)
    osc = z[np.abs(z.imag) > 1.0]
    slow = osc[np.argmin(np.abs(osc))]
    assert abs(slow.imag) == pytest.approx(148.3, rel=0.03)
    assert slow.real == pytest.approx(-3.63, rel=0.1)  # damping model, 10 %


def test_modal_truncation_is_not_static_complete(params, systems, pose_s):
    """The comparison the reduction note warns about: 6 lowest modes lose statics."""
    s1, s2 = pose_s[0]
    cm = linearize(params, s1, s2, movers="locked", method="modal").static_compliance()
    ccb = systems[0]["cb", "locked"].static_compliance()
    c6 = systems[0]["g6", "locked"].static_compliance()
    assert np.abs(c6 - ccb).max() < np.abs(cm - ccb).max()


def test_more_elastic_coordinates_than_resolved_are_refused(params):
    """n_elastic beyond what the Gramians resolve was cut to that many without a word
    (20 and 30 both gave 11 coordinates); the bound the message names is the real one:
    that many are built."""
    import re

    from lambda_exu.exceptions import ParameterError

    with pytest.raises(ParameterError, match=r"^Reduction.n_elastic = 40: the Gramians "
                                             r"resolve \d+ balanced directions; allowed: "
                                             r"1\.\.\d+ \(n_fixed_interface = 14\)$") as err:
        reduce_link(params.updated({"reduction": {"n_elastic": 40}}))
    most = int(re.search(r"allowed: 1\.\.(\d+)", str(err.value)).group(1))
    assert 6 <= most < 40
    assert reduce_link(params.updated({"reduction": {"n_elastic": most}})).n_modes == most
    cb = reduce_link(params, "cb").n_modes
    with pytest.raises(ParameterError, match=rf"exceeds the Craig-Bampton basis of {cb} "):
        reduce_link(params.updated({"reduction": {"n_elastic": cb + 1}}), "modal")
