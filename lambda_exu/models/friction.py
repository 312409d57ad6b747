"""Stribeck friction of the linear rails (plant property, shared by the rigid
feedforward and the drive controllers' compensation)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .parameters import Friction


def stribeck(friction: Friction, v: ArrayLike, scale: float = 1.0) -> np.ndarray:
    """Friction force opposing the motion, as the force a drive must supply [N].

    F(v) = [Fc + (Fs - Fc) exp(-(v/vs)^2)] tanh(v / v_reg) + dv v, all parameters
    multiplied by ``scale`` (e.g. ``friction.identified_fraction`` for the model used in
    a compensation).
    """
    v = np.asarray(v, dtype=float)
    f = friction
    level = f.coulomb + (f.static - f.coulomb) * np.exp(-(v / f.stribeck_velocity) ** 2)
    return scale * (level * np.tanh(v / f.regularisation) + f.viscous * v)


def stribeck_scalar(friction: Friction, v: float, scale: float = 1.0) -> float:
    """Allocation-free scalar version of :func:`stribeck` for user functions."""
    f = friction
    level = f.coulomb + (f.static - f.coulomb) * math.exp(-(v / f.stribeck_velocity) ** 2)
    return scale * (level * math.tanh(v / f.regularisation) + f.viscous * v)
