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

from ..inversion.rigid import rigid_mass_matrix
from ..models import kinematics
from ..models.linear import feasible_sum_range
from ..models.parameters import ManipulatorParameters
from .cascade import CascadeGains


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
