"""Extended Kalman filter of the end effector on the reduced flexible model.

State x = [y, y', b, b', m, d] (:class:`~lambda_exu.estimation.model.StateLayout`): the
independent coordinates y = [s1, s2, q_e] of the same planar model as the inversion and
their rates, the gauge offset b and its rate b' (the bridge drifts linearly after
zeroing; a random walk of b alone lags behind it and leaves the drift in the elastic
coordinates, 0.05 mm of E after 3 s), the unknown load mass m at the load mounting
point, and two mover force disturbances d (what the identified friction model misses).
The mass is learnt from the link's response only (its column in the movers' equations
is dropped: through them it would be fitted to friction), and only once the motion has
begun (before, a Schmidt update keeps its prior: at rest it has no effect but soaked
up the drives' stiction and the gauge drift, -0.2 kg before the motion). Measurements,
as on the rig: the quantised mover encoders and the strain-gauge bridge's curvature
(noise, drift, ADC), optionally an accelerometer at E (two more bias states); inputs:
the mover forces the drives command (current commands through the known current
loop) less the identified friction at the velocities the drives compensated.

Prediction. The elastic coordinates reach 370 Hz, beyond what an explicit step of the
1 ms controller sample resolves, so the prediction is a trapezoidal (Crank-Nicolson)
step of the model linearised at the current estimate:

    (I - A h/2)(x+ - x) = h [F(x0, u0) + A (x - x0) + B (u - u0)],

A-stable, second order, and for the first mode (omega h = 0.03) in error by
(omega h)^3 / 12 = 2e-6 rad of phase per step; the 300-370 Hz coordinates keep their
amplitude with a phase error (they hardly show in E). A matrix exponential gives the
exact step of the linearised model but cost 14 ms per evaluation (the stiff coordinates need many
squarings), ten times the rest of a refresh. The linearisation (A, B by forward
differences of the nonlinear model over a batch of perturbed states, angles by Newton
on the loop constraint) costs about as much as several controller samples of the whole
closed loop, so it is refreshed every ``relinearise`` samples at the current estimate
while the movers move (more than ``REFRESH_MOTION`` or ``REFRESH_RATE`` since the last
refresh) or E moves (``REFRESH_MOTION``), at least every ``relinearise_max``
samples otherwise (with an accelerometer also at once when the load mass estimate
has moved by ``MASS_REFRESH``: the reading learns it within tens of ms; with
``EstimatorSettings.refresh_nis``, by default without an accelerometer, also when a
sample's NIS says it is stale), and the
prediction between refreshes uses the first-order expansion around it (an EKF with the
Jacobians held over a few milliseconds; the error of the expansion is second order in
the state's change over that time). E is evaluated from the nonlinear
kinematics at every sample (angles from their linear prediction and one chord-Newton
step on the loop constraint).

Update: the measurement is linear in x (s, and kappa = gauge . q_e + b), so the
Kalman update is exact; the gain comes from a linear solve with the innovation
covariance. Prediction, update, E, the linearisation's model evaluations and its
trapezoidal step run in kernels that numba compiles with the ``fast`` extra
(:mod:`lambda_exu._jit`), and so does the assembly of a refresh's expansion: a refresh
then costs 0.17 ms instead of 1.05 (one core, best of five). A channel whose
normalised innovation stays beyond ``divergence_bound`` for ``divergence_time`` marks
the filter as diverged (the closed loop stops).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg.lapack import dposv

from .._checks import is_int, named_fields, plain_fields
from ..exceptions import ParameterError
from .._jit import COMPILED, kernel
from ..inversion.feedforward import Feedforward
from ..models.friction import stribeck
from ..models.parameters import Accelerometer, ManipulatorParameters, check_range
from .model import NEWTON_STEPS, ConstrainedDynamics, StateLayout

__all__ = ["EstimatorSettings", "EndEffectorEstimator", "EstimateLog", "CHANNELS",
           "chord_end_effector", "end_effector_outputs"]

#: the motion has begun once a feedforward acceleration passes this share of its peak
LEARN_FRACTION = 0.01
#: mover travel [m] and velocity change [m/s] (sums over both movers) since the last
#: refresh beyond which the linearisation is refreshed after ``relinearise`` samples:
#: the pose terms change over millimetres, the convective ones with the velocities
REFRESH_MOTION = 2e-4
REFRESH_RATE = 1e-2
#: with an accelerometer, a change of the load mass estimate [kg] since the last
#: refresh that refreshes the linearisation at once: the reading learns the mass
#: within some 50 ms of the motion's start, up to 0.05 kg between two refreshes, and
#: the prediction's expansion about the old mass (bilinear in m and the
#: accelerations) bent the elastic coordinates by 20 um of E that the filter did not
#: believe (line-0.5 with 0.4 kg at the accelerometer's disturbance walk, seed 0:
#: mean NEES over the motion 3.8 and 21 um rms without it, 1.5 and 13 um with it; the
#: price in seeds 1 and 2, which did without: 1.0 and 1.4 against 1.6 and 1.2, 10 and
#: 9 um against 8 and 6). Without an accelerometer the mass moves slowly; there the
#: trigger refreshed 40 % more often for the same estimates, so it is off
MASS_REFRESH = 0.01
#: ``EstimatorSettings.refresh_nis`` by default without an accelerometer [-]. Line-0.5,
#: seed 0, mean NEES over the motion with 0.8 / 1.0 kg: 1 2.5 / 12 for 13 % more
#: refreshes with 0.4 kg (145 against 128), 2 5.0 / 21, 3 3.6 / 43, 5 11 / 29
REFRESH_NIS = 2.0
#: time between refreshes while the movers or E move, and at most at rest [s], the
#: defaults of ``EstimatorSettings.relinearise`` / ``relinearise_max`` in samples of
#: the estimator's own sample time: 10 and 50 samples of the drives' 1 ms. Counted
#: in samples at 2 ms, 10 let the linearisation go 20 ms stale and the 0.4 kg
#: estimate read a mean NEES of 6.7 over the motion (1.9 at 10 ms; line-0.5, seed 0)
RELINEARISE_TIME = 0.01
RELINEARISE_MAX_TIME = 0.05
#: loop residual [m] beyond which the linearisation's one Newton step from the
#: predicted angles is followed by a full solve: a hundredth of the encoder
#: resolution, the Jacobians at a point that far off the loop are off by 1e-8
#: relative (ten samples at 0.3 m/s leave about 1e-9 after the step; 1e-9 sent a
#: quarter of the refreshes to the full solve)
LOOP_TOLERANCE = 1e-8
#: measurement channels, in the order of the innovation vector
CHANNELS = ("encoder 1", "encoder 2", "gauge curvature", "accelerometer x",
            "accelerometer y")
_NO_READING = np.zeros(0)  # the accelerometer reading of an estimator without one
#: columns of the estimator's sample log: t, E, E', cov E (row by row), NIS, then x
_LOG_OUT, _LOG_NIS, _LOG_X = slice(1, 9), 9, 10
#: initial rows of the log (doubled when full): a 4 s run at 1 ms
LOG_ROWS = 4096


def log_with_row(log: np.ndarray, k: int) -> np.ndarray:
    """``log``, or a copy twice as long when it has no row ``k`` (a sample log that
    grows as the run goes)."""
    return log if k < len(log) else np.concatenate([log, np.empty_like(log)])


@named_fields
@dataclass(frozen=True)
class EstimatorSettings:
    """Noise model and options of :class:`EndEffectorEstimator` (SI units).

    Attributes
    ----------
    relinearise : int, optional
        Samples between refreshes of the linearisation while the movers move.
        Default (None): ``RELINEARISE_TIME`` (10 ms) of the sample time, 10 samples
        at the drives' 1 ms (:meth:`refresh_samples`). 10 estimates as well as 5 at
        half the refreshes: E within 0.002 mm rms and the mean NEES within 1.2-1.9
        at both, on line-0.5 with 0-0.6 kg, a twice as damped and a 5 % stiffer
        link, line-2 and ellipse-2 with and without 0.4 kg (EE feedback, seed 0).
    relinearise_max : int, optional
        Default (None): ``RELINEARISE_MAX_TIME`` (50 ms) of the sample time, 50
        samples at 1 ms. Samples between refreshes at most while neither the movers
        nor E move (by
        ``REFRESH_MOTION``, ``REFRESH_RATE``). A vibration after the motion moves E
        and refreshes every ``relinearise`` samples (without E in the trigger the
        stale Jacobians of a vibrating 0.4 kg load raised the mean NEES to 51 at 50
        samples); with it, line-0.5's mean NEES is 1.2-1.5 with and without the
        load, observing and with EE feedback, at 50 as at 5.
    refresh_nis : float, optional
        NIS per encoder and gauge channel beyond which the linearisation is
        refreshed at once as well (at most every other sample: a refresh shows in
        the next sample's innovations); inf: off. Default (None): 2 (a NIS of 6,
        whose consistent mean is about 0.6), off with an accelerometer. A stale
        linearisation raises the innovations before the estimate is far off: at 2
        the estimate of an observed freely swinging load stays bounded (line-0.5,
        seed 0, mean NEES at 2-2.5 and 3.25-4 s: 0.4 kg 4.8 and 1.4 against 48 and
        8.3 without it; 0.6 kg no longer diverges), and with the loop the mean NEES
        over the motion with 0.8 kg is 5 instead of 168 and 1.0 kg no longer
        diverges, for 0-4 more refreshes a run at 0-0.6 kg. The accelerometer's
        innovations follow the rails' stick-slip force steps after a motion, which
        a refresh does not mend, so the trigger leaves them out; on with one, it
        mends heavy loads as well (0.8 kg: NEES 5.4 against 11.8; 1.0 kg no longer
        diverges; an observed 0.6 kg reads 16-33 over 1.5-4 s against 50-450, seed
        0) but leaves some nominal runs' estimates
        18-29 um off after the motion instead of 3-15 um (0.4 and 0.6 kg, line-2;
        docs/ee-feedback.md, "Measured behaviour").
    load_force_noise : float
        White force at the load point covering model errors of the link (the load's
        inertia before m is learnt, stiffness, damping) [N/sqrt(Hz)]. At 0.02 the
        mean NEES of E over line-0.5's motion is 1.1-1.5 with and without the 0.4 kg
        load, observing and with EE feedback, and with EE feedback 1.3-1.6 over the
        0.5 s after it as well (2 if consistent; seeds 0-2; 0.05: 0.94-1.2,
        conservative, measured before 0.8.0). An observed load that swings freely
        after the motion is overconfident there (docs/ee-feedback.md).
    mover_force_noise : float
        White force on the movers [N/sqrt(Hz)].
    modal_noise : float
        White acceleration on every elastic coordinate (unmodelled higher dynamics)
        [1/(s^2 sqrt(Hz))] (without an accelerometer).
    accelerometer_modal_noise : float, optional
        The same with an accelerometer [1/(s^2 sqrt(Hz))]; default (None):
        ``modal_noise``. The reading sees the plant's own vibration, which the
        elastic coordinates must be free to follow when the link is not the model's:
        at the default EE feedback with an accelerometer diverges after the motion
        on a 5 % and a 10 % softer link (line-0.5, no load, seeds 0-2; stable at
        4 %), where 3e-3 is stable and consistent (mean NEES over the motion 0.6-1.4)
        and reads a 5 % stiffer link's estimate 5.8-6.1 instead of 13-27. The
        price of 3e-3 on the nominal link: the unloaded estimate 15 um rms off over
        the motion instead of 8 (observed; 24 without the accelerometer), and after
        a loaded motion two seeds of six drift 68-71 um off (NEES 6.5) instead of
        11-15 (docs/ee-feedback.md).
    disturbance_walk : float
        Random walk of the mover disturbances d [N/sqrt(s)] (without an
        accelerometer).
    accelerometer_disturbance_walk : float
        The same with an accelerometer, instead of ``disturbance_walk`` [N/sqrt(s)].
        The reading sees at once the force steps of the rails' stick-slip under the
        loop's corrections after a motion, which a walk of 5 cannot follow: the
        estimate then drifted 0.06-0.28 mm off on average 0.5-1.5 s after a loaded
        line-0.5 (mean NEES 30-880, 0.2-0.6 kg, seeds 0-2, EE feedback); at 20 it
        stays 6-26 um off (NEES 0.5-1.9) and the loaded mean NEES over the motion
        is 0.9-2.5 against 0.9-15 (50 and 100 read alike at 0 and 0.4 kg; without
        an accelerometer a faster walk does not help).
    mass_walk : float
        Random walk of the load mass [kg/sqrt(s)].
    bias_walk : float
        Random walk of the gauge offset's rate [1/(m s sqrt(s))] (a third of the
        nominal drift rate per sqrt(s); the rate's prior is the nominal drift rate).
    mass_prior : float
        Prior standard deviation of the load mass (mean 0) [kg].
    initial_E_std : float
        Prior standard deviation of E from the elastic coordinates [m].
    encoder_std : float, optional
        Encoder measurement noise [m]; default the resolution / sqrt(12) doubled
        (quantisation error is not white at rest).
    divergence_bound : float
        Normalised innovation beyond which a sample counts as outlying [-].
    divergence_time : float
        Outlying samples in a row for this long stop the run [s].
    load_position : float, optional
        Mounting point of the unknown load [m from P1]; default the rig's.
    """

    relinearise: int | None = None
    relinearise_max: int | None = None
    refresh_nis: float | None = None
    load_force_noise: float = 0.02
    mover_force_noise: float = 0.3
    modal_noise: float = 1e-4
    accelerometer_modal_noise: float | None = None
    disturbance_walk: float = 5.0
    accelerometer_disturbance_walk: float = 20.0
    mass_walk: float = 0.02
    bias_walk: float = 3e-5
    mass_prior: float = 0.5
    initial_E_std: float = 1e-4
    encoder_std: float | None = None
    divergence_bound: float = 6.0
    divergence_time: float = 0.025
    load_position: float | None = None

    def __post_init__(self) -> None:
        plain_fields(self)
        r, r_max = self.relinearise, self.relinearise_max
        if r is not None and not (is_int(r) and 1 <= r <= 50):
            raise ParameterError(f"EstimatorSettings.relinearise = {r!r}; allowed: an "
                                 "integer 1..50 samples, or None (10 ms)")
        if r_max is not None and not (is_int(r_max) and (r or 1) <= r_max <= 1000):
            raise ParameterError(f"EstimatorSettings.relinearise_max = {r_max!r}; "
                                 f"allowed: an integer {r or 1}..1000 samples (>= "
                                 "relinearise), or None (50 ms)")
        o = "EstimatorSettings"
        for name in ("load_force_noise", "mover_force_noise", "modal_noise",
                     "disturbance_walk", "accelerometer_disturbance_walk", "mass_walk"):
            check_range(o, name, getattr(self, name), low_open=False)
        for name in ("mass_prior", "initial_E_std", "divergence_bound", "divergence_time",
                     "bias_walk"):
            check_range(o, name, getattr(self, name))
        if self.refresh_nis is not None:
            check_range(o, "refresh_nis", self.refresh_nis, high_open=False)
        if self.encoder_std is not None:
            check_range(o, "encoder_std", self.encoder_std)
        if self.accelerometer_modal_noise is not None:
            check_range(o, "accelerometer_modal_noise", self.accelerometer_modal_noise,
                        low_open=False)

    def refresh_samples(self, h: float) -> tuple[int, int]:
        """``relinearise`` and ``relinearise_max`` in effect, their defaults resolved
        (10 and 50 ms in whole samples, at least one).

        Parameters
        ----------
        h : float
            The estimator's sample time [s].

        Raises
        ------
        ParameterError
            A given ``relinearise`` beyond the resolved ``relinearise_max`` (or the
            other way round).
        """
        r = self.relinearise if self.relinearise is not None else \
            max(1, round(RELINEARISE_TIME / h))
        r_max = self.relinearise_max if self.relinearise_max is not None else \
            max(1, round(RELINEARISE_MAX_TIME / h))
        if r > r_max:
            raise ParameterError(f"EstimatorSettings.relinearise = {r} samples exceeds "
                                 f"relinearise_max = {r_max} samples at the sample time "
                                 f"{h:g} s; allowed: relinearise <= relinearise_max")
        return r, r_max

    def refresh_bound(self, accelerometer: bool) -> float:
        """``refresh_nis`` in effect, its default resolved [-].

        Parameters
        ----------
        accelerometer : bool
            Whether the estimator reads an accelerometer (the default is off then).
        """
        if self.refresh_nis is not None:
            return self.refresh_nis
        return math.inf if accelerometer else REFRESH_NIS


@dataclass
class EstimateLog:
    """Estimator outputs at the controller samples.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Sample times [s].
    E, E_t : ndarray, shape (n, 2)
        Estimated E [m] and E' [m/s].
    P_E : ndarray, shape (n, 2, 2)
        Covariance of E [m^2].
    q_e : ndarray, shape (n, n_modes)
        Estimated elastic coordinates.
    mass, bias : ndarray, shape (n,)
        Estimated load mass [kg] and gauge offset [1/m].
    nis : ndarray, shape (n,)
        Normalised innovation squared: chi-square with 3 degrees of freedom (5 with
        the accelerometer) if the noise model were exact. The encoders' noise is
        taken twice the quantisation's (``EstimatorSettings.encoder_std``: not white
        at rest), so a consistent run's mean is lower, about 0.6 (1.5 with the
        accelerometer); the NEES of E is the consistency measure.
    meta : dict
        ``settings`` (the ``EstimatorSettings`` fields), ``channels`` (3, or 5 with
        the accelerometer), and ``refresh_nis``, ``relinearise`` and ``relinearise_max``
        in effect, their defaults resolved.
    """

    t: np.ndarray
    E: np.ndarray
    E_t: np.ndarray
    P_E: np.ndarray
    q_e: np.ndarray
    mass: np.ndarray
    bias: np.ndarray
    nis: np.ndarray
    meta: dict = field(default_factory=dict)

    def nees(self, t: np.ndarray, E_true: np.ndarray) -> np.ndarray:
        """Normalised estimation error squared of E at the log's samples: chi-square
        with 2 degrees of freedom when the covariance is consistent.

        Parameters
        ----------
        t : ndarray, shape (n,)
            Times of the true E [s]; they must span the log's samples (the true E
            is interpolated onto them), e.g. ``run.t``.
        E_true : ndarray, shape (n, 2)
            True E [m], e.g. ``run.result.E``.

        Returns
        -------
        ndarray, shape (m,)
            NEES at the log's m samples; NaN where the covariance is not positive
            definite (a filter that diverged), which has no NEES.
        """
        err = self.E - self._true_at_samples(t, E_true)
        P = self.P_E
        a, b, d = P[:, 0, 0], P[:, 0, 1], P[:, 1, 1]
        det = a * d - b * P[:, 1, 0]
        ok = (a > 0.0) & (det > 0.0) & np.isfinite(det)
        out = np.full(len(err), np.nan)
        out[ok] = np.einsum("ni,ni->n", err[ok], np.linalg.solve(
            P[ok], err[ok, :, None])[..., 0])
        return out

    def error(self, t: np.ndarray, E_true: np.ndarray) -> np.ndarray:
        """|E_est - E_true| at the log's samples [m].

        Parameters
        ----------
        t : ndarray, shape (n,)
            Times of the true E [s], spanning the log's samples (:meth:`nees`).
        E_true : ndarray, shape (n, 2)
            True E [m].
        """
        return np.linalg.norm(self.E - self._true_at_samples(t, E_true), axis=1)

    def _true_at_samples(self, t: np.ndarray, E_true: np.ndarray) -> np.ndarray:
        t, E_true = np.asarray(t, dtype=float), np.asarray(E_true, dtype=float)
        if t.ndim != 1 or E_true.shape != (t.size, 2):
            raise ParameterError(f"true E of shape {E_true.shape} at times of shape "
                                 f"{t.shape}; allowed: E (n, 2) [m] at n times [s]")
        if not (np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0.0)):
            raise ParameterError("times of the true E are not finite and non-decreasing "
                                 "(np.interp would read them out of order); allowed: "
                                 "increasing times, e.g. run.t")
        if not self.t.size:
            return np.zeros((0, 2))
        # 1e-9 s: the log's times are sums of the step and end a few ulps off the grid
        if not (t.size and t[0] <= self.t[0] + 1e-9 and t[-1] >= self.t[-1] - 1e-9):
            span = f"{t[0]:.6g}..{t[-1]:.6g} s" if t.size else "no time"
            raise ParameterError(f"true E over {span} does not span the estimate's "
                                 f"samples {self.t[0]:.6g}..{self.t[-1]:.6g} s (it would "
                                 "be extrapolated); allowed: times that span them, e.g. "
                                 "run.t with run.result.E")
        return np.column_stack([np.interp(self.t, t, E_true[:, k]) for k in range(2)])


class EndEffectorEstimator:
    """EKF of E from encoders and the strain-gauge bridge (module docstring).

    Parameters
    ----------
    params : ManipulatorParameters
        Design model (nominal parameters: the plant's differences are what the filter
        must cope with).
    ff : Feedforward
        Elastic (or rigid) feedforward: the initial rest state and the desired
        velocity for the friction model.
    h : float
        Sample time [s].
    settings : EstimatorSettings
    initial_offset : ndarray, optional
        Added to the initial elastic coordinates (tests of convergence).
    accelerometer : Accelerometer, optional
        Data sheet of an accelerometer at E whose readings :meth:`update` takes.
    quantise : bool
        Round the mover positions given to :meth:`update` to the encoder resolution
        (``params.drive.encoder_resolution``); False takes them as they are: readings
        of the rig's encoders (whatever their resolution, which the filter's noise
        model still takes as ``params``') or ideal positions.

    Attributes
    ----------
    x : ndarray, shape (nx,)
        State estimate (:class:`StateLayout`: y, y', gauge offset and drift, load
        mass, mover force disturbances, with an accelerometer its bias).
    P : ndarray, shape (nx, nx)
        Its covariance.
    u_prev : ndarray, shape (2,)
        Mover forces over the step that ended at the last sample [N], less the
        identified friction where the drives compensated it.
    failure : str or None
        Why the filter stopped (diverged), with the time and the signal.
    refresh_nis : float
        ``EstimatorSettings.refresh_nis`` in effect (its default resolved) [-].
    relinearise, relinearise_max : int
        ``EstimatorSettings.relinearise`` and ``relinearise_max`` in effect at the
        sample time (:meth:`EstimatorSettings.refresh_samples`) [samples].

    The arrays are written in place by every sample (the compiled sample updates
    them without allocating): copy one to keep a sample's value. :meth:`result`
    returns the history.
    """

    def __init__(self, params: ManipulatorParameters, ff: Feedforward, h: float,
                 settings: EstimatorSettings = EstimatorSettings(),
                 initial_offset: np.ndarray | None = None,
                 accelerometer: Accelerometer | None = None,
                 quantise: bool = True) -> None:
        if not (math.isfinite(h) and h > 0):
            raise ParameterError(f"sample time h = {h!r} s must be finite and > 0")
        self.settings = st = settings
        self.dyn = dyn = ConstrainedDynamics(params, st.load_position)
        self.accelerometer = accelerometer
        lay = self.layout = StateLayout(dyn.layout.n, accelerometer is not None)
        self.h = h
        n, ny, nx = lay.n, lay.ny, lay.nx
        self.n = n
        x = np.zeros(nx)
        x[0:2] = ff.s[0]
        x[2:ny] = 0.0 if ff.q_e is None else ff.q_e[0]
        if initial_offset is not None:
            x[2:ny] += np.asarray(initial_offset, dtype=float)
        self.x = x
        self.alpha = np.array(ff.alpha[0], dtype=float)
        # measurement: s1, s2 and kappa = gauge . q + b
        H = np.zeros((3, nx))
        H[0, 0] = H[1, 1] = 1.0
        H[2, 2:ny] = dyn.pm.gauge
        H[2, lay.bias] = 1.0
        self.H = H
        g = params.gauge
        volts_per_kappa = g.amplifier_gain * g.gauge_factor * g.distance * g.excitation
        enc = params.drive.encoder_resolution
        enc_std = 2 * enc / math.sqrt(12) if st.encoder_std is None else st.encoder_std
        kappa_var = (g.noise_rms**2 + g.adc_resolution**2 / 12) / volts_per_kappa**2
        R = [enc_std**2, enc_std**2, kappa_var]
        if accelerometer is not None:
            # the sensor's white noise over the Nyquist band and its ADC per axis; its
            # low-pass (a 0.3 ms lag at 500 Hz) is left out of the model: it moves a
            # reading by 4 % of one sample's change, 2e-3 m/s^2 in the motion against
            # a noise of 2e-2
            acc_var = accelerometer.noise_std(h)**2 + accelerometer.adc_resolution**2 / 12
            R += [acc_var, acc_var]
        self.R = np.diag(R)
        self.channels = CHANNELS[:len(R)]
        self._enc = enc
        drift = abs(g.drift_rate) / volts_per_kappa
        bias_walk = st.bias_walk
        # prior: s known from the encoders at rest; E from q within initial_E_std
        JE = dyn.end_effector_jacobian(dyn.full_coordinates(x[None, :ny],
                                                            self.alpha[None]))[0]
        P = np.zeros((nx, nx))
        P[0, 0] = P[1, 1] = (10 * enc) ** 2
        col = np.linalg.norm(JE[:, 2:], axis=0)
        P[2:ny, 2:ny] = np.diag((st.initial_E_std / np.maximum(col, 1e-12)) ** 2)
        P[ny:2 * ny, ny:2 * ny] = np.eye(ny) * 1e-12
        # zeroing averages 200 samples; the drift rate is the bridge's nominal one
        P[lay.bias, lay.bias] = kappa_var / 100
        P[lay.bias_rate, lay.bias_rate] = drift**2 + 1e-12
        P[lay.mass, lay.mass] = st.mass_prior**2
        P[lay.dist, lay.dist] = np.eye(2) * 1.0
        if accelerometer is not None:
            P[lay.acc_bias, lay.acc_bias] = np.eye(2) * accelerometer.bias_std**2
        self.P = P
        self.q_walk = np.zeros(nx)
        self.q_walk[lay.bias_rate] = bias_walk**2
        self.q_walk[lay.mass] = st.mass_walk**2
        self.q_walk[lay.dist] = (st.disturbance_walk if accelerometer is None
                                 else st.accelerometer_disturbance_walk)**2
        if accelerometer is not None:
            self.q_walk[lay.acc_bias] = accelerometer.bias_walk**2
        # the filter's input is the commanded force less the identified friction: at
        # the velocities the drives compensated (the kernel evaluates it), else at the
        # desired velocity, per feedforward sample (numpy's exp and tanh, which differ
        # from the scalar ones in the last bit)
        f = params.friction
        friction = [f.coulomb, f.static - f.coulomb, f.stribeck_velocity, f.regularisation,
                    f.viscous, f.identified_fraction]
        self._u_friction = stribeck(f, ff.v, f.identified_fraction).tolist()
        self.ff_t0, self.ff_dt, self.n_ff = float(ff.t[0]), float(ff.t[1] - ff.t[0]), \
            ff.t.size
        # the load mass is learnt once the motion has begun: at rest it has no effect
        # but soaks up the drives' friction and the gauge drift
        moving = (np.abs(ff.a) > LEARN_FRACTION * np.abs(ff.a).max()).any(axis=1)
        self.t_learn = float(ff.t[np.argmax(moving)]) if moving.any() else math.inf
        self.k = 0
        self.u_prev = np.zeros(2)  # the input over the step that ended (in place)
        # the accelerometer's affine part (set by the linearisation with one)
        self.acc_c, self.acc_D = np.zeros(2), np.zeros((2, 2))
        # the sample kernel's constants in one array (fewer arguments to pass: each
        # costs the compiled call about 0.1 us); read-only properties below
        hold = max(1, int(math.ceil(st.divergence_time / h - 1e-9)))
        self.refresh_nis = st.refresh_bound(accelerometer is not None)
        self.relinearise, self.relinearise_max = st.refresh_samples(h)
        self._const = np.r_[enc if quantise else 0.0, lay.mass, st.divergence_bound, hold,
                            self.relinearise, self.relinearise_max, friction,
                            dyn.geometry,
                            MASS_REFRESH if accelerometer is not None else math.inf,
                            self.refresh_nis * 3]
        self.failure: str | None = None
        # the kernel writes the estimate, E, E', cov E, the innovations and the
        # outlier counts in place and logs each sample into a buffer: returning
        # arrays from a compiled call costs about 1 us each
        self._r = np.zeros(len(R))
        self.outlying = np.zeros(len(R), dtype=np.int64)
        self._out = np.zeros(8)
        self._out[0:2] = dyn.end_effector(dyn.full_coordinates(x[None, :ny],
                                                               self.alpha[None]))[0]
        self.nis = 0.0
        self._log = np.empty((LOG_ROWS, _LOG_X + nx))
        # the last refresh's mover positions and rates, E and load mass: what the next
        # refresh is decided against
        self._ref = np.zeros(7)
        self._chord = None  # the loop's chord data at the last refresh
        # the linearisation's fixed parts: the perturbed columns (y, y', m), the
        # kinematic and drift rows of A, the random walks and modal noise of Qc
        self._idx = np.r_[0:2 * ny, lay.mass]
        self._slots = np.array([lay.bias, lay.bias_rate, lay.mass, lay.dist.start])
        self._A = np.zeros((nx, nx))
        self._A[0:ny, ny:2 * ny] = np.eye(ny)
        self._A[lay.bias, lay.bias_rate] = 1.0
        self._Qc = np.diag(self.q_walk)
        modal = st.modal_noise if accelerometer is None or \
            st.accelerometer_modal_noise is None else st.accelerometer_modal_noise
        self._Qc[ny + 2:2 * ny, ny + 2:2 * ny] += np.eye(n) * modal**2
        # process noise: white forces through the model's input sensitivities
        self._noise = np.array([st.mover_force_noise**2, st.load_force_noise**2])
        self._linearise(np.zeros(2))

    # read-only: the compiled sample takes them from ``_const`` and ``_out``
    @property
    def enc(self) -> float:
        """Encoder resolution the noise model assumes (the model's) [m]."""
        return self._enc

    @property
    def bound(self) -> float:
        """Normalised innovation beyond which a sample is outlying [-]."""
        return float(self._const[2])

    @property
    def hold(self) -> int:
        """Outlying samples in a row that mark the filter as diverged."""
        return int(self._const[3])

    @property
    def E(self) -> np.ndarray:
        """E of the last sample [m] (a copy)."""
        return self._out[0:2].copy()

    @property
    def E_t(self) -> np.ndarray:
        """E' of the last sample [m/s] (a copy)."""
        return self._out[2:4].copy()

    @property
    def P_E(self) -> np.ndarray:
        """Covariance of E at the last sample [m^2] (a copy)."""
        return self._out[4:8].reshape(2, 2).copy()

    # -- model ------------------------------------------------------------------------
    def _linearise(self, u0: np.ndarray) -> None:
        """Jacobians of the nonlinear model at the current estimate, vectorised over
        the forward-difference perturbations, and the trapezoidal step matrices."""
        lay, dyn, x0 = self.layout, self.dyn, self.x
        ny = lay.ny
        chord = self._chord
        if chord is None:
            G, g, steps = np.zeros((2, ny)), self.alpha, NEWTON_STEPS
        else:
            # the angles' linear prediction from the last refresh is within about
            # |y - y0|^2 / L^2 (5e-6 rad for the 1.5 mm of five samples at 0.3 m/s), so
            # one Newton step leaves 1e-11 (checked below: the base state's residual)
            G, g, steps = chord[0][4:6], chord[1][4:6], 1
        *args, eps = _perturbed_states(x0, self._idx, self._slots, u0, G, g)
        acc = self.accelerometer is not None
        ydd, sens, z, T0, self.JE, *loop, am = dyn.linearisation_terms(*args, steps, acc)
        if loop[1] > LOOP_TOLERANCE and steps < NEWTON_STEPS:  # a jump of the estimate
            args[2] = z[:, 2:4]
            ydd, sens, z, T0, self.JE, *loop, am = dyn.linearisation_terms(
                *args, NEWTON_STEPS, acc)
        self._chord = dyn.chord_data(z[0], T0, tuple(loop))
        self.alpha = z[0, 2:4].copy()
        self._ref[0:2], self._ref[2:4], self._ref[4:6] = x0[0:2], x0[ny:ny + 2], \
            self._out[0:2]
        self._ref[6] = x0[lay.mass]
        self.k_lin = self.k
        A, Baug, f, Qc, self.Phi, self.GB, self.c, self.Qd = _expansion(
            self._A, self._Qc, x0, u0, ydd, sens, eps, self._idx, self._slots, self._noise,
            self.h)
        self._expansion = (A, Baug, f, Qc)
        if acc:
            # the accelerometer's reading, first order about x0, u0 as the prediction:
            # forward differences over the same batch, the inputs through the
            # reading's input sensitivity R^T J_E dy''/du
            Bu = sens[:, 0:2]
            Ha = np.zeros((2, lay.nx))
            Ha[:, self._idx] = ((am[1:] - am[0]) / eps[:, None]).T
            phi = float(dyn.sensor_angle(z[0]))
            c, s = math.cos(phi), math.sin(phi)
            RJ = np.array([[c, s], [-s, c]]) @ self.JE  # E'' per y'' in sensor axes
            D = RJ @ Bu
            Ha[:, lay.dist] = D
            # the mass through the link's response only, as in the prediction (through
            # the movers' accelerations it would be fitted to the rail friction: 0.23
            # kg learnt on an unloaded run)
            Ha[:, lay.mass] = RJ @ A[ny:2 * ny, lay.mass]
            Ha[:, lay.acc_bias] = np.eye(2)
            self.Hm = np.vstack([self.H, Ha])
            self.acc_D = D
            # the bias enters whole, not as a change from x0
            self.acc_c = am[0] - Ha @ x0 + x0[lay.acc_bias] - D @ u0

    def _transition(self, dt: float) -> tuple[np.ndarray, ...]:
        """Trapezoidal step over ``dt`` of the current linearisation: state
        transition, input matrix, affine term and process noise."""
        return _trapezoidal_step(*self._expansion, dt)

    # -- online ------------------------------------------------------------------------
    def update(self, t: float, s: tuple[float, float], kappa: float,
               force: tuple[float, float], accel: tuple[float, float] | None = None,
               friction_velocity: tuple[float, float] | None = None) -> bool:
        """One controller sample.

        Parameters
        ----------
        t : float
            Sample time [s].
        s : (float, float)
            Mover positions [m] (quantised here with the encoder resolution, unless
            built with ``quantise=False``).
        kappa : float
            Measured gauge curvature [1/m] (the calibrated bridge signal).
        force : (float, float)
            Mover forces held over the step that ended now [N] (commanded currents
            through the current loop).
        accel : (float, float), optional
            Accelerometer reading in the axes of the E section [m/s^2]; required
            with an ``accelerometer``, ignored without.
        friction_velocity : (float, float), optional
            Velocities [m/s] at which the drives compensated the friction over the
            step that ended now; default the desired velocity. The identified
            friction there is subtracted from ``force``: a compensation of the
            corrections' rate at rest (13.5 N while the rail sticks) is otherwise
            a force on the model's movers that the accelerometer does not see.

        Returns
        -------
        bool
            False once the filter has diverged (``failure`` says where and why).
        """
        k = self.k
        predict = k > 0
        Phi, GB, c, Qd = self.Phi, self.GB, self.c, self.Qd
        at_velocity = friction_velocity is not None
        if predict:
            if at_velocity:
                w1, w2 = friction_velocity
            else:  # the friction forces themselves
                j = min(max(int(round((t - self.ff_t0) / self.ff_dt)), 0), self.n_ff - 1)
                w1, w2 = self._u_friction[max(j - 1, 0)]
            dt = t - self.t_prev
            if not dt > 0.0:
                raise ParameterError(f"sample time t = {t!r} s is not after the previous "
                                     f"sample's {self.t_prev!r} s; allowed: increasing "
                                     "times")
            if abs(dt - self.h) > 1e-6 * self.h:
                # an interval other than h (a replay of irregular samples): a
                # prediction over h would misplace a mover at 0.3 m/s by 0.15 mm
                # for half a step, 250 encoder standard deviations
                Phi, GB, c, Qd = self._transition(dt)
        else:
            w1 = w2 = 0.0
        if self.accelerometer is None:
            H, acc = self.H, _NO_READING
        else:
            if accel is None:
                raise ParameterError(f"no accelerometer reading at t = {t!r} s; the "
                                     "estimator was built with an accelerometer")
            H, acc = self.Hm, np.array(accel, dtype=float)
        self._log = log_with_row(self._log, k)
        G, g, ci, _ = self._chord
        try:
            # before the motion a Schmidt ("consider") update: the mass keeps its prior
            nis, status, refresh = _filter_sample(
                self.x, self.P, self._r, self.outlying, self._out, self._log, k, t,
                k + 1 - self.k_lin, Phi, GB, c, Qd, H, self.R, self.u_prev, self._const,
                self._ref, float(s[0]), float(s[1]), float(kappa), float(force[0]),
                float(force[1]), float(w1), float(w2), at_velocity, acc, self.acc_c,
                self.acc_D, predict, t < self.t_learn, self.JE, G, g, ci)
        except np.linalg.LinAlgError:
            # a numerical divergence: the loop stops as for the innovations below
            self._diverged(t, "the estimate is not finite" if not np.isfinite(self.x).all()
                           else "innovation covariance not positive definite")
            return False
        self.nis = nis
        if status:
            ch = status - 1
            self._diverged(t, f"{self.channels[ch]} innovation beyond {self.bound:g} "
                              f"standard deviations for {self.hold * self.h * 1e3:.3g} ms "
                              f"(last {self._r[ch]:+.3g} standard deviations)")
        if not math.isfinite(nis):
            # NaN compares false with every bound: caught here before it reaches the
            # corrections or a refresh
            self._diverged(t, f"the estimate is not finite (NIS {nis})")
            return False
        self.k = k + 1
        self.t_prev = t
        if refresh:
            self._linearise(self.u_prev)
            G, g, ci, _ = self._chord  # E on the new linearisation's chord
            self._out[0:2], self._out[2:4], self._out[4:8] = (
                a.ravel() for a in end_effector_outputs(self.x, self.P, self.JE, G, g, ci,
                                                        self.dyn.geometry))
            self._log[k, _LOG_OUT] = self._out
        return self.failure is None

    def _diverged(self, t: float, why: str) -> None:
        """Record a divergence at ``t`` [s]; the first one is the run's failure."""
        if self.failure is None:
            self.failure = f"estimator diverged at t = {t:.4g} s: {why}"

    def replay(self, t: np.ndarray, s: np.ndarray, kappa: np.ndarray,
               force: np.ndarray, accel: np.ndarray | None = None) -> EstimateLog:
        """Run the filter offline over recorded samples (one per controller sample):
        times [s], mover positions (n, 2) [m], measured curvature (n,) [1/m], the
        forces held over the step that ends at each sample (n, 2) [N] and, with an
        accelerometer, its readings (n, 2) [m/s^2]. Stops at a divergence
        (``failure``)."""
        for k in range(len(t)):
            a = None if accel is None else (float(accel[k, 0]), float(accel[k, 1]))
            if not self.update(float(t[k]), (float(s[k, 0]), float(s[k, 1])),
                               float(kappa[k]), (float(force[k, 0]), float(force[k, 1])),
                               a):
                break
        return self.result()

    @property
    def q_e(self) -> np.ndarray:
        return self.x[2:self.layout.ny]

    @property
    def q_e_t(self) -> np.ndarray:
        ny = self.layout.ny
        return self.x[ny + 2:2 * ny]

    def result(self) -> EstimateLog:
        """The logged estimates as arrays."""
        lay, n = self.layout, self.n
        meta = {"settings": self.settings.__dict__.copy(), "channels": len(self.channels),
                "refresh_nis": self.refresh_nis, "relinearise": self.relinearise,
                "relinearise_max": self.relinearise_max}
        if not self.k:
            z = np.zeros(0)
            return EstimateLog(z, z.reshape(0, 2), z.reshape(0, 2), z.reshape(0, 2, 2),
                               z.reshape(0, n), z, z, z, meta)
        log = self._log[:self.k]
        x = log[:, _LOG_X:]
        return EstimateLog(log[:, 0].copy(), log[:, 1:3].copy(), log[:, 3:5].copy(),
                           log[:, 5:9].reshape(-1, 2, 2).copy(), x[:, 2:lay.ny].copy(),
                           x[:, lay.mass].copy(), x[:, lay.bias].copy(),
                           log[:, _LOG_NIS].copy(), meta)


def _spd_solve_lapack(S: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    _, sol, info = dposv(S, rhs)
    if info:
        raise np.linalg.LinAlgError(f"matrix not positive definite (LAPACK info {info})")
    return sol


def _spd_solve_numpy(S: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    np.linalg.cholesky(S)  # raises LinAlgError unless S is positive definite
    return np.linalg.solve(S, rhs)


#: X with S X = rhs for a symmetric positive definite S (LinAlgError otherwise):
#: compiled, numpy's Cholesky check and solve; in Python, LAPACK's dposv directly
#: (numpy's wrappers cost 12 us on a 3 x 3 system, five times the solve)
_spd_solve = kernel(_spd_solve_numpy) if COMPILED else _spd_solve_lapack


@kernel
def _trapezoidal_step(A, Baug, f, Qc, dt):
    """Transition, input matrix, affine term and process noise of the trapezoidal
    step over ``dt`` of x' = A x + Baug u + f with white noise of intensity Qc
    (compiled with the ``fast`` extra)."""
    nx = A.shape[0]
    Gam = np.linalg.solve(np.eye(nx) - 0.5 * dt * A, dt * np.eye(nx))
    return np.eye(nx) + Gam @ A, Gam @ Baug, Gam @ f, Gam @ Qc @ Gam.T / dt


@kernel
def _perturbed_states(x0, idx, slots, u0, G, g):
    """The forward-difference batch of :meth:`EndEffectorEstimator._linearise`
    (compiled with the ``fast`` extra), the states x0 and x0 + eps_i e_idx[i] (the
    base state first) as the arguments of
    :meth:`~lambda_exu.estimation.model.ConstrainedDynamics.linearisation_terms`: y,
    y', the angles' guess G y + g, the mover forces u0 + d and the load mass of each;
    then the steps eps (relative 1e-7, the elastic coordinates at least 1e-10 and
    the rest 1e-7). ``slots``: the state's bias, bias rate, load mass and first
    disturbance indices (:class:`~lambda_exu.estimation.model.StateLayout`)."""
    ny = G.shape[1]
    nb, im, d0 = idx.size + 1, slots[2], slots[3]
    X = np.empty((nb, x0.size))
    X[:] = x0
    eps = 1e-7 * np.maximum(1.0, np.abs(x0[idx]))
    eps[2:ny] = 1e-7 * np.maximum(1e-3, np.abs(x0[2:ny]))
    for i in range(idx.size):
        X[1 + i, idx[i]] += eps[i]
    u = u0 + X[:, d0:d0 + 2]
    y = np.ascontiguousarray(X[:, :ny])
    return (y, np.ascontiguousarray(X[:, ny:2 * ny]), y @ G.T + g, u,
            np.ascontiguousarray(X[:, im]), eps)


@kernel
def _expansion(A0, Qc0, x0, u0, ydd, sens, eps, idx, slots, noise, h):
    """The first-order expansion x' = A x + Baug u + f, its process noise Qc and its
    trapezoidal step over ``h`` (:func:`_trapezoidal_step`) from the batch's y''
    (base state first), input sensitivities and steps (compiled with the ``fast``
    extra). A0 and Qc0 hold the fixed parts; ``slots`` as for
    :func:`_perturbed_states`; ``noise`` = the mover and load force noise intensities
    [N^2 s]. The load is learnt from the link's response only:
    the movers' own equations hold the rail friction, which the identified model
    misses by 10 % and more at rest (stiction), and through them the mass would be
    fitted to friction."""
    nx, ny = x0.size, ydd.shape[1]
    bias, rate, im, d0 = slots[0], slots[1], slots[2], slots[3]
    A = A0.copy()
    A[ny:2 * ny, idx] = ((ydd[1:] - ydd[0]) / eps.reshape(-1, 1)).T
    A[ny, im] = A[ny + 1, im] = 0.0
    Bu = np.ascontiguousarray(sens[:, 0:2])
    BL = np.ascontiguousarray(sens[:, 2:4])
    A[ny:2 * ny, d0:d0 + 2] = Bu
    F0 = np.zeros(nx)
    F0[0:ny] = x0[ny:2 * ny]
    F0[ny:2 * ny] = ydd[0]
    F0[bias] = x0[rate]
    Baug = np.zeros((nx, 2))
    Baug[ny:2 * ny] = Bu
    Qc = Qc0.copy()
    Qc[ny:2 * ny, ny:2 * ny] += noise[0] * Bu @ Bu.T + noise[1] * BL @ BL.T
    f = F0 - A @ x0 - Baug @ u0
    Phi, GB, c, Qd = _trapezoidal_step(A, Baug, f, Qc, h)
    return A, Baug, f, Qc, Phi, GB, c, Qd


@kernel
def chord_end_effector(G: np.ndarray, g: np.ndarray, ci: np.ndarray,
                       geometry: np.ndarray, y: np.ndarray) -> np.ndarray:
    """E (2,) [m] for one state y (2 + n,) near a known point of the loop: the angles'
    linear prediction G y + g (:meth:`ConstrainedDynamics.chord_data`) and one
    chord-Newton step of alpha1 on the loop constraint with the first row ``ci`` of
    the inverse angle Jacobian there (the step's error is the square of the
    prediction's times the Jacobian's relative change); ``geometry`` = [c1, c2, b]
    [m]. Scalar arithmetic after one matrix-vector product: it runs at every
    controller sample (compiled with the ``fast`` extra)."""
    v = G @ y + g
    uJ0, uJ1, uE0, uE1, a1, a2, s1, s2 = v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]
    b = geometry[2]
    c, s = math.cos(a1), math.sin(a1)
    x1 = geometry[0] - s1
    r0 = x1 + c * uJ0 - s * uJ1 - geometry[1] - s2 - b * math.cos(a2)
    r1 = s * uJ0 + c * uJ1 - b * math.sin(a2)
    a1 -= ci[0] * r0 + ci[1] * r1
    c, s = math.cos(a1), math.sin(a1)
    E = np.empty(2)
    E[0] = x1 + c * uE0 - s * uE1
    E[1] = s * uE0 + c * uE1
    return E


@kernel
def end_effector_outputs(x, P, JE, G, g, ci, geometry):
    """E [m] from the chord step (:func:`chord_end_effector`), E' = J_E y' [m/s] and
    the covariance of E, J_E P_yy J_E^T [m^2], for an estimator's state x = [y, y',
    ...] and covariance P (compiled with the ``fast`` extra)."""
    ny = JE.shape[1]
    E = chord_end_effector(G, g, ci, geometry, x[:ny])
    E_t = JE @ x[ny:2 * ny]
    P_E = JE @ np.ascontiguousarray(P[:ny, :ny]) @ JE.T
    return E, E_t, P_E


@kernel
def _filter_sample(x, P, r, outlying, out, log, k, t, since, Phi, GB, c, Qd, H, R, u,
                   const, ref, s1, s2, kappa, f1, f2, w1, w2, at_velocity, acc, acc_c,
                   acc_D, predict, consider, JE, G, g, ci):
    """Sample ``k`` at time ``t`` of :meth:`EndEffectorEstimator.update` from the raw
    readings (compiled with the ``fast`` extra); returns the NIS, the first channel
    whose innovation has been outlying for the hold time plus one (0 for none) and
    whether the linearisation is due for a refresh.

    With ``predict`` the input u (in place) is the held forces (f1, f2) [N] less the
    identified friction, with ``at_velocity`` at the velocities (w1, w2) [m/s]
    (:func:`_friction_force`), else (w1, w2) are the friction forces [N]; the
    encoders (s1, s2) [m] are quantised (not with a zero resolution); an
    accelerometer reading ``acc`` (2,) (empty without) enters less its affine part
    acc_c + acc_D u. Then
    :func:`_kalman_sample` and :func:`end_effector_outputs` with the E Jacobian and
    chord data JE, G, g, ci of the current linearisation. In place: x, P, the
    normalised innovations r, the outlier counts, ``out`` = [E, E', cov E] (left at
    the last sample's when a refresh is due: the refresh is decided on them and
    recomputes them) and row k of ``log`` (``_LOG_OUT``, ``_LOG_NIS``, ``_LOG_X``);
    with a NIS that is not finite only x, P, r and the counts.
    ``const`` = [encoder resolution (0: no quantisation), mass index, divergence
    bound, hold samples, relinearise, relinearise_max, friction (6: Fc, Fs - Fc, vs,
    v_reg, dv, scale), geometry (3: c1, c2, b), the load mass change that refreshes
    at once (``MASS_REFRESH`` with an accelerometer, else inf), the NIS that refreshes
    at once (``EstimatorSettings.refresh_nis`` times 3, read on the encoders' and the
    gauge's NIS)]; ``ref`` = mover
    positions, rates, E and the load mass at the last refresh, ``since`` samples ago
    after this one. Nothing is written when the
    innovation covariance is not positive definite (LinAlgError)."""
    enc, im, bound, hold = const[0], int(const[1]), const[2], const[3]
    friction, geometry = const[6:12], const[12:15]
    if predict:
        if at_velocity:
            w1 = _friction_force(friction, w1)
            w2 = _friction_force(friction, w2)
        u[0] = f1 - w1
        u[1] = f2 - w2
    y = np.empty(3 + acc.size)
    if enc > 0.0:
        s1 = np.rint(s1 / enc) * enc
        s2 = np.rint(s2 / enc) * enc
    y[0] = s1
    y[1] = s2
    y[2] = kappa
    if acc.size:
        y[3:] = acc - (acc_c + acc_D @ u)
    # the encoders' and the gauge's own NIS only where the trigger reads it
    xn, Pn, rn, nis, nis_ref, r_max = _kalman_sample(x, P, Phi, GB, c, Qd, u, predict, y, H, R,
                                                     consider, im, const[16] < math.inf)
    E, E_t, P_E = end_effector_outputs(xn, Pn, JE, G, g, ci, geometry)
    x[:] = xn
    P[:, :] = Pn
    status = 0
    for ch in range(rn.size):
        r[ch] = rn[ch]
        outlying[ch] = outlying[ch] + 1 if abs(rn[ch]) > bound else 0
        if status == 0 and outlying[ch] >= hold:
            status = ch + 1
    if not math.isfinite(nis):  # a divergence: E, the log and the refresh as they were
        return nis, status, False
    # at once, whatever ``since``: the load estimate moved, or the innovations say
    # the linearisation is stale (not right after a refresh: it shows a sample later)
    refresh = abs(xn[im] - ref[6]) > const[15] or (nis_ref > const[16] and since >= 2)
    if not refresh and since >= const[4]:
        # on the last sample's E, as the refresh's own reference
        ny = JE.shape[1]
        refresh = (abs(xn[0] - ref[0]) + abs(xn[1] - ref[1]) > REFRESH_MOTION
                   or abs(xn[ny] - ref[2]) + abs(xn[ny + 1] - ref[3]) > REFRESH_RATE
                   or abs(out[0] - ref[4]) + abs(out[1] - ref[5]) > REFRESH_MOTION
                   or since >= const[5])
    row = log[k]
    row[0] = t
    row[1:3] = E
    row[3:5] = E_t
    row[5:9] = P_E.ravel()
    row[9] = nis
    row[10:] = xn
    if not refresh:
        out[0:2] = E
        out[2:4] = E_t
        out[4:8] = P_E.ravel()
    return nis, status, refresh


@kernel
def _friction_force(friction, v):
    """:func:`~lambda_exu.models.friction.stribeck_scalar` with the parameter array of
    :func:`_filter_sample`, its operations in its order."""
    level = friction[0] + friction[1] * math.exp(-(v / friction[2]) ** 2)
    return friction[5] * (level * math.tanh(v / friction[3]) + friction[4] * v)


@kernel
def _kalman_sample(x, P, Phi, GB, c, Qd, u, predict, y, H, R, consider, im, split=True):
    """One filter sample (compiled with the ``fast`` extra): the prediction (when
    ``predict``) x+ = Phi x + GB u + c, P+ = Phi P Phi^T + Qd, and the exact update
    with the linear measurement y = H x + v, cov(v) = R. With ``consider`` the mass
    x[im] keeps its prior (a Schmidt update; the Joseph form stays exact for that
    suboptimal gain). Returns the new x and P (new arrays), the normalised
    innovations, the NIS, the NIS of the first three channels (the encoders and the
    gauge; with ``split`` False the whole NIS, saving a solve) and the largest
    |normalised innovation|; raises LinAlgError
    when the innovation covariance is not positive definite."""
    if predict:
        x = Phi @ x + GB @ u + c
        P = Phi @ P @ Phi.T + Qd
    HP = H @ P
    S = HP @ H.T + R
    nu = y - H @ x
    m, nx = HP.shape
    rhs = np.empty((m, nx + 1))
    rhs[:, :nx] = HP
    rhs[:, nx] = nu
    sol = _spd_solve(S, rhs)
    K = np.ascontiguousarray(sol[:, :nx].T)
    if consider:
        K[im, :] = 0.0
        KHP = K @ HP
        P = P - KHP - KHP.T + K @ S @ K.T
    else:
        P = P - K @ HP
    x = x + K @ nu
    # a load is never negative: the estimate is projected onto m >= 0 (a stiffer
    # link than the model's pulled it below zero, and far below zero the loaded
    # mass matrix loses definiteness and the prediction diverges). The mass alone:
    # moving the states correlated with it onto m = 0 as well (the closest point in
    # the metric of P^-1) pulled the elastic coordinates off on a 5 % stiffer link,
    # which the filter reads as a negative mass (unloaded, with an accelerometer:
    # mean NEES 109 over the motion against 13)
    if x[im] < 0.0:
        x[im] = 0.0
    # the symmetric part: the asymmetric round-off of the update grows sevenfold per
    # sample through the stiff coordinates' transition
    P = 0.5 * (P + P.T)
    r = np.empty(m)  # element by element: numpy's reductions cost more than m = 3
    nis = r_max = 0.0
    for i in range(m):
        r[i] = nu[i] / math.sqrt(S[i, i])
        nis += nu[i] * sol[i, nx]
        r_max = max(r_max, abs(r[i]))
    nis_ref = nis
    if split and m > 3:
        # the encoders' and the gauge's share alone, which the refresh trigger reads
        w = _spd_solve(np.ascontiguousarray(S[:3, :3]), nu[:3].reshape(3, 1))
        nis_ref = nu[0] * w[0, 0] + nu[1] * w[1, 0] + nu[2] * w[2, 0]
    return x, P, r, nis, nis_ref, r_max
