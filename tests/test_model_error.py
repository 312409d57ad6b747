"""Model error as an input: the feedforward and the controllers are designed on the model
(``params``), Exudyn simulates the plant (``plant``)."""
import numpy as np
import pytest

import lambda_exu as lx
from lambda_exu.inversion import cache

STIFFER = 1.05


@pytest.fixture(scope="module")
def params():
    return lx.ManipulatorParameters()


@pytest.fixture(scope="module")
def stiff(params):
    E = params.long_link.youngs_modulus
    return params.updated({"long_link": {"youngs_modulus": STIFFER * E}})


@pytest.fixture(scope="module")
def ff(params):
    return lx.cached_feedforward(params, "line-0.5", "elastic")


@pytest.fixture(scope="module")
def stiff_runs(params, stiff, ff):
    rigid = lx.cached_feedforward(params, "line-0.5", "rigid")
    return {1: lx.run_closed_loop(case=1, trajectory="line-0.5", plant=stiff, feedforward=ff),
            4: lx.run_closed_loop(case=4, trajectory="line-0.5", plant=stiff,
                                  feedforward=rigid)}


def test_feedforward_comes_from_the_model_not_the_plant(params, stiff, monkeypatch):
    computed = []
    real = cache.elastic_feedforward

    def spy(p, *a, **kw):
        computed.append(p)
        return real(p, *a, **kw)

    monkeypatch.setattr(cache, "elastic_feedforward", spy)
    cache._computed.cache_clear()
    run = lx.run_closed_loop(case=1, trajectory="line-2", plant=stiff, t_end=5.0)
    # at most one inversion (a cold cache), and never on the plant's parameters
    assert all(p == params for p in computed) and len(computed) <= 1
    assert lx.ManipulatorParameters.from_dict(run.ff.meta["params"]) == params
    assert run.meta["params"] == params.to_dict()
    assert run.meta["plant"] == stiff.to_dict()
    E = params.long_link.youngs_modulus
    assert run.meta["plant_difference"] == {"long_link.youngs_modulus": [STIFFER * E, E]}


def test_default_plant_is_the_model(stiff_runs, params):
    run = lx.run_closed_loop(case=4, trajectory="line-2", params=params)
    assert run.meta["plant_difference"] == {} and run.meta["plant"] == run.meta["params"]


def test_feedforward_of_another_model_is_refused(stiff, ff):
    with pytest.raises(lx.FeedforwardMismatch,
                       match=r"long_link\.youngs_modulus \(feedforward 7e\+10, model "
                             r"7\.35e\+10\)"):
        lx.run_closed_loop(case=1, trajectory="line-0.5", params=stiff, feedforward=ff)
    with pytest.raises(lx.FeedforwardMismatch, match="case 4 uses a rigid feedforward"):
        lx.run_closed_loop(case=4, trajectory="line-0.5", feedforward=ff)
    with pytest.raises(lx.FeedforwardMismatch, match="feedforward of 'line-0.5' used on"):
        lx.run_closed_loop(case=1, trajectory="line-2", feedforward=ff)


def test_stiffer_plant_replay(params, stiff, ff):
    """The exact inversion of the model misses a 5 % stiffer link by 0.72 mm (1.1 um on
    the model itself); the miss is a first-order effect of the stiffness error, so half
    the error gives about half the miss."""
    nominal = lx.path_error(lx.replay(params, ff), ff).max()
    e5 = lx.path_error(res := lx.replay(stiff, ff), ff).max()
    assert res.meta["plant_difference"] == {"long_link.youngs_modulus": [
        stiff.long_link.youngs_modulus, params.long_link.youngs_modulus]}
    half = params.updated({"long_link": {
        "youngs_modulus": (1 + (STIFFER - 1) / 2) * params.long_link.youngs_modulus}})
    e25 = lx.path_error(lx.replay(half, ff), ff).max()
    assert nominal < 2e-6  # the replay of the exact inverse (README: 1.1 um)
    # measured 0.720 mm; solver settings and marker changes move E by < 1 um, the band
    # is 20x that
    assert e5 == pytest.approx(0.720e-3, abs=20e-6)
    # second-order terms: measured ratio 0.49
    assert e25 / e5 == pytest.approx(0.5, abs=0.05)


def test_stiffer_plant_closed_loop(stiff_runs):
    """Case 1's advantage shrinks from 180x to 19x on a 5 % stiffer plant (measured:
    e_max 0.766 mm against 14.5 mm; nominal 0.087 against 15.4 mm)."""
    e1, e4 = stiff_runs[1].metrics.e_max, stiff_runs[4].metrics.e_max
    # encoder quantisation and friction turn round-off into up to a few um of E
    # (reference tests), 30 um bands
    assert e1 == pytest.approx(0.766e-3, abs=30e-6)
    assert e4 == pytest.approx(14.54e-3, abs=30e-6)
    assert e1 < e4 / 10


def test_plant_must_be_parameters():
    with pytest.raises(TypeError, match="plant must be ManipulatorParameters .*, not dict"):
        lx.run_closed_loop(plant={"long_link": {}})


def test_gauge_errors_the_calibration_does_and_does_not_remove(params):
    """The bridge measures with the plant's gauge and converts with the model's: the
    shunt calibration removes an amplifier gain error but not a gauge factor error
    (the shunt's resistance change is turned into strain with the nominal factor)."""
    from dataclasses import replace

    from lambda_exu.models.sensors import StrainGaugeBridge

    g = params.gauge
    kappa = 0.05  # 1/m, noise-free chain
    for real, ratio in ((replace(g, amplifier_gain=1.1 * g.amplifier_gain), 1.0),
                        (replace(g, gauge_factor=1.05 * g.gauge_factor), 1.05)):
        bridge = StrainGaugeBridge(real, assumed=g)
        bridge.calibrate()
        # the 16-bit ADC quantises the reading: 2e-4 relative at this curvature
        assert bridge.measure(kappa) / kappa == pytest.approx(ratio, rel=3e-4)


def test_feedforward_of_another_path_is_refused(params):
    """The trajectory check compares the path itself, not only the name: a feedforward
    whose desired E is off the trajectory by 1 mm is refused, naming where."""
    import dataclasses

    from lambda_exu.controllers.cases import get_case
    from lambda_exu.controllers.closed_loop import check_feedforward

    ff = lx.cached_feedforward(params, "line-2", "rigid")
    moved = dataclasses.replace(ff, E=ff.E + np.array([0.0, 1e-3]))
    with pytest.raises(lx.FeedforwardMismatch, match=r"computed for another path than "
                                                     r"this trajectory 'line-2': E 1 mm"):
        lx.run_closed_loop(case=4, trajectory="line-2", params=params, feedforward=moved)
    # the same path evaluated again passes (PATH_TOLERANCE 1 nm)
    check_feedforward(dataclasses.replace(ff, E=ff.E + 1e-10), params, get_case(4),
                      lx.get_trajectory("line-2"))
