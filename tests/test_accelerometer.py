"""The emulated accelerometer at E: the plant's true E acceleration
(``Model.end_effector_acceleration``, ``Model.end_effector_angle``), the sensor chain
(``AccelerometerSensor``) and its parameters (``Accelerometer``)."""
import math
from functools import lru_cache

import numpy as np
import pytest
from scipy import signal

from lambda_exu.exudyn_module import exu
from lambda_exu.experiments.demo import example_mover_motion
from lambda_exu.models.assembly import build_model
from lambda_exu.models.parameters import Accelerometer, ManipulatorParameters
from lambda_exu.models.sensors import AccelerometerSensor
from lambda_exu.models.simulation import integrate

OVT = exu.OutputVariableType
#: integration step of the reference runs [s]: small enough that the second
#: difference of E's position is a sharp reference (truncation h^2/12 a'''')
H = 2.5e-4
T_END = 0.3  # [s]


def _forces(t: float) -> tuple[float, float]:
    """Smooth mover forces from zero [N]: up to 16 m/s^2 at E and 0.7 rad/s of the
    long link within T_END, from rest."""
    return (40.0 * math.sin(2 * math.pi * 4 * t)**2,
            -30.0 * math.sin(2 * math.pi * 3 * t)**2)


#: columns of a run's samples
COL = {name: k for k, name in enumerate(
    ["t", "ax", "ay", "ax_local", "ay_local", "angle", "section", "frame", "centripetal"])}


def _sample(model, t: float) -> tuple:
    """What the tests compare (``COL``), read at the start of a step (the controller's
    view)."""
    mbs = model.mbs
    E = np.asarray(mbs.GetMarkerOutput(model.markers["E"], OVT.Position))[:2]
    P1 = np.asarray(mbs.GetMarkerOutput(model.markers["P1"], OVT.Position))[:2]
    omega = mbs.GetNodeOutput(model.frame_node, OVT.AngularVelocity)[2]
    frame = mbs.GetNodeOutput(model.frame_node, OVT.Rotation)[2]
    section = np.nan
    if model.reduced is not None:
        # the E section's direction from two of its mesh nodes (faces y = +-c, z = 0)
        nodes = model.reduced.interfaces["E"]
        X = model.reduced.mesh.nodes[nodes]
        mid = X[:, 2] == 0.0
        top, bottom = (int(nodes[mid][f(X[mid, 1])]) for f in (np.argmax, np.argmin))
        get = mbs.GetObjectOutputSuperElement
        d = np.subtract(get(model.long_link, OVT.Position, top),
                        get(model.long_link, OVT.Position, bottom))
        section = math.atan2(d[1], d[0]) - math.pi / 2
    return (t, *model.end_effector_acceleration(),
            *model.end_effector_acceleration(local=True), model.end_effector_angle(),
            section, frame, omega**2 * np.linalg.norm(E - P1))


@lru_cache(maxsize=None)
def _run(variant: str) -> tuple[np.ndarray, np.ndarray]:
    """(samples at the start of every step, E sensor positions) of a fast motion."""
    p = ManipulatorParameters()
    rows = []
    if variant == "position":
        # prescribed movers: sample in the pre-step function that sets the motion
        s0, motion = example_mover_motion(p, stroke=0.1, t0=0.0, T=0.25)
        holder = []

        def prescribed(t):
            if holder:
                m = holder[0]
                rows.append(_sample(m, m.mbs.systemData.GetTime(
                    exu.ConfigurationType.StartOfStep)))
            return motion(t)
        model = build_model(p, s0=s0, motion=prescribed)
        holder.append(model)
    else:
        kw = {"rigid": {"flexible": False}, "section": {"joint_markers": "section"},
              "force": {}}[variant]

        def controller(model, t):
            rows.append(_sample(model, t))
            return 0.0, 0.0  # the motion comes from the continuous forces= signal
        model = build_model(p, actuation="force", forces=_forces, controller=controller,
                            **kw)
    res = integrate(model, T_END, step=H)
    rows = np.array(rows)
    n = rows.shape[0]
    # one sample at the start of every step, on the E sensor's time grid
    assert np.allclose(res.t[:n], rows[:, 0], atol=1e-12, rtol=0)
    return rows, res.E[:n]


@pytest.mark.parametrize("variant", ["force", "position", "rigid", "section"])
def test_acceleration_matches_second_difference_of_E(variant):
    rows, E = _run(variant)
    a = rows[1:-1, COL["ax"]:COL["ay"] + 1]
    a_ref = (E[2:] - 2 * E[1:-1] + E[:-2]) / H**2
    # the second difference's truncation error at H (seen: 4e-4 m/s^2, 16x that at
    # 1 ms), against a peak acceleration of about 15 m/s^2
    tol = 2e-3
    assert np.abs(a).max() > 5.0
    # the motion is fast: the centripetal term alone is 50x the tolerance
    assert rows[:, COL["centripetal"]].max() > 50 * tol
    err = np.abs(a - a_ref).max()
    assert err < tol, f"{variant}: |a - second difference| = {err:.3g} m/s^2"


def test_acceleration_at_rest_is_zero(params):
    seen = []

    def controller(model, t):
        seen.append(np.r_[model.end_effector_acceleration(),
                          model.end_effector_acceleration(local=True)])
        return 0.0, 0.0
    model = build_model(params, actuation="force", controller=controller)
    before = model.end_effector_acceleration()
    integrate(model, 0.05)
    # the undeformed rest pose is a static equilibrium (gravity acts out of plane);
    # Newton's tolerance leaves the solver's accelerations at a few 1e-9 m/s^2 (while
    # E moves by 1e-15 m), five orders below the sensor's noise
    assert np.abs(before).max() < 1e-7
    assert len(seen) == 50 and np.abs(seen).max() < 1e-7


def test_angle_follows_the_E_section_and_turns_the_axes():
    rows, _ = _run("force")
    angle, section = rows[:, COL["angle"]], rows[:, COL["section"]]
    # the elastic rotation (tens of mrad here) is far above the tolerance
    assert np.abs(angle - rows[:, COL["frame"]]).max() > 0.01
    # round-off of the mesh nodes' positions over a 1 m link
    assert np.abs(angle - section).max() < 1e-10
    a = rows[:, COL["ax"]:COL["ay"] + 1]
    a_local = rows[:, COL["ax_local"]:COL["ay_local"] + 1]
    c, s = np.cos(section), np.sin(section)
    back = np.stack([c * a_local[:, 0] - s * a_local[:, 1],
                     s * a_local[:, 0] + c * a_local[:, 1]], axis=1)
    # rotating the local axes back by the node-pair angle: round-off of 16 m/s^2
    assert np.abs(back - a).max() < 1e-9


# -- the sensor chain ----------------------------------------------------------------
QUIET = {"bias_std": 0.0, "bias_walk": 0.0, "adc_resolution": 0.0}


@pytest.mark.parametrize("h", [1e-3, 2e-4])
def test_noise_has_the_density_over_the_nyquist_band(h):
    acc = Accelerometer(**QUIET)
    sensor = AccelerometerSensor(acc, np.random.default_rng(1), h=h)
    n = 2**15
    z = sensor.measure_signal(np.zeros((n, 2)))
    std = acc.noise_density * math.sqrt(1.0 / (2.0 * h))
    assert sensor.noise_std == pytest.approx(std, rel=1e-12)
    # the sample std of 2^15 samples has a relative standard error of 0.4 %: 5 sigma
    assert np.std(z, axis=0) == pytest.approx([std, std], rel=0.02)
    # the one-sided PSD (Welch) is noise_density^2 whatever the sample time; its mean
    # over 63 segments and all bins has a relative standard error below 1 % (3 sigma)
    f, psd = signal.welch(z, fs=1.0 / h, nperseg=1024, axis=0)
    assert psd[1:-1].mean(axis=0) == pytest.approx([acc.noise_density**2] * 2, rel=0.03)
    # white: the lag-1 correlation of 2^15 samples has a standard error of 0.0055
    r1 = [np.corrcoef(z[:-1, k], z[1:, k])[0, 1] for k in range(2)]
    assert np.abs(r1).max() < 0.03


def test_bias_prior_at_power_up():
    acc = Accelerometer(noise_density=0.0, bias_walk=0.0, adc_resolution=0.0)
    rng = np.random.default_rng(2)
    sensors = [AccelerometerSensor(acc, rng) for _ in range(2000)]
    b = np.array([s.measure([0.0, 0.0]) for s in sensors])  # the bias at sample 0
    assert sensors[0].bias_prior_std == acc.bias_std
    # 4000 draws: the std's relative standard error is 1.1 % (5 sigma) and the mean's
    # standard error 0.02 / sqrt(4000) = 3.2e-4 m/s^2 (5 sigma)
    assert b.std() == pytest.approx(acc.bias_std, rel=0.06)
    assert abs(b.mean()) < 5 * acc.bias_std / math.sqrt(b.size)
    # and it stays the offset of every later sample while the walk is off
    s = sensors[0]
    assert np.array_equal(s.measure([0.0, 0.0]), b[0])


def test_bias_random_walk_grows_with_sqrt_time():
    acc = Accelerometer(noise_density=0.0, bias_std=0.0, adc_resolution=0.0)
    h, n = 1e-2, 100  # one second
    rng = np.random.default_rng(3)
    b = []
    for _ in range(400):
        s = AccelerometerSensor(acc, rng, h=h)
        s.measure_signal(np.zeros((n, 2)))
        b.append(s.bias.copy())
    assert s.bias_walk_std == pytest.approx(acc.bias_walk * math.sqrt(h), rel=1e-12)
    # 800 draws: the std's relative standard error is 2.5 % (6 sigma)
    assert np.std(b) == pytest.approx(acc.bias_walk * math.sqrt(n * h), rel=0.15)


def test_low_pass_step_response_reaches_1_minus_1_over_e_at_tau():
    acc = Accelerometer(**QUIET)
    tau = acc.time_constant
    assert tau == pytest.approx(1.0 / (2 * math.pi * acc.bandwidth), rel=1e-15)
    h = tau / 50
    sensor = AccelerometerSensor(acc, h=h)
    z = sensor.measure_signal(np.ones((150, 2)))
    k = np.arange(1, 151)  # samples of the step taken
    # exact discretisation: the continuous step response at the samples, to round-off
    assert np.abs(z - (1 - np.exp(-k * h / tau))[:, None]).max() < 1e-14
    assert z[49] == pytest.approx([1 - 1 / math.e] * 2, abs=1e-14)


@pytest.mark.parametrize("bandwidth", [500.0, 50.0])
def test_noise_free_sensor_returns_the_low_passed_value(bandwidth):
    h, n = 1e-3, 400
    t = np.arange(n) * h
    a = np.stack([3 * np.sin(2 * np.pi * 7 * t) + 2 * np.sin(2 * np.pi * 130 * t),
                  -1.5 + 4 * np.cos(2 * np.pi * 23 * t)], axis=1)
    # reference: the continuous lag 1 / (tau s + 1), input held over the interval
    # that ends at each sample, from rest one sample before the first
    tau = 1.0 / (2 * np.pi * bandwidth)
    lag = signal.lti([1.0], [tau, 1.0])
    T = np.arange(n + 1) * h  # T[0]: one sample before the first
    U = np.vstack([a, a[-1:]])
    ref = np.stack([signal.lsim(lag, U[:, k], T, interp=False)[1][1:]
                    for k in range(2)], axis=1)
    exact = AccelerometerSensor(Accelerometer(bandwidth=bandwidth, **QUIET), h=h)
    # scipy's matrix exponential against the closed form: round-off
    assert np.abs(exact.measure_signal(a) - ref).max() < 1e-12
    acc = Accelerometer(bandwidth=bandwidth)  # default bias, noise and ADC
    z = AccelerometerSensor(acc, h=h).measure_signal(a)
    q = acc.adc_resolution
    # no rng: zero bias and noise; only the rounding to the ADC step is left
    assert np.abs(z - ref).max() <= q / 2 + 1e-12
    assert np.abs(z / q - np.round(z / q)).max() < 1e-9


@pytest.mark.parametrize("field, value, allowed", [
    ("noise_density", -1e-3, "[0, inf)"),
    ("bias_std", -0.02, "[0, inf)"),
    ("bias_walk", float("nan"), "[0, inf)"),
    ("bandwidth", 0.0, "(0, inf)"),
    ("bandwidth", float("inf"), "(0, inf)"),
    ("adc_resolution", -1e-3, "[0, inf)"),
])
def test_parameters_reject_bad_values(field, value, allowed):
    with pytest.raises(ValueError) as err:
        Accelerometer(**{field: value})
    assert str(err.value) == (f"Accelerometer.{field} = {value!r} is outside the "
                              f"allowed range {allowed}")


def test_parameters_defaults_and_types():
    acc = Accelerometer()
    assert acc.adc_resolution == pytest.approx(16 * 9.80665 / 2**16, rel=1e-15)
    assert hash(acc) == hash(Accelerometer())  # frozen: usable as a cache key
    with pytest.raises(ValueError, match=r"Accelerometer.noise_density = '1e-3' must "
                                         r"be a number, not str"):
        Accelerometer(noise_density="1e-3")
    with pytest.raises(ValueError, match=r"h = 0 s must be a finite number > 0"):
        AccelerometerSensor(acc, h=0)
    with pytest.raises(ValueError, match="two finite numbers"):
        AccelerometerSensor(acc).measure([0.0, float("nan")])
