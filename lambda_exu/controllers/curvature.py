"""Curvature control of the long link (section 4 of the paper).

Design (eqs. 4-10): the first elastic mode with the movers as position actuators,
scheduled over s1 + s2 (:func:`~lambda_exu.inversion.planar.first_mode`);

- P:   u_cc = Pcc (kappa_ff' - kappa')                     (eq. 8)
- LQR: u_cc = -k_lqr(s1 + s2) . (q~_m, q~_m'), q~_m = (kappa_ff - kappa) / c_m,
       on x' = [[0, 1], [-k_m, -d_m]] x + [0, -r]^T u_cc    (eq. 10)

and the mover accelerations a_cc = (Q11, Q21) u_cc (eq. 5). Online, at the controller
rate: band-passed gauge curvature (the feedforward curvature through the same filter),
its rate by differences, u_cc, then the high-pass + double integration
s_cc'' + 2 w s_cc' + w^2 s_cc = a_cc (drift-free position and velocity corrections)
added to the drive references; a correction that would push a mover past its stroke
is clipped and counted.

Two settings the paper leaves open (its filter is in its reference [6]):

- The high-pass corner. The P controller's position correction is
  Q Pcc integral(kappa_ff - kappa) dt through s^2 / (s + w)^2. An unknown load bends
  the link with the acceleration of a rest-to-rest motion; that integral returns to
  zero at the end of the motion, and the filter leaves, to first order in w,
  -2 w Q Pcc double-integral(kappa_ff - kappa) at the end: a share of about 0.9 w T of
  the peak correction for a motion of duration T. A correction left after the motion
  leaks away within about 4 / w, and bridge drift reaches the LQR's corrections
  with 1 / w^2. 0.2 Hz (w T = 0.63 on the 0.5 s line) balances the two; at 0.5 Hz the
  loaded line ends with both movers about 6 mm off and both controllers raise e_max
  (README).
- Bryson's "largest expected states": the maxima of the feedforward's first-mode
  trajectory, q_m = kappa_ff / c_m and its rate, so the LQR's position weight scales
  with the motion it tracks. A position weight much stronger than that (the ratio of
  the scales far above the trajectory's) double-integrates the load's quasi-static
  bending into mover offsets that the low corner removes only over seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from ..exceptions import ParameterError
from ..inversion.feedforward import Feedforward
from ..inversion.planar import FirstMode, PlanarModel, first_mode
from ..models.linear import feasible_sum_range
from ..models.parameters import ManipulatorParameters, check_range
from ..models.sensors import StrainGaugeBridge
from .settings import HIGH_PASS, LQR_AGGRESSIVENESS, PCC

if TYPE_CHECKING:
    import control

__all__ = ['N_SCHEDULE', 'BAND', 'STROKE_MARGIN', 'CurvatureSchedule', 'design_system',
           'p_closed_loop_damping', 'design_mode', 'has_curvature', 'state_maxima',
           'curvature_schedule',
           'CurvatureController']

#: number of design points over s1 + s2 (paper: 101)
N_SCHEDULE = 101
#: band-pass of the gauge signal [Hz] (light, the curvature is tracked)
BAND = (0.1, 50.0)
#: distance from the stroke end below which a correction is clipped [m]
STROKE_MARGIN = 1e-3


@dataclass(frozen=True)
class CurvatureSchedule:
    """First-mode design data and LQR gains over s1 + s2."""

    mode: FirstMode
    k_lqr: np.ndarray  # (n, 2)
    R: float
    x_max: tuple[float, float]

    def as_table(self) -> dict:
        m = self.mode
        return {"s_sum": m.sums.tolist(), "f1_hz": m.f_hz.tolist(), "d_m": m.d_m.tolist(),
                "k_m": m.k_m.tolist(), "c_m": m.c_m.tolist(), "r": m.r.tolist(),
                "Q11": m.Q11.tolist(), "Q21": m.Q21.tolist(),
                "k_lqr": self.k_lqr.tolist(), "R": self.R, "x_max": list(self.x_max)}


def design_system(mode: FirstMode, j: int) -> control.StateSpace:
    """Eq. (10) at grid point ``j`` of ``mode.sums`` as a python-control system.

    State x = (q~_m, q~_m'), input u_cc [m/s^2], outputs (q~_m, kappa_ff' - kappa'),
    the latter c_m q~_m' [1/(m s)] (eq. 4b), which the P controller feeds back.
    """
    import control  # on first use: importing it takes 0.7 s (matplotlib)

    A = [[0.0, 1.0], [-mode.k_m[j], -mode.d_m[j]]]
    B = [[0.0], [-mode.r[j]]]
    C = [[1.0, 0.0], [0.0, mode.c_m[j]]]
    return control.ss(A, B, C, np.zeros((2, 1)))


def _lqr_gains(mode: FirstMode, Q: np.ndarray, R: float) -> np.ndarray:
    import control  # on first use: importing it takes 0.7 s (matplotlib)

    k = []
    for j in range(mode.sums.size):
        K, _, _ = control.lqr(design_system(mode, j), Q, np.array([[R]]))
        k.append(np.asarray(K).ravel())
    return np.array(k)


def p_closed_loop_damping(mode: FirstMode, Pcc: float) -> tuple[np.ndarray, np.ndarray]:
    """Damping ratios of the first mode without and with the P controller (eq. 9)."""
    w = np.sqrt(mode.k_m)
    return mode.d_m / (2 * w), (mode.d_m + mode.r * Pcc * mode.c_m) / (2 * w)


@lru_cache(maxsize=4)
def design_mode(params: ManipulatorParameters) -> FirstMode:
    """First-mode design model at ``N_SCHEDULE`` values of s1 + s2 over the feasible
    stroke (eqs. 4-6), computed once per parameter set."""
    lo, hi = feasible_sum_range(params)
    return first_mode(PlanarModel.from_params(params), np.linspace(lo, hi, N_SCHEDULE))


def has_curvature(ff: Feedforward) -> bool:
    """Whether ``ff`` has a curvature trajectory to take the LQR's scales from (a rigid
    feedforward has none)."""
    return ff.kappa is not None and bool(np.any(ff.kappa))


def state_maxima(mode: FirstMode, ff: Feedforward) -> tuple[float, float]:
    """Largest |q_m| [-] and |q_m'| [1/s] of the feedforward's first-mode trajectory
    q_m = kappa_ff / c_m(s1 + s2): Bryson's scales for the LQR weights.

    Raises
    ------
    ValueError
        The feedforward has no curvature trajectory (a rigid one): pass ``x_max``.
    """
    if not has_curvature(ff):
        raise ParameterError(f"the {ff.model} feedforward has no curvature trajectory, so "
                             "the LQR's largest expected states are unknown: pass x_max")
    q = ff.kappa / np.interp(ff.s.sum(axis=1), mode.sums, mode.c_m)
    return float(np.abs(q).max()), float(np.abs(np.gradient(q, ff.t)).max())


def _check_x_max(x_max) -> tuple[float, float]:
    x = tuple(float(v) for v in x_max)
    if len(x) != 2 or not all(math.isfinite(v) and v > 0 for v in x):
        raise ParameterError(f"x_max = {x_max!r}: two finite values > 0 (|q~_m|, |q~_m'|)")
    return x


@lru_cache(maxsize=16)
def curvature_schedule(params: ManipulatorParameters, x_max: tuple[float, float],
                       Pcc: float = PCC, aggressiveness: float = LQR_AGGRESSIVENESS
                       ) -> CurvatureSchedule:
    """LQR gains over the design model's s1 + s2 grid (eq. 10).

    Parameters
    ----------
    x_max : (float, float)
        Largest expected |q~_m| [-] and |q~_m'| [1/s] for Bryson's weights
        Q = diag(1/x_max^2), e.g. :func:`state_maxima` of the feedforward.
    Pcc : float
        P gain the LQR is matched to [m^2/s].
    aggressiveness : float
        LQR velocity gain at the nominal pose relative to the P controller's Pcc c_m;
        it sets R. The default ``LQR_AGGRESSIVENESS`` gives the P controller's largest
        mover correction on the loaded line (the paper's rule); > 1 is the paper's
        more aggressive LQR for the ellipse.
    """
    x_max = _check_x_max(x_max)
    # the ranges of RunSettings; the LQR's input weight is matched to Pcc, so not 0
    check_range("curvature_schedule", "Pcc", Pcc, 0.0, 1e3, high_open=False)
    check_range("curvature_schedule", "aggressiveness", aggressiveness, 0.0, 1e3,
                high_open=False)
    mode = design_mode(params)
    Q = np.diag([1.0 / x_max[0] ** 2, 1.0 / x_max[1] ** 2])
    from ..models import kinematics

    pose = kinematics.inverse(params, params.long_link.damping_pose)
    s_n = float(pose.s1 + pose.s2)
    target = aggressiveness * Pcc * mode.at("c_m", s_n)
    nominal = first_mode(PlanarModel.from_params(params), np.array([s_n]))

    def k_vel(logR):
        return abs(_lqr_gains(nominal, Q, 10.0**logR)[0, 1])
    lo_r, hi_r = -8.0, 8.0  # |k2| falls monotonically with R: bisection in log10 R
    for _ in range(60):
        mid = 0.5 * (lo_r + hi_r)
        lo_r, hi_r = (mid, hi_r) if k_vel(mid) > target else (lo_r, mid)
    R = 10.0 ** (0.5 * (lo_r + hi_r))
    return CurvatureSchedule(mode, _lqr_gains(mode, Q, R), R, x_max)


class _FirstOrder:
    """Discrete first-order low- or high-pass (bilinear transform)."""

    def __init__(self, f_c: float, h: float, kind: str) -> None:
        k = math.tan(math.pi * f_c * h)
        if kind == "low":
            self.b0 = self.b1 = k / (1 + k)
        else:
            self.b0, self.b1 = 1 / (1 + k), -1 / (1 + k)
        self.a1 = (k - 1) / (k + 1)
        self.x = self.y = 0.0

    def __call__(self, x: float) -> float:
        y = self.b0 * x + self.b1 * self.x - self.a1 * self.y
        self.x, self.y = x, y
        return y


class _BandRate:
    """Band-pass (high-pass then low-pass) and the rate of the filtered signal."""

    def __init__(self, h: float) -> None:
        self.hp = _FirstOrder(BAND[0], h, "high")
        self.lp = _FirstOrder(BAND[1], h, "low")
        self.h = h
        self.prev = 0.0

    def __call__(self, x: float) -> tuple[float, float]:
        y = self.lp(self.hp(x))
        rate = (y - self.prev) / self.h
        self.prev = y
        return y, rate


class CurvatureController:
    """Online curvature controller for both movers (one call per controller sample).

    Parameters
    ----------
    kind : {"p", "lqr"}
    ff : Feedforward
        Supplies kappa_ff (zero for a rigid feedforward).
    bridge : StrainGaugeBridge
        Measurement chain (calibrated here).
    h : float
        Controller sample time [s].
    Pcc : float
        P gain, and the LQR's matching target [m^2/s].
    aggressiveness : float
        See :func:`curvature_schedule` (LQR only).
    high_pass : float
        Corner of the drift high-pass on the corrections [Hz].
    x_max : (float, float), optional
        Bryson's scales of the LQR; default :func:`state_maxima` of ``ff``.
    """

    def __init__(self, params: ManipulatorParameters, kind: str, ff: Feedforward,
                 bridge: StrainGaugeBridge, h: float, Pcc: float = PCC,
                 aggressiveness: float = LQR_AGGRESSIVENESS,
                 high_pass: float = HIGH_PASS,
                 x_max: tuple[float, float] | None = None) -> None:
        if kind not in ("p", "lqr"):
            raise ParameterError(f"curvature = {kind!r}; allowed: 'off', 'p', 'lqr'")
        if not (math.isfinite(Pcc) and Pcc >= 0):
            raise ParameterError(f"Pcc = {Pcc!r} m^2/s must be finite and >= 0")
        w = 2 * math.pi * high_pass
        # the semi-implicit Euler of the filter is accurate for w h << 1
        if not (math.isfinite(high_pass) and high_pass > 0 and w * h <= 0.05):
            raise ParameterError(f"high_pass = {high_pass!r} Hz; allowed: 0 < high_pass "
                                 f"<= {0.05 / (2 * math.pi * h):.3g} Hz at the sample time "
                                 f"{h} s")
        self.kind = kind
        self.Pcc = Pcc
        self.high_pass = high_pass
        m = self.mode = design_mode(params)
        self.schedule = None
        k_lqr = np.zeros((m.sums.size, 2))
        if kind == "lqr":
            if x_max is None:
                x_max = state_maxima(m, ff)
            # a validated tuple: the schedule's cache needs a hashable key
            self.schedule = curvature_schedule(params, _check_x_max(x_max), Pcc,
                                               aggressiveness)
            k_lqr = self.schedule.k_lqr
        # the schedule's grid over s1 + s2 is uniform: interpolate by index arithmetic
        # on plain tuples (five np.interp calls per sample cost more than the rest)
        ds = np.diff(m.sums)
        if not np.allclose(ds, ds[0], rtol=1e-9, atol=0.0):
            raise ParameterError("the curvature schedule needs a uniform grid over s1 + s2")
        self._s0, self._inv_ds, self._last = float(m.sums[0]), 1.0 / float(ds[0]), m.sums.size - 2
        self._rows = list(zip(m.c_m.tolist(), m.Q11.tolist(), m.Q21.tolist(),
                              k_lqr[:, 0].tolist(), k_lqr[:, 1].tolist()))
        self.h = h
        self.bridge = bridge
        bridge.calibrate()
        self.kappa_ff = (np.zeros(ff.t.size) if ff.kappa is None else ff.kappa).tolist()
        self.meas = _BandRate(h)
        self.ref = _BandRate(h)
        self.w2, self.two_w = w * w, 2 * w
        self.s = [0.0, 0.0]
        self.v = [0.0, 0.0]
        self.a = [0.0, 0.0]
        self.stroke = params.rails.stroke - STROKE_MARGIN
        self.clipped = [0, 0]
        self.log: list[tuple[float, float, float, float]] = []

    def _scheduled(self, s_sum: float) -> tuple[float, ...]:
        """(c_m, Q11, Q21, k1, k2) at s1 + s2, linear between grid points and held
        beyond the ends (as np.interp)."""
        x = (s_sum - self._s0) * self._inv_ds
        i = min(max(int(math.floor(x)), 0), self._last)
        w = min(max(x - i, 0.0), 1.0)
        a, b = self._rows[i], self._rows[i + 1]
        # written out: a generator over the five columns cost as much as the rest of
        # the controller's sample
        return (a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1]),
                a[2] + w * (b[2] - a[2]), a[3] + w * (b[3] - a[3]),
                a[4] + w * (b[4] - a[4]))

    def update(self, j: int, kappa: float, s_ff: tuple[float, float], s_sum: float
               ) -> tuple[float, float]:
        """Corrections (s_cc1, s_cc2) [m] for sample ``j`` of the feedforward."""
        k_m, kd_m = self.meas(self.bridge.measure(kappa))
        k_r, kd_r = self.ref(self.kappa_ff[j])
        c_m, q11, q21, k1, k2 = self._scheduled(s_sum)
        if self.kind == "p":
            u = self.Pcc * (kd_r - kd_m)
        else:
            u = -(k1 * (k_r - k_m) + k2 * (kd_r - kd_m)) / c_m
        h, two_w, w2, stroke = self.h, self.two_w, self.w2, self.stroke
        a, v, sc = self.a, self.v, self.s  # locals: this runs once per sample
        for i, q in ((0, q11), (1, q21)):
            # s'' + 2 w s' + w^2 s = a_cc: high-pass and double integration in one,
            # semi-implicit Euler (stable for w h << 1)
            a[i] = q * u - two_w * v[i] - w2 * sc[i]
            v[i] += h * a[i]
            s_new = sc[i] + h * v[i]
            if abs(s_ff[i] + s_new) > stroke:
                s_new = math.copysign(stroke, s_ff[i] + s_new) - s_ff[i]
                v[i] = a[i] = 0.0
                self.clipped[i] += 1
            sc[i] = s_new
        self.log.append((k_m, u, sc[0], sc[1]))
        return sc[0], sc[1]
