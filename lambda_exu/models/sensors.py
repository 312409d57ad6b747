"""Measurement emulation: strain-gauge bridge (curvature), camera tracking (E) and an
optional accelerometer at E.

The bridge and the camera follow sections 2.1 and 2.2 of the paper and the values of
``params.gauge`` and ``params.camera``; the accelerometer (not in the paper) those of an
:class:`~lambda_exu.models.parameters.Accelerometer`. Noise comes from a
``numpy.random.Generator`` passed in by the caller: the same seed gives bit-identical
measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .parameters import Accelerometer, Camera, StrainGauge
from ..exceptions import MeasurementError

if TYPE_CHECKING:
    from scipy.interpolate import CubicSpline

__all__ = ['StrainGaugeBridge', 'AccelerometerSensor', 'CameraMeasurement',
           'motion_onset', 'camera_frames', 'CameraCalibration', 'calibrate_camera',
           'camera_measurement', 'CAMERA_SYNCS', 'ONSET_DISTANCE', 'FIT_DISTANCE',
           'MIN_FIT_FRAMES', 'MAX_FIT_INFLATION']

#: gauge noise samples the bridge draws at a time (a few seconds of a run at 1 kHz
#: come in a handful of draws)
NOISE_BLOCK = 1024


def _finite(name: str, x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        raise MeasurementError(f"{name} is empty")
    if not np.all(np.isfinite(x)):
        k = int(np.argmax(~np.isfinite(x.reshape(x.shape[0], -1)).any(axis=1)))
        raise MeasurementError(f"{name} contains NaN/inf (first at sample {k})")
    return x


# -- strain-gauge bridge ---------------------------------------------------------------
class StrainGaugeBridge:
    """Full Wheatstone bridge on both faces with amplifier, drift, noise and ADC.

    Signal chain: kappa -> surface strain eps = -kappa d_n (the gauge face at +d_n) ->
    bridge output U_o = k eps U_i (four active arms) -> amplified U = G U_o + offset(t)
    + noise, quantised. The inverse is eq. (1): kappa = -U_o / (k d_n U_i) with the
    gain from the additive calibration signal and the offset from sensor zeroing.

    Parameters
    ----------
    gauge : StrainGauge
        The gauge as it is (the plant's): position, factor, distance, chain.
    rng : numpy.random.Generator, optional
        Noise source, the bridge's own (it draws ahead, in blocks: the same numbers
        as one draw per sample); None gives the noise-free chain.
    h : float
        Sample time [s] (drift integrates over it).
    assumed : StrainGauge, optional
        The gauge data eq. (1) and the calibration assume (the model's); default
        ``gauge``. A gauge factor or distance that differs from the real one is a
        sensor model error that the calibration does not remove.
    """

    def __init__(self, gauge: StrainGauge, rng: np.random.Generator | None = None,
                 h: float = 1e-3, assumed: StrainGauge | None = None) -> None:
        self.g = gauge
        self.assumed = gauge if assumed is None else assumed
        self.rng = rng
        self._noise: list[float] = []  # drawn ahead, in reverse: pop() is the next
        self.h = h
        self._bridge = -gauge.gauge_factor * gauge.distance * gauge.excitation  # U_o/kappa
        self.offset = 0.0
        self.gain_estimate = gauge.amplifier_gain
        self.offset_estimate = 0.0

    def _adc(self, U: float) -> float:
        q = self.g.adc_resolution
        return round(U / q) * q

    def output(self, kappa: float, u_add: float = 0.0) -> float:
        """One amplified, quantised sample [V] for a curvature [1/m], with an optional
        additive signal ``u_add`` at the bridge output [V] (the calibration signal).
        Noise and drift are on only with a random generator."""
        g = self.g
        noise = 0.0
        if self.rng is not None:
            self.offset += g.drift_rate * self.h
            if not self._noise:  # a draw per call costs a third of the chain
                self._noise = self.rng.standard_normal(NOISE_BLOCK)[::-1].tolist()
            noise = g.noise_rms * self._noise.pop()
        return self._adc(g.amplifier_gain * (self._bridge * kappa + u_add) + self.offset
                         + noise)

    def calibrate(self, n: int = 200) -> float:
        """Zero the sensor at rest and estimate the amplifier gain with the additive
        calibration signal (means over ``n`` samples each); returns the gain."""
        g, a = self.g, self.assumed
        zero = np.mean([self.output(0.0) for _ in range(n)])
        # the shunt's resistance change is what the nominal gauge factor turns into the
        # calibration strain: an error of the real gauge factor is not calibrated out
        cal = np.mean([self.output(0.0, a.gauge_factor * a.calibration_strain
                                   * g.excitation) for _ in range(n)])
        self.offset_estimate = float(zero)
        self.gain_estimate = float((cal - zero)
                                   / (a.gauge_factor * a.calibration_strain * a.excitation))
        return self.gain_estimate

    def to_curvature(self, U: float | np.ndarray) -> float | np.ndarray:
        """Eq. (1) with the calibrated gain and offset [1/m]."""
        a = self.assumed
        # a float stays a float: the array path cost more than the rest of a
        # controller sample's chain
        U = U if isinstance(U, float) else np.asarray(U)
        U_o = (U - self.offset_estimate) / self.gain_estimate
        return -U_o / (a.gauge_factor * a.distance * a.excitation)

    def measure(self, kappa: float) -> float:
        """Curvature as the controller sees it, one sample [1/m] (online use)."""
        return self.to_curvature(self.output(kappa))

    def measure_signal(self, kappa: np.ndarray) -> np.ndarray:
        """Curvature samples as measured, for a whole signal [1/m] (offline use)."""
        kappa = _finite("kappa", kappa)
        return np.array([self.measure(k) for k in kappa])


# -- accelerometer ---------------------------------------------------------------------
class AccelerometerSensor:
    """Two-axis accelerometer at E: low-pass, bias, noise and ADC, one sample per call.

    Signal chain per sample k, both axes alike and independent (h the sample time,
    tau = ``acc.time_constant``)::

        y_k     = d y_(k-1) + (1 - d) a_k,    d = exp(-h / tau),  y_(-1) = 0
        z_k     = Q(y_k + b_k + n_k),         n_k ~ N(0, noise_std^2)
        b_(k+1) = b_k + w_k,                  w_k ~ N(0, bias_walk_std^2)
        b_0 ~ N(0, bias_prior_std^2)

    - Axes: ``a_k`` is the true acceleration in the sensor's axes, x along the long
      link at E and y perpendicular to it
      (:meth:`~lambda_exu.models.assembly.Model.end_effector_acceleration` with
      ``local=True``; the axes turn by ``Model.end_effector_angle``).
    - Low-pass: the first-order lag 1 / (tau s + 1) discretised exactly for an input
      held over the sample interval that ends at sample k (the plant's acceleration
      at a sample is the one under the force held over the preceding step), so that
      its step response at the samples is the continuous 1 - exp(-t / tau). It
      starts at rest (y = 0).
    - Noise: white, of one-sided amplitude density ``acc.noise_density`` over the
      band up to the Nyquist frequency 1 / (2 h), added to the sampled output:
      ``noise_std = noise_density * sqrt(1 / (2 h))`` per sample and axis,
      uncorrelated between samples (a measurement noise covariance noise_std^2 I).
    - Bias: drawn at construction (power-up) from the prior, then a random walk of
      ``bias_walk_std = acc.bias_walk * sqrt(h)`` per sample.
    - ADC: rounding to multiples of ``acc.adc_resolution`` (none for 0).

    Parameters
    ----------
    acc : Accelerometer
        The sensor's data.
    rng : numpy.random.Generator, optional
        Noise source; None gives the noise-free chain (no noise, zero bias, no walk;
        low-pass and ADC as with noise).
    h : float
        Sample time [s].

    Raises
    ------
    MeasurementError
        For a sample time that is not a positive finite number.
    """

    def __init__(self, acc: Accelerometer, rng: np.random.Generator | None = None,
                 h: float = 1e-3) -> None:
        if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0):
            raise MeasurementError(f"AccelerometerSensor.h = {h!r} s must be a finite "
                                   "number > 0")
        self.acc = acc
        self.rng = rng
        self.h = float(h)
        #: filter coefficient exp(-h / tau) of the low-pass [-]
        self.decay = math.exp(-self.h / acc.time_constant)
        #: white output noise per sample and axis [m/s^2]
        self.noise_std = acc.noise_std(self.h)
        #: bias random-walk increment per sample and axis [m/s^2]
        self.bias_walk_std = acc.bias_walk * math.sqrt(self.h)
        #: standard deviation of the bias at the first sample, per axis [m/s^2]
        self.bias_prior_std = acc.bias_std
        #: current bias [m/s^2], shape (2,)
        self.bias = np.zeros(2) if rng is None else \
            acc.bias_std * rng.standard_normal(2)
        #: low-pass output (before bias, noise and ADC) [m/s^2], shape (2,)
        self.state = np.zeros(2)

    @property
    def time_constant(self) -> float:
        """Time constant tau of the low-pass [s]."""
        return self.acc.time_constant

    def measure(self, a_true: np.ndarray) -> np.ndarray:
        """One sample [m/s^2], shape (2,).

        Parameters
        ----------
        a_true : array_like, shape (2,)
            True acceleration of E in the sensor's axes at this sample [m/s^2].

        Raises
        ------
        MeasurementError
            For an input that is not two finite numbers.
        """
        # plain floats: a fraction of the cost of (2,) array arithmetic per sample
        try:
            ax, ay = (float(v) for v in a_true)
        except (TypeError, ValueError):
            ax = ay = math.nan
        if not (math.isfinite(ax) and math.isfinite(ay)):
            raise MeasurementError(f"accelerometer input {a_true!r} must be two finite "
                                   "numbers [m/s^2]")
        d, y, b = self.decay, self.state, self.bias
        y[0] = d * y[0] + (1.0 - d) * ax
        y[1] = d * y[1] + (1.0 - d) * ay
        zx, zy = y[0] + b[0], y[1] + b[1]
        if self.rng is not None:
            n = self.rng.standard_normal(4)
            zx += self.noise_std * n[0]
            zy += self.noise_std * n[1]
            b[0] += self.bias_walk_std * n[2]
            b[1] += self.bias_walk_std * n[3]
        q = self.acc.adc_resolution
        if q > 0:
            zx, zy = round(zx / q) * q, round(zy / q) * q
        return np.array([zx, zy])

    def measure_signal(self, a_true: np.ndarray) -> np.ndarray:
        """Samples as measured, for a whole signal [m/s^2] (offline use).

        Parameters
        ----------
        a_true : ndarray, shape (n, 2)
            True acceleration in the sensor's axes, one row per sample [m/s^2].

        Raises
        ------
        MeasurementError
            For an empty or non-finite signal or one of another shape.
        """
        a = _finite("acceleration", a_true)
        if a.ndim != 2 or a.shape[1] != 2:
            raise MeasurementError(f"acceleration has shape {a.shape}; expected (n, 2)")
        return np.array([self.measure(row) for row in a])


# -- camera ----------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraMeasurement:
    """Calibrated, synchronised camera estimate of E.

    Attributes
    ----------
    t_frames : ndarray
        Frame times on the camera's clock [s].
    E_frames : ndarray, shape (n, 2)
        Calibrated E of each frame [m].
    offset : float
        Clock offset found by the synchronisation, camera minus reference clock [s]
        (a reference time t is camera time t + offset).
    spline : CubicSpline
        E(t) on the camera's clock (:meth:`at` evaluates it on the reference clock).
    """

    t_frames: np.ndarray
    E_frames: np.ndarray
    offset: float
    spline: CubicSpline

    def at(self, t: np.ndarray) -> np.ndarray:
        """E at evaluation times of the reference clock [m]."""
        return self.spline(np.asarray(t) + self.offset)


#: clock synchronisations of :func:`camera_measurement`
CAMERA_SYNCS = ("onset", "fit")
#: the paper's synchronisation: where E has moved this far from its start [m]
ONSET_DISTANCE = 2e-3
#: the fitted clock uses the frames from half the onset distance to this distance from
#: the start [m]: the smooth start, where the paper assumes measurement and simulation
#: agree, but fast enough that a pixel is a fraction of a millisecond (line-0.5: 7
#: frames, ellipse-2: 16)
FIT_DISTANCE = 20e-3
#: frames the fitted clock needs between half the onset distance and FIT_DISTANCE (with
#: one, the translation absorbs any offset)
MIN_FIT_FRAMES = 3
#: the largest growth of the fitted offset's spread that the free translation may
#: cause (the toolkit's rest-to-rest laws: 2.1-2.5; a start at constant speed: 1e12)
MAX_FIT_INFLATION = 5.0


def motion_onset(t: np.ndarray, E: np.ndarray, distance: float = ONSET_DISTANCE) -> float:
    """First time at which E is ``distance`` [m] from its start, linearly interpolated."""
    d = np.linalg.norm(E - E[0], axis=1)
    k = int(np.argmax(d >= distance))
    if d[k] < distance:
        raise MeasurementError(f"E never moves {distance * 1e3:g} mm from its start")
    if k == 0:
        return float(t[0])
    return float(t[k - 1] + (distance - d[k - 1]) / (d[k] - d[k - 1]) * (t[k] - t[k - 1]))


def _rot(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


def _pixels(camera: Camera, P: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """Camera image of plane points (..., 2) [m]: rotated camera axes, whole-pixel
    centroids, centroid noise [pixel]."""
    R = _rot(camera.rotation).T  # inertial -> camera axes
    px = np.round(P @ R.T / camera.pixel_size)
    if rng is not None and camera.centroid_noise > 0:
        px = px + camera.centroid_noise * rng.standard_normal(px.shape)
    return px


def camera_frames(camera: Camera, fps: float, t: np.ndarray, marker1: np.ndarray,
                  marker2: np.ndarray, rng: np.random.Generator | None = None,
                  clock_offset: float = 0.0
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel coordinates of both markers per frame, exposure-averaged.

    Parameters
    ----------
    fps : float
        Frame rate [1/s].
    t, marker1, marker2 : ndarray
        Simulation time [s] and marker positions (n, 2) [m] in the inertial frame.
    clock_offset : float
        Camera clock minus simulation clock [s] (unknown to the evaluation). The
        camera exposes at whole multiples of its frame period on its own clock, so
        the offset also decides where in the motion the frames fall.

    Returns
    -------
    t_frames : ndarray
        Frame times on the camera clock [s] (multiples of ``1 / fps``).
    px1, px2 : ndarray, shape (n_frames, 2)
    """
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise MeasurementError(f"frame rate {fps!r} 1/s must be > 0")
    if not 0 <= camera.exposure < 1.0 / fps:
        raise MeasurementError(f"exposure {camera.exposure:g} s must be shorter than the "
                               f"frame period {1.0 / fps:g} s")
    t = _finite("time", t)
    if t.size < 2:
        raise MeasurementError(f"run has {t.size} sample(s); at least two are needed")
    m1, m2 = _finite("marker1", marker1), _finite("marker2", marker2)
    half = camera.exposure / 2
    # frames locked to the simulation's start would sample every run's onset at the
    # same phase: then the pixel rounding there, which sets the synchronisation,
    # gives one seed-independent error per path (ellipse-2: -3.5 ms, or -6.3 ms for a
    # 0.03 mm different E, at 70 frames/s)
    k = np.arange(math.ceil((t[0] + half + clock_offset) * fps - 1e-9),
                  math.floor((t[-1] - half + clock_offset) * fps + 1e-9) + 1)
    ts = np.clip(k / fps - clock_offset, t[0] + half, t[-1] - half)
    sub = ts[:, None] + np.linspace(-half, half, 8)[None, :]  # exposure sub-samples
    out = []
    for m in (m1, m2):
        avg = np.stack([np.interp(sub, t, m[:, k]).mean(axis=1) for k in range(2)], -1)
        out.append(_pixels(camera, avg, rng))
    return k / fps, out[0], out[1]


@dataclass(frozen=True)
class CameraCalibration:
    """Rotation [rad] and scale [m/pixel] of the camera, from a reference measurement."""

    rotation: float
    scale: float

    def to_plane(self, px: np.ndarray) -> np.ndarray:
        """Pixel coordinates to plane coordinates up to a translation [m]."""
        return self.scale * px @ _rot(self.rotation).T


def calibrate_camera(camera: Camera, points: tuple[np.ndarray, np.ndarray],
                     rng: np.random.Generator | None = None, frames: int = 50
                     ) -> CameraCalibration:
    """Reference measurement of section 2.2: E held at rest at two known points (the
    start and end of a reference move), each averaged over ``frames`` frames; rotation
    and scale fit the measured to the theoretical displacement."""
    a, b = (np.asarray(p, dtype=float) for p in points)
    pa = _pixels(camera, np.repeat(a[None], frames, 0), rng).mean(axis=0)
    pb = _pixels(camera, np.repeat(b[None], frames, 0), rng).mean(axis=0)
    d_px, d_m = pb - pa, b - a
    if np.linalg.norm(d_m) < 0.05:
        raise MeasurementError("calibration points must be at least 50 mm apart")
    return CameraCalibration(math.atan2(d_m[1], d_m[0]) - math.atan2(d_px[1], d_px[0]),
                             float(np.linalg.norm(d_m) / np.linalg.norm(d_px)))


def camera_measurement(camera: Camera, fps: float, t: np.ndarray, marker1: np.ndarray,
                       marker2: np.ndarray, calibration: CameraCalibration,
                       E_start: np.ndarray, t_ref: np.ndarray, E_ref: np.ndarray,
                       t_motion: float, rng: np.random.Generator | None = None,
                       clock_offset: float = 0.0, sync: str = "onset"
                       ) -> CameraMeasurement:
    """Emulate the video tracking and its evaluation (section 2.2).

    E is the mid-point of the two markers, converted with the calibration, translated
    so that the initial rest (frames before ``t_motion`` on the simulation clock) sits
    on the theoretical start ``E_start``, and interpolated with a cubic spline.

    Parameters
    ----------
    sync : {"onset", "fit"}
        How the clock offset is found. ``"onset"``, the paper's rule: where E has moved
        2 mm from its start, in the measurement and in the reference (``t_ref``,
        ``E_ref``). Its error comes from the whole-pixel centroids where E starts
        slowly (ellipse-2: 1-7 ms early, a few millimetres at top speed).
        ``"fit"``: from there, the offset that best fits the measured to the
        reference displacement from the start (least squares, with a constant
        translation) over the frames from 1 mm to :data:`FIT_DISTANCE` (20 mm): the
        same assumption, that measurement and simulation agree at the smooth start,
        over more and faster frames (six seeds: ellipse-2 within 0.51 ms, line-0.5
        within 0.17 ms, line-2 within 0.29 ms).

    Raises
    ------
    MeasurementError
        Fewer than four frames, no rest before the motion, or (``"fit"``) a start the
        fit cannot resolve: E never 20 mm from its start, fewer than
        :data:`MIN_FIT_FRAMES` frames between 1 and 20 mm, a nearly constant speed
        there (:data:`MAX_FIT_INFLATION`), or the best offset at the edge of the
        search window.
    """
    if sync not in CAMERA_SYNCS:
        raise MeasurementError(f"sync = {sync!r}; allowed: "
                               + ", ".join(map(repr, CAMERA_SYNCS)))
    tf, p1, p2 = camera_frames(camera, fps, t, marker1, marker2, rng, clock_offset)
    if tf.size < 4:
        raise MeasurementError(f"only {tf.size} camera frames in the run")
    E_px = calibration.to_plane(0.5 * (p1 + p2))
    t_ref, E_ref = np.asarray(t_ref, dtype=float), np.asarray(E_ref, dtype=float)
    offset = motion_onset(tf, E_px) - motion_onset(t_ref, E_ref)
    rest = tf - offset < t_motion
    if not rest.any():
        raise MeasurementError("the run needs a rest phase before the motion")
    if sync == "fit":
        ref_rest = t_ref < t_motion
        start = E_ref[ref_rest].mean(axis=0) if ref_rest.any() else E_ref[0]
        offset = _fitted_offset(tf, E_px - E_px[rest].mean(axis=0), t_ref,
                                E_ref - start, offset, 1.0 / fps)
        rest = tf - offset < t_motion
    from scipy.interpolate import CubicSpline  # here: scipy.interpolate takes 0.4 s

    E_meas = E_px - E_px[rest].mean(axis=0) + np.asarray(E_start)
    return CameraMeasurement(tf, E_meas, offset, CubicSpline(tf, E_meas))


def _fitted_offset(tf: np.ndarray, D: np.ndarray, t_ref: np.ndarray, D_ref: np.ndarray,
                   guess: float, period: float) -> float:
    """Clock offset [s] that fits the measured displacements ``D`` from the start to
    the reference's ``D_ref`` over the start of the motion, together with a constant
    translation: the start rest's own pixel rounding (up to half a pixel per axis),
    which would otherwise bias the clock (ellipse-2: 1.1-1.5 ms early instead of
    within 0.5 ms). The translation only serves the fit; the measurement keeps the
    paper's, from the rest. The offset is searched within the time the reference
    takes to move the onset distance (at least two frame periods) of the onset
    rule's ``guess``: the rule's error is the pixel rounding over E's speed there, not
    a fraction of a frame."""
    d = np.linalg.norm(D, axis=1)
    k0 = int(np.argmax(d >= 0.5 * ONSET_DISTANCE))
    k1 = int(np.argmax(d >= FIT_DISTANCE))
    if d[k1] < FIT_DISTANCE:
        raise MeasurementError(f"E never moves {FIT_DISTANCE * 1e3:g} mm from its start; "
                               "use sync='onset'")
    frames, Df = tf[k0:k1 + 1], D[k0:k1 + 1]
    if frames.size < MIN_FIT_FRAMES:
        raise MeasurementError(
            f"only {frames.size} camera frames between {0.5 * ONSET_DISTANCE * 1e3:g} and "
            f"{FIT_DISTANCE * 1e3:g} mm from the start; the fitted clock needs "
            f"{MIN_FIT_FRAMES} (more frames per second or a slower start), or use "
            "sync='onset'")
    # with the translation free, only the change of E's velocity over the frames
    # fixes the clock: the offset's spread grows by sqrt(sum |v|^2 / sum |v - mean|^2)
    V = np.column_stack([np.gradient(np.interp(frames - guess, t_ref, D_ref[:, j]), frames)
                         for j in range(2)])
    spread = np.sum((V - V.mean(axis=0)) ** 2)
    if not spread > (np.sum(V ** 2) / MAX_FIT_INFLATION ** 2):
        raise MeasurementError(
            "E's velocity hardly changes over the start of the motion, where a clock "
            "shift and a translation look alike; use sync='onset'")

    def misfit(offset: float) -> float:
        ts = frames - offset
        r = [Df[:, j] - np.interp(ts, t_ref, D_ref[:, j]) for j in range(2)]
        return float(sum(np.sum((rj - rj.mean()) ** 2) for rj in r))

    window = max(2.0 * period, motion_onset(t_ref, D_ref)
                 - motion_onset(t_ref, D_ref, 1e-2 * ONSET_DISTANCE))
    step = min(0.25 * period, window / 8.0)
    grid = guess + np.arange(-window, window + 0.5 * step, step)
    i = int(np.argmin([misfit(o) for o in grid]))
    if i in (0, grid.size - 1):
        raise MeasurementError(
            f"the fitted clock lies more than {window * 1e3:.3g} ms from the onset rule's; "
            "use sync='onset'")
    from scipy.optimize import minimize_scalar

    # a grid first: the misfit need not be unimodal over the whole window
    return float(minimize_scalar(misfit, bounds=(grid[i] - step, grid[i] + step),
                                 method="bounded", options={"xatol": 1e-7}).x)
