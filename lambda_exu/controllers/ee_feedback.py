"""End-effector feedback from the estimated E (one design with E and the first mode).

Design model at each s1 + s2 of a schedule (movers placed symmetrically: the linkage's
shape depends on the sum only), linearised at rest from the same planar equations as
the inversion and the estimator (independent coordinates y = [s1, s2, q_e]):

- the drives are position actuators: the mover deviations from the feedforward, ds,
  obey ds'' = a (a: corrective accelerations, the input, double integrated into the
  reference corrections s_c);
- with the movers prescribed the elastic coordinates obey M_qq q'' + D q' + K q =
  -M_qs s''; its first mode (mass-normalised shape v) is kept:
  eta'' + d eta' + w^2 eta = b . a,   b = -v^T M_qs,   eta = v^T M_qq q;
- the E deviation is dE = J_s ds + c_E eta (J_s, c_E: rows of dE/dy, c_E = J_q v);
- integral action: xi' = dE, so that a static deflection of an unknown load is
  removed at the end point.

State (ds, ds', eta, eta', xi) (8), input a (2); LQR with Bryson's weights
(:class:`EEFeedbackDesign`) on python-control's ``lqr``, gains over s1 + s2 and over
the load mass (``LOAD_GRID``). Online, per controller sample: the estimator's movers,
E and elastic coordinates minus the feedforward's give ds, dE and (eta, eta'); the
gains are interpolated at s1 + s2 and at the estimated load; a = -K x is double
integrated into the reference corrections (plus a as current feedforward through the
drives' mass, as for the curvature controller). Feeding back the estimated mover
deviations rather than the commanded corrections keeps the drives' lag inside the
loop: with the commanded ones the loop ran into a 1-3 mm limit cycle at rest
(line-0.5, 0.4 kg: tail 2.7 mm against 0.3 mm).

At rest the drives do not follow small corrections (rail stiction: 15 N break the
cascade's integrator free only after some 0.3 s at 0.1 mm), which the design model
cannot know. Two safeguards, both zero where the drives follow and the error is
resolved:

- a critically damped pull of the commanded corrections towards the movers'
  estimated deviations (``follow_frequency``): without it a correction the drives
  ignore is double integrated without bound;
- no integration of E deviations within ``integral_deadband`` standard deviations
  of the estimate: the integrator would otherwise wind up on estimation noise
  against the stuck drives.

Before the motion of an unloaded run on an exact feedforward (line-0.5, three
gauge-noise seeds) the corrections stay within 18 um with both; without the pull
they reach 70-121 um, without the deadband 103-142 um (with a faster design than
the default, without both: 1 mm, and the unloaded ideal e_rms rose to 0.11-0.15 mm
from 0.038 mm). After a motion both are not enough: the loop and the stiction
settle into a limit cycle, which an in-position hold of the corrections ends
(``EEFeedbackDesign.hold_band``).

The gains are scheduled at the estimated load (plus ``load_margin`` standard
deviations, 0 by default). On the design models a gain designed for a heavier load
stays stable on every lighter one over the stroke, but a gain for a lighter load can
be unstable on a heavier one (unloaded gains on 0.2 kg: a pole at +18 1/s). Before
the motion the drives stick and the loop cannot act; the load is learnt within
0.1 s of the motion's start.

Why not the true-E PI of the issue's quick check: the first mode is not collocated
with the movers, so an E loop alone excites it (it diverged without curvature control),
and an E-velocity term on top of it destabilised the loop; two stacked loops'
integrators disagree at rest. Here the modal state is estimated and one LQR weighs E,
the mode and the corrections together. Bandwidth: the mover-to-E path has a real zero
near +186 1/s (non-minimum phase), which bounds the E loop's crossover well below
about 90 rad/s; the weights keep it near the first mode (20-30 rad/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import eigh

from .._checks import named_fields, plain_fields
from .._jit import COMPILED, kernel
from ..exceptions import ParameterError
from ..estimation.filter import (LOG_ROWS, EndEffectorEstimator, EstimatorSettings,
                                 log_with_row)
from ..estimation.model import ConstrainedDynamics
from ..inversion.feedforward import Feedforward
from ..models import kinematics
from ..models.linear import feasible_sum_range
from ..models.parameters import ManipulatorParameters, check_range
from ..models.sensors import AccelerometerSensor

if TYPE_CHECKING:
    import control

__all__ = ["EEFeedbackDesign", "EEDesignModel", "EESchedule", "ee_design_model",
           "design_system", "ee_schedule", "EEFeedbackController", "N_EE_SCHEDULE"]

#: grid points over s1 + s2 (the gains vary smoothly: the first mode's frequency by
#: about 30 % over the stroke)
N_EE_SCHEDULE = 41
#: load masses of the schedule [kg]: the estimator learns the load within about 0.2 s
#: of motion, and a design on the unloaded model leaves the loaded first mode (3.3 Hz
#: at 0.4 kg) with a pole at -1.7 1/s and 14 % damping; beyond the grid the gains hold
LOAD_GRID = (0.0, 0.2, 0.4, 0.6, 0.8)
#: distance from the stroke end below which a correction is clipped [m]
STROKE_MARGIN = 1e-3
#: feedforward mover speed [m/s] below which the movers come to rest after a motion
#: (the speed below which the drives' friction compensation leaves corrections out)
REST_SPEED = 2e-3
#: feedforward mover speed [m/s] above which a motion resumes: the stable
#: inversion's post-actuation crosses REST_SPEED for 80 ms after line-0.5 (up to 2.5
#: mm/s), which is a settling of the same rest, not a new motion
MOTION_SPEED = 1e-2


@named_fields
@dataclass(frozen=True)
class EEFeedbackDesign:
    """Bryson scales of the LQR (largest acceptable values, SI units).

    Attributes
    ----------
    E_error : float
        E deviation [m].
    integral_time : float
        The integral of the E deviation is weighed at ``E_error * integral_time``
        [s]: shorter removes a static deflection faster.
    correction : float
        Mover correction [m].
    correction_rate : float
        Mover correction rate [m/s].
    modal_rate : float
        First-mode rate in E units (|c_E| eta') [m/s].
    acceleration : float
        Corrective mover acceleration [m/s^2].
    follow_frequency : float
        Natural frequency [rad/s] of the pull of the commanded corrections towards the
        movers' estimated deviations (critically damped; 0 switches it off). It is
        not part of the design model, where the drives follow exactly and the pull
        is zero; it matters where they do not (module docstring).
    integral_deadband : float
        E deviations within this many standard deviations of the estimate of E are
        not integrated [-] (0 integrates everything).
    load_margin : float
        The gains are scheduled at the estimated load plus this many of its standard
        deviations [-]. On the design models gains for a heavier load stay stable on
        a lighter plant, not the reverse (module docstring), but in closed loop the
        heavier gains cost more than the lag of the estimate: with 2 the unloaded
        ellipse-2 reached an ideal e_max of 1.5-1.9 mm (one seed of three diverged)
        against 0.05 mm at 0, since an unloaded run never narrows the mass's
        uncertainty, while line-0.5 with 0.4 kg gained 2 % (7.7 against 7.9 mm;
        measured with ``E_error`` 0.5 mm, ``modal_rate`` 0.1 m/s).
    engage_at_motion : bool
        The corrections start with the motion (the feedforward's first acceleration,
        when the estimator begins to learn the load); before it the drives hold the
        start as without the loop. At rest before the motion there is nothing to
        correct that the encoders do not hold already, and the estimate's noise only
        made the drives stick and slip: 3 Newton iterations per step instead of 1, a
        third of the extra integration cost of the loop on line-0.5 with 0.4 kg, at
        the same e_max (10.95 mm) and unloaded ideal e_max (0.12 against 0.13 mm).
        False engages the loop from the first sample.
    hold_band : float
        In-position band [m]. While the movers rest after a motion
        (:func:`rest_after_motion`), once the E estimate is within this distance of
        the desired E and its rate within the band times the first mode's angular
        frequency at the estimated load (a vibration of more than about the band's
        amplitude is left to the loop), the corrections are held: the drives keep
        their references, as without the loop. Below about twice the estimate's
        standard deviation (25-40 um at rest) the estimate cannot resolve the error,
        and the drives follow a correction only by breaking the rail's stiction:
        without the hold, line-0.5 without load settles after the motion into an 8
        Hz limit cycle of 0.25 mm peak-to-peak corrections, E 0.046 mm off on
        average from 0.5 s after the motion (case 1 alone 0.022 mm) and e_max 0.088
        mm, set there (ideal E, three seeds). With 50 um: 0.025 mm and 0.058 mm,
        Newton iterations 10.7k instead of 17.5k (case 1 alone 10.7k). The price: E
        may rest anywhere within the release bound; unloaded ellipse-2 ends 0.063 mm
        off instead of 0.005 (three seeds). 0 never holds.
    release_band : float
        E out of position [m] by more than this and three standard deviations of the
        estimate releases a hold for the rest of that rest (the plant still vibrates
        or drifts: the loop stays on; holding again made a 5 % stiffer link toggle,
        0.41 mm off at the end), as does a new motion. It must exceed what a held
        rest moves the estimate by without a cause the loop can remove: the movers'
        own creep against the stiction moves E by up to 0.07 mm while held (case 1
        alone: e_max 0.087 mm) and the estimate wanders from E by up to 0.04 mm (1.5
        standard deviations). At 0.1 mm (twice the band, the default before) four of
        six unloaded line-0.5 seeds were released 0.1-0.35 s after latching and the
        limit cycle returned (ideal e_max 0.075 mm, 14.9k Newton iterations); at
        0.15 mm none (0.063 mm, 10.7k), with 0.1 kg E ends 0.036 instead of 0.062 mm
        off, and with 0.4 kg, a 5 % stiffer link, line-2 and ellipse-2 nothing
        changes (three seeds each).

    Notes
    -----
    The defaults were chosen over the loads 0-0.6 kg, a 5 % stiffer or softer link,
    a link 0.5-3 times as damped as the model, a 20 % heavier E, 30 % more rail
    friction and a 3 % gauge-factor error on line-0.5, and over ellipse-2 and line-2
    with and without 0.4 kg (ideal E). The stability under the damping error set
    ``E_error``: at 0.5 mm (e_max at 0.4 kg 7.7 instead of 11.0 mm) the loop went
    unstable at twice the model's damping; 1 mm holds over 0.5-2 times (three
    seeds; at three times with 0.4 kg one seed of three diverges). ``modal_rate``
    0.15 m/s lowers the end overshoot at 0.1 kg to that of no feedback (1.40 mm,
    ideal E; 0.05 m/s: 2.0 mm).
    """

    E_error: float = 1e-3
    integral_time: float = 0.1
    correction: float = 0.02
    correction_rate: float = 0.1
    modal_rate: float = 0.15
    acceleration: float = 2.0
    follow_frequency: float = 10.0
    integral_deadband: float = 3.0
    load_margin: float = 0.0
    engage_at_motion: bool = True
    hold_band: float = 5e-5
    release_band: float = 1.5e-4

    def __post_init__(self) -> None:
        plain_fields(self)
        if not isinstance(self.engage_at_motion, bool):
            raise ParameterError(f"EEFeedbackDesign.engage_at_motion = "
                                 f"{self.engage_at_motion!r}; allowed: True or False")
        for name in ("E_error", "integral_time", "correction", "correction_rate",
                     "modal_rate", "acceleration"):
            check_range("EEFeedbackDesign", name, getattr(self, name))
        for name in ("follow_frequency", "integral_deadband", "load_margin", "hold_band"):
            check_range("EEFeedbackDesign", name, getattr(self, name), low_open=False)
        check_range("EEFeedbackDesign", "release_band", self.release_band, low_open=False)
        if self.release_band < self.hold_band:  # a hold would release as it latches
            raise ParameterError(
                f"EEFeedbackDesign.release_band = {self.release_band:g} m is below "
                f"hold_band = {self.hold_band:g} m; allowed: release_band >= hold_band "
                "(set both)")


@dataclass(frozen=True)
class EEDesignModel:
    """First mode and E Jacobians over s1 + s2 (arrays run over ``sums``).

    Attributes
    ----------
    sums : ndarray
        s1 + s2 [m].
    f_hz, d, k : ndarray
        First-mode frequency [Hz], damping [1/s], stiffness [1/s^2].
    b : ndarray, shape (n, 2)
        Modal input per mover acceleration.
    J_s : ndarray, shape (n, 2, 2)
        dE/ds with the link undeformed (rigid kinematics through the loop) [-].
    c_E : ndarray, shape (n, 2)
        dE/d eta [m].
    projection : ndarray, shape (n, n_modes)
        eta = projection . q_e.
    """

    sums: np.ndarray
    f_hz: np.ndarray
    d: np.ndarray
    k: np.ndarray
    b: np.ndarray
    J_s: np.ndarray
    c_E: np.ndarray
    projection: np.ndarray


def ee_design_model(params: ManipulatorParameters, sums: np.ndarray, load: float = 0.0
                    ) -> EEDesignModel:
    """Linearised design model at rest at each s1 + s2 (module docstring), with an
    optional point mass ``load`` [kg] at the load mounting point (robustness checks,
    scheduling over an estimated load)."""
    dyn = ConstrainedDynamics(params)
    pm = dyn.pm
    sums = np.atleast_1d(np.asarray(sums, dtype=float))
    pose = kinematics.forward(params, sums / 2, sums / 2, check=False)
    y = np.zeros((sums.size, dyn.layout.ny))
    y[:, 0] = y[:, 1] = sums / 2
    alpha = np.column_stack([pose.alpha1, pose.alpha2])
    z = dyn.full_coordinates(y, alpha)
    pt = pm.pose_terms(z)
    T = dyn.tangent(pm.loop_jacobian(pt))
    CL, _ = dyn._point_terms(z, np.zeros_like(z), dyn.xL, dyn.PhiL)
    M = pt.M + load * np.swapaxes(CL, -1, -2) @ CL
    Mr = np.swapaxes(T, -1, -2) @ M @ T
    JE = dyn.end_effector_jacobian(z)
    out = {k: [] for k in ("f", "d", "k", "b", "c", "p")}
    for j in range(sums.size):
        Mqq, Mqs = Mr[j][2:, 2:], Mr[j][2:, :2]
        w2, V = eigh(pm.Kqq, Mqq)  # mass-normalised: V^T Mqq V = I
        v = V[:, 0]
        if pm.gauge @ v < 0:  # sign: positive curvature per eta
            v = -v
        out["f"].append(math.sqrt(w2[0]) / (2 * math.pi))
        out["k"].append(w2[0])
        out["d"].append(v @ pm.Dqq @ v)
        out["b"].append(-v @ Mqs)
        out["c"].append(JE[j][:, 2:] @ v)
        out["p"].append(v @ Mqq)
    a = {k: np.array(v) for k, v in out.items()}
    return EEDesignModel(sums, a["f"], a["d"], a["k"], a["b"], JE[:, :, :2], a["c"], a["p"])


def design_system(m: EEDesignModel, j: int) -> control.StateSpace:
    """The design model at grid point ``j`` as a python-control system.

    State (s_c1, s_c2, s_c1', s_c2', eta, eta', xi_x, xi_y), input the corrective mover
    accelerations [m/s^2], output the E deviation (x, y) [m].
    """
    import control  # on first use: importing it takes 0.7 s (matplotlib)

    A = np.zeros((8, 8))
    A[0:2, 2:4] = np.eye(2)
    A[4, 5] = 1.0
    A[5, 4], A[5, 5] = -m.k[j], -m.d[j]
    A[6:8, 0:2] = m.J_s[j]
    A[6:8, 4] = m.c_E[j]
    B = np.zeros((8, 2))
    B[2:4] = np.eye(2)
    B[5] = m.b[j]
    C = np.zeros((2, 8))
    C[:, 0:2] = m.J_s[j]
    C[:, 4] = m.c_E[j]
    return control.ss(A, B, C, np.zeros((2, 2)))


@dataclass(frozen=True)
class EESchedule:
    """Design models (one per load of ``loads``) and LQR gains K (n_load, n_sum, 2, 8)
    over s1 + s2."""

    models: tuple[EEDesignModel, ...]
    loads: tuple[float, ...]
    K: np.ndarray
    design: EEFeedbackDesign

    @property
    def model(self) -> EEDesignModel:
        """The unloaded design model."""
        return self.models[0]


def lqr_gain(m: EEDesignModel, j: int, design: EEFeedbackDesign) -> np.ndarray:
    """LQR gain (2, 8) at grid point ``j`` with Bryson's weights of ``design``."""
    import control  # on first use: importing it takes 0.7 s (matplotlib)

    sys = design_system(m, j)
    cE = float(np.linalg.norm(m.c_E[j]))
    Q = sys.C.T @ sys.C / design.E_error**2
    Q[0:2, 0:2] += np.eye(2) / design.correction**2
    Q[2:4, 2:4] += np.eye(2) / design.correction_rate**2
    Q[5, 5] += cE**2 / design.modal_rate**2
    Q[6:8, 6:8] += np.eye(2) / (design.E_error * design.integral_time) ** 2
    R = np.eye(2) / design.acceleration**2
    K, _, _ = control.lqr(sys, Q, R)
    return np.asarray(K)


@lru_cache(maxsize=8)
def ee_schedule(params: ManipulatorParameters,
                design: EEFeedbackDesign = EEFeedbackDesign()) -> EESchedule:
    """LQR gains over the feasible s1 + s2 range of the design parameters and the
    loads of ``LOAD_GRID`` (the controller interpolates at the estimated load)."""
    lo, hi = feasible_sum_range(params)
    sums = np.linspace(lo, hi, N_EE_SCHEDULE)
    models = tuple(ee_design_model(params, sums, load) for load in LOAD_GRID)
    K = np.array([[lqr_gain(m, j, design) for j in range(sums.size)] for m in models])
    return EESchedule(models, LOAD_GRID, K, design)


def rest_after_motion(v: np.ndarray) -> np.ndarray:
    """Per feedforward sample, whether the movers rest after a motion: from the first
    sample slower than ``REST_SPEED`` after one faster than ``MOTION_SPEED`` until
    the next one faster than ``MOTION_SPEED`` (the hysteresis keeps a settling tail
    inside the rest; the slow start of a motion is not a rest).

    Parameters
    ----------
    v : ndarray, shape (n, 2)
        Feedforward mover velocities [m/s].
    """
    speed = np.abs(v).max(axis=1)
    rest = np.zeros(speed.size, dtype=bool)
    state = moved = False
    for k, sp in enumerate(speed.tolist()):
        if sp >= MOTION_SPEED:
            state, moved = False, True
        elif moved and sp < REST_SPEED:
            state = True
        rest[k] = state
    return rest


class EEFeedbackController:
    """Estimator plus scheduled LQR: mover reference corrections each sample.

    Parameters
    ----------
    params : ManipulatorParameters
        Design model of estimator and controller (nominal: not the plant's).
    ff : Feedforward
        The feedforward the corrections are added to (E_d, q_e and rates).
    h : float
        Controller sample time [s].
    bridge : StrainGaugeBridge
        Measurement chain of the gauge (calibrated here).
    design : EEFeedbackDesign
    estimator : EstimatorSettings
    close_loop : bool
        False runs the estimator only (corrections zero): estimation under another
        controller.
    initial_offset : ndarray, optional
        Initial error of the estimator's elastic coordinates (convergence tests).
    accelerometer : AccelerometerSensor, optional
        An accelerometer at E (the plant's sensor chain): the estimator takes its
        readings and assumes its data sheet.
    quantise : bool
        The estimator rounds the mover positions :meth:`update` is given to the
        model's encoder resolution. Default False: they are the encoders' readings
        (what :class:`~lambda_exu.controllers.closed_loop.CascadePair` hands over,
        the plant's encoders) or ideal positions.

    Attributes
    ----------
    estimator : EndEffectorEstimator
        The filter whose estimate the loop feeds back.
    x : ndarray, shape (8,)
        Feedback state of the design model (module docstring).
    s_c, v_c, a : ndarray, shape (2,)
        Corrections of the mover references at the last sample [m], their rates
        [m/s] and accelerations [m/s^2].
    drive_terms : tuple of float
        (a1, a2, v_c1, v_c2) of the last sample as plain floats: the drives' current
        feedforward of the corrections' accelerations and their friction
        compensation's rates.
    clipped : ndarray of int, shape (2,)
        Number of samples at which a correction was clipped at the stroke, per mover.
    failure : str or None
        Why the loop stopped (the estimator diverged), with the time and the signal.

    The arrays are written in place by every sample (the compiled sample updates
    them without allocating): copy one to keep a sample's value. :attr:`log`
    holds the corrections' history.
    """

    def __init__(self, params: ManipulatorParameters, ff: Feedforward, h: float, bridge,
                 design: EEFeedbackDesign = EEFeedbackDesign(),
                 estimator: EstimatorSettings = EstimatorSettings(),
                 close_loop: bool = True, initial_offset: np.ndarray | None = None,
                 accelerometer: AccelerometerSensor | None = None,
                 quantise: bool = False) -> None:
        self.schedule = sch = ee_schedule(params, design)
        m = sch.model
        ds = np.diff(m.sums)
        # gains and modal projections side by side: one interpolation per sample; the
        # pull towards the movers (a = -K x - kf (s_c - s) - cf (v_c - v)) is folded
        # into the gains' position and rate columns (exact: the interpolation is
        # linear)
        kf, cf = float(design.follow_frequency)**2, 2.0 * float(design.follow_frequency)
        self._kf, self._cf = kf, cf
        pull = np.zeros((2, 8))
        pull[[0, 1], [0, 1]], pull[[0, 1], [2, 3]] = kf, cf
        self._table = np.concatenate(
            [(sch.K - pull).reshape(len(sch.loads), m.sums.size, 16),
             np.array([mm.projection for mm in sch.models])], axis=-1)
        self.bridge = bridge
        bridge.calibrate()
        self.accelerometer = accelerometer
        self.estimator = EndEffectorEstimator(
            params, ff, h, estimator, initial_offset,
            None if accelerometer is None else accelerometer.acc, quantise)
        self._im = self.estimator.layout.mass
        self.close_loop = close_loop
        self._t_engage = self.estimator.t_learn if design.engage_at_motion else -math.inf
        # in position (EEFeedbackDesign.hold_band): E within the band, and its rate
        # within the band times the first mode's angular frequency at the estimated
        # load (the slowest over the stroke: a vibration of more than about the
        # band's amplitude is left to the loop), while the movers rest after a motion
        self._hold_omega = (np.array(sch.loads),
                            2 * np.pi * np.array([mm.f_hz.min() for mm in sch.models]))
        self._at_rest = rest_after_motion(ff.v)
        # holding, and released once in this rest (the loop then stays on)
        self._hold = np.zeros(2, dtype=np.bool_)
        self._h = h
        self.E_d = ff.E
        n = self.estimator.n
        q_ff = np.zeros((ff.t.size, n)) if ff.q_e is None else ff.q_e
        q_ff_t = np.zeros((ff.t.size, n)) if ff.q_e_t is None else ff.q_e_t
        # the feedforward in the estimator's layout [y, y'] = [s, q_e, s', q_e']
        self.y_ff = np.concatenate([ff.s, q_ff, ff.v, q_ff_t], axis=1)
        self.x = np.zeros(8)  # feedback state (module docstring)
        self.s_c = np.zeros(2)  # commanded corrections and their rates
        self.v_c = np.zeros(2)
        self.a = np.zeros(2)
        self.drive_terms = (0.0, 0.0, 0.0, 0.0)
        self._design = design
        self._stroke = params.rails.stroke - STROKE_MARGIN
        self.clipped = np.zeros(2, dtype=np.int64)
        self._const = np.array([
            m.sums[0], 1.0 / ds[0], m.sums.size - 2, sch.loads[1] - sch.loads[0],
            len(sch.loads) - 2, kf, cf, h,
            self._stroke, design.hold_band, design.release_band, design.integral_deadband,
            design.load_margin])
        self.failure: str | None = None
        self._log = np.empty((LOG_ROWS, 3))  # t, s_c1, s_c2 per sample (grown)
        self._n = 0

    @property
    def log(self) -> np.ndarray:
        """Corrections per sample: rows [t [s], s_c1 [m], s_c2 [m]] (a copy)."""
        return self._log[:self._n].copy()

    @property
    def quantise(self) -> bool:
        """Whether the estimator rounds the positions it is given to the model's
        encoder resolution (else they are readings already)."""
        return bool(self.estimator._const[0] > 0.0)

    # read-only: the compiled sample takes them packed in ``_const`` at construction
    @property
    def h(self) -> float:
        """Controller sample time [s]."""
        return self._h

    @property
    def stroke(self) -> float:
        """Largest |s_ff + s_c| the corrections keep the mover references within [m]:
        the rails' stroke less ``STROKE_MARGIN``."""
        return self._stroke

    @property
    def design(self) -> EEFeedbackDesign:
        """The design the gains and bands are of."""
        return self._design

    @property
    def gain_load(self) -> float:
        """Load the gains are scheduled at [kg]: the estimate plus ``load_margin`` of
        its standard deviations."""
        est, im = self.estimator, self._im
        return float(est.x[im] + self.design.load_margin * math.sqrt(max(est.P[im, im],
                                                                          0.0)))

    @property
    def holding(self) -> bool:
        """Whether the in-position hold holds the corrections
        (``EEFeedbackDesign.hold_band``)."""
        return bool(self._hold[0])

    def update(self, t: float, j: int, s: tuple[float, float], kappa: float,
               s_ff: tuple[float, float], s_sum: float, force: tuple[float, float],
               accel: tuple[float, float] | None = None,
               friction_velocity: tuple[float, float] | None = None
               ) -> tuple[float, float] | None:
        """Corrections (s_c1, s_c2) [m] for feedforward sample ``j``; None when the
        estimator has diverged (``failure`` names the time and the signal).
        ``accel``: the accelerometer's reading [m/s^2] (with an accelerometer);
        ``friction_velocity``: where the drives compensated the friction over the
        step that ended (:meth:`EndEffectorEstimator.update`)."""
        est = self.estimator
        if not est.update(t, s, self.bridge.measure(kappa), force, accel,
                          friction_velocity):
            self.failure = est.failure
            return None
        k = self._n
        self._log = log_with_row(self._log, k)
        c1, c2, a1, a2, v1, v2 = _ee_sample(
            self._table, self._const, self._hold_omega[0], self._hold_omega[1], est.x,
            est.P, est._out, self.E_d, self.y_ff, j, self.x, self.s_c, self.v_c, self.a,
            self.clipped, self._hold, float(s_ff[0]), float(s_ff[1]), float(s_sum),
            self._at_rest, bool(self.close_loop and t >= self._t_engage), self._im,
            self._log, k, t)
        self._n = k + 1
        # plain floats for the drives, also in Python
        self.drive_terms = (float(a1), float(a2), float(v1), float(v2))
        return float(c1), float(c2)


def _split(x):
    """Dekker's split of x into a high part of 26 bits and the rest."""
    t = x * 134217729.0  # 2^27 + 1
    hi = t - (t - x)
    return hi, x - hi


def _square(x):
    """x^2 as the exact sum hi + lo (Dekker's product)."""
    hi, lo = _split(x)
    p = hi * hi
    q = hi * lo + lo * hi
    z = p + q
    return z, p - z + q + lo * lo


def _hypot_python(a, b):
    """sqrt(a^2 + b^2), operation by operation the algorithm of CPython 3.11's
    ``math.hypot`` (``vector_norm`` in Modules/mathmodule.c: exact scaling, Dekker
    squares, compensated sum, one differential correction), so that the compiled
    sample gives the bits the Python one does; numba's ``math.hypot`` is the C
    library's, which differs in the last bit, and the stick-slip at rest grows such
    a difference to 0.2 mm of E with a load."""
    x, y = abs(a), abs(b)
    m = max(x, y)
    if math.isinf(x) or math.isinf(y):
        return math.inf
    if math.isnan(x) or math.isnan(y):
        return math.nan
    if m == 0.0:
        return m
    unit = 1.0
    if math.frexp(m)[1] < -1023:  # subnormal: scaled to normal numbers first
        unit = 2.2250738585072014e-308
        x, y, m = x / unit, y / unit, m / unit
    scale = math.ldexp(1.0, -math.frexp(m)[1])
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for v in (x * scale, y * scale):
        hi, lo = _square(v)
        s = csum + hi
        frac2 += (csum - s) + hi
        csum = s
        frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _square(h)
    s = csum - hi
    frac2 += (csum - s) - hi
    csum = s
    frac1 -= lo
    h += (csum - 1.0 + (frac1 + frac2)) / (2.0 * h)
    return unit * (h / scale)


if COMPILED:
    _split, _square = kernel(_split), kernel(_square)
    _hypot = kernel(_hypot_python)
else:  # the same numbers from the C implementation
    _hypot = math.hypot


@kernel
def _grid(const, s_sum, load):
    """Cell (load index k, sum index i) of the gain table and the weights (v, w)
    along load and s1 + s2 of the bilinear interpolation, held beyond the grids
    (``const``: :func:`_ee_sample`)."""
    x = (s_sum - const[0]) * const[1]
    i = min(max(int(math.floor(x)), 0), int(const[2]))
    y = load / const[3]
    k = min(max(int(math.floor(y)), 0), int(const[4]))
    return k, i, min(max(y - k, 0.0), 1.0), min(max(x - i, 0.0), 1.0)


@kernel
def _ee_sample(table, const, hold_loads, hold_omega, x_est, P_est, out, E_d, y_ff, j, x,
               s_c, v_c, a, clipped, hold, s_ff1, s_ff2, s_sum, at_rest, active, im, log,
               k, t):
    """Sample ``k`` at time ``t`` [s] of :meth:`EEFeedbackController.update` after the
    estimate (compiled with the ``fast`` extra): the in-position hold, the scheduled
    LQR step, the double integration into the corrections, their clipping at the
    stroke and the conditional integration of the E error. Updates the feedback
    state x, the corrections s_c, their rates v_c, the accelerations a, the clip
    counts, hold = [holding, released once in this rest] and row k of ``log`` = [t,
    s_c] in place and returns s_c, a and v_c as six floats (reading
    the arrays back costs the caller more). ``const`` = [s0, 1/ds, last sum
    cell, load step, last load cell, kf, cf, h, stroke bound, hold band, release
    band, integral deadband, load margin]; the estimate (x_est, P_est and ``out`` =
    [E, E', cov E row by row] of the estimator); the feedforward's E_d, [y, y'] and
    ``at_rest`` at its sample ``j``; ``active``: the loop engaged and closed."""
    e0, e1 = out[0] - E_d[j, 0], out[1] - E_d[j, 1]
    n, n_t = _hypot(e0, e1), _hypot(out[2], out[3])
    rest = at_rest[j]
    h, stroke = const[7], const[8]
    hold_band, release_band, deadband = const[9], const[10], const[11]
    sigma = math.sqrt(max(out[4] + out[7], 0.0))
    if hold[0]:  # released when the motion resumes, or when E is out of position
        # beyond the release band and beyond 3 sigma of the estimate (which wanders
        # by that much at rest: the gauge's drift against the curvature)
        hold[0] = rest and n <= max(release_band, 3.0 * sigma)
        hold[1] = (not hold[0]) and rest
    elif not rest:
        hold[1] = False
    if active and not hold[0]:
        load = x_est[im] + const[12] * math.sqrt(max(P_est[im, im], 0.0))
        kl, i, v, w = _grid(const, s_sum, load)
        acc = _lqr_acceleration(table, kl, i, v, w, x_est, y_ff[j], x, s_c, v_c,
                                const[5], const[6])
        is_clipped = False
        for ax in range(2):
            v_c[ax] += h * acc[ax]
            s_new = s_c[ax] + h * v_c[ax]
            s_ff = s_ff1 if ax == 0 else s_ff2
            s_abs = s_ff + s_new
            if abs(s_abs) > stroke:
                s_new = math.copysign(stroke, s_abs) - s_ff
                v_c[ax] = acc[ax] = 0.0
                clipped[ax] += 1
                is_clipped = True
            s_c[ax] = s_new
            a[ax] = acc[ax]
        band = deadband * sigma
        if n > band and not is_clipped:  # conditional integration (anti-windup)
            gain = h * (1.0 - band / n)
            x[6] += gain * e0
            x[7] += gain * e1
        if (n < hold_band and rest and not hold[1]
                and n_t < hold_band * np.interp(load, hold_loads, hold_omega)):
            hold[0] = True  # the corrections stay where they are
            v_c[:] = 0.0
            a[:] = 0.0
    log[k, 0] = t
    log[k, 1] = s_c[0]
    log[k, 2] = s_c[1]
    return s_c[0], s_c[1], a[0], a[1], v_c[0], v_c[1]


@kernel
def _lqr_acceleration(table, k, i, v, w, y_est, y_ff, x, s_c, v_c, kf, cf):
    """Corrective accelerations a = -K x - kf s_c - cf v_c [m/s^2] (compiled with the
    ``fast`` extra). Gains K and modal projection p are interpolated in the table's
    cell (k, i) with the weights (v, w) (:func:`_grid`); the
    feedback state's first six entries x[0:6] = (ds, ds', eta, eta') are filled here
    from the deviation y_est - y_ff of the estimated [y, y'] from the feedforward."""
    row = ((1.0 - v) * (1.0 - w) * table[k, i] + (1.0 - v) * w * table[k, i + 1]
           + v * (1.0 - w) * table[k + 1, i] + v * w * table[k + 1, i + 1])
    ny = y_ff.size // 2
    d = y_est[:2 * ny] - y_ff
    p = row[16:]
    x[0] = d[0]
    x[1] = d[1]
    x[2] = d[ny]
    x[3] = d[ny + 1]
    x[4] = p @ d[2:ny]
    x[5] = p @ d[ny + 2:]
    return -(row[:16].reshape((2, 8)) @ x) - kf * s_c - cf * v_c
