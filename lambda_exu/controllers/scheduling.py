"""Gain scheduling of the cascade over s1 + s2 from the rigid model's effective mass.

With the velocity loop m s v = k_F (Pv e_v + Iv int e_v) its closed-loop poles solve
m s^2 + k_F Pv s + k_F Iv = 0. Scheduling Iv proportional to the effective mover mass
m_i(s1 + s2) keeps the natural frequency sqrt(k_F Iv / m) at its nominal value, and
Pp inversely proportional to m_i keeps the position loop in proportion to the velocity
loop's bandwidth k_F Pv / m; Pv stays nominal (as in the paper).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..exceptions import ParameterError
from ..inversion.rigid import rigid_mass_matrix
from ..models import kinematics
from ..models.linear import feasible_sum_range
from ..models.parameters import ManipulatorParameters
from .cascade import CascadeGains

__all__ = ["GainSchedule", "GainTable", "gain_schedule", "velocity_loop_poles"]


@dataclass(frozen=True)
class GainSchedule:
    """Tabulated effective masses and the scheduled gains of both drives.

    Attributes
    ----------
    sums : ndarray
        s1 + s2 grid [m].
    mass : ndarray, shape (len(sums), 2)
        Effective mover masses (diagonal of the rigid mass matrix) [kg].
    nominal_mass : ndarray, shape (2,)
        Masses at the nominal pose (E at ``params.long_link.damping_pose``) [kg].
    """

    sums: np.ndarray
    mass: np.ndarray
    nominal_mass: np.ndarray

    def gains(self, nominal: CascadeGains, mover: int, s_sum: float) -> CascadeGains:
        """Scheduled gains of ``mover`` (0 or 1) at s1 + s2 = ``s_sum``."""
        m = float(np.interp(s_sum, self.sums, self.mass[:, mover]))
        r = m / self.nominal_mass[mover]
        return CascadeGains(nominal.Pp / r, nominal.Pv, nominal.Iv * r)


class GainTable:
    """Scheduled gains of both drives as plain floats, for the controller's hot path.

    Gives the same numbers as :meth:`GainSchedule.gains` to the last bit (the same
    interpolation and arithmetic as ``np.interp`` and the division by the nominal mass),
    without building a validated :class:`CascadeGains` and calling ``np.interp`` per
    sample and mover.

    Parameters
    ----------
    schedule : GainSchedule
        Its s1 + s2 grid must be uniform (index arithmetic finds the interval).
    nominal : CascadeGains
        Gains at the nominal mass.
    """

    def __init__(self, schedule: GainSchedule, nominal: CascadeGains) -> None:
        x = schedule.sums
        dx = np.diff(x)
        if not (np.all(dx > 0) and np.allclose(dx, dx[0], rtol=1e-9, atol=0.0)):
            raise ParameterError("GainTable needs a uniform, increasing s1 + s2 grid")
        self._x = x.tolist()
        self._x0, self._inv_dx, self._last = float(x[0]), 1.0 / float(dx[0]), x.size - 1
        self._m = [schedule.mass[:, k].tolist() for k in range(2)]
        self._mn = schedule.nominal_mass.tolist()
        self._Pp, self._Pv, self._Iv = float(nominal.Pp), float(nominal.Pv), \
            float(nominal.Iv)

    def _interval(self, s_sum: float) -> int:
        """-1 / -2 beyond the low / high end, else j with x[j] <= s_sum < x[j + 1]
        (the interval np.interp's search finds)."""
        x = self._x
        if s_sum <= x[0]:
            return -1
        if s_sum >= x[self._last]:
            return -2
        j = min(int((s_sum - self._x0) * self._inv_dx), self._last - 1)
        while x[j] > s_sum:  # the index estimate can be one off by round-off
            j -= 1
        while x[j + 1] <= s_sum:
            j += 1
        return j

    def _mass(self, j: int, mover: int, s_sum: float) -> float:
        x, fp = self._x, self._m[mover]
        if j < 0:
            return fp[0] if j == -1 else fp[self._last]
        if x[j] == s_sum:
            return fp[j]
        return (fp[j + 1] - fp[j]) / (x[j + 1] - x[j]) * (s_sum - x[j]) + fp[j]

    def __call__(self, mover: int, s_sum: float) -> tuple[float, float, float]:
        """(Pp [1/s], Pv [A s/m], Iv [A/m]) of ``mover`` (0 or 1) at s1 + s2 [m]."""
        r = self._mass(self._interval(s_sum), mover, s_sum) / self._mn[mover]
        return self._Pp / r, self._Pv, self._Iv * r

    def both(self, s_sum: float) -> tuple[float, float, float, float]:
        """(Pp1, Iv1, Pp2, Iv2) of both movers at s1 + s2 [m] (Pv is nominal)."""
        j = self._interval(s_sum)
        r1 = self._mass(j, 0, s_sum) / self._mn[0]
        r2 = self._mass(j, 1, s_sum) / self._mn[1]
        return self._Pp / r1, self._Iv * r1, self._Pp / r2, self._Iv * r2


@lru_cache(maxsize=8)
def gain_schedule(params: ManipulatorParameters, n: int = 101) -> GainSchedule:
    """Effective-mass table over the feasible range of s1 + s2."""
    lo, hi = feasible_sum_range(params)
    sums = np.linspace(lo, hi, n)
    M = rigid_mass_matrix(params, sums)
    pose = kinematics.inverse(params, params.long_link.damping_pose)
    Mn = rigid_mass_matrix(params, np.array(float(pose.s1 + pose.s2)))
    return GainSchedule(sums, np.stack([M[:, 0, 0], M[:, 1, 1]], -1),
                        np.array([Mn[0, 0], Mn[1, 1]]))


def velocity_loop_poles(params: ManipulatorParameters, gains: CascadeGains, mass: float
                        ) -> np.ndarray:
    """Continuous closed-loop poles of the velocity loop (friction off) [1/s]."""
    kF = params.drive.force_constant
    return np.roots([mass, kF * gains.Pv, kF * gains.Iv])
