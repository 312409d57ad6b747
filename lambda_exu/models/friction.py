"""Stribeck friction of the linear rails (plant property, shared by the rigid
feedforward and the drive controllers' compensation)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .parameters import Friction

__all__ = ["stribeck", "stribeck_scalar", "symbolic_stribeck"]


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


def symbolic_stribeck(mbs, friction: Friction, connector):
    """:func:`stribeck_scalar` (scale 1) of the connector velocity as an
    ``exudyn.symbolic`` spring-force user function of a ``CoordinateSpringDamper``.

    The expression is recorded once and evaluated in C++ with the same operations in
    the same order (x * x is the correctly rounded square, as Python's x ** 2), so the
    force equals the Python callback's to the last bit (tests/test_speed_equivalence.py).

    Parameters
    ----------
    mbs : exudyn.MainSystem
    friction : Friction
    connector : exudyn.ObjectIndex
        A ``CoordinateSpringDamper`` of ``mbs`` (gives the user function's signature).

    Returns
    -------
    exudyn.symbolic.UserFunction
        Keep it alive as long as the model: it owns the expression tree.
    """
    import exudyn as exu
    from exudyn.advancedUtilities import CreateSymbolicUserFunction

    esym = exu.symbolic
    f = friction
    fc, df, vs = f.coulomb, f.static - f.coulomb, f.stribeck_velocity
    v_reg, dv = f.regularisation, f.viscous

    def rail_friction(mbs, t, itemNumber, displacement, velocity, stiffness, damping,
                      offset):
        x = velocity / vs
        level = fc + df * esym.exp(-(x * x))
        return level * esym.tanh(velocity / v_reg) + dv * velocity

    return CreateSymbolicUserFunction(mbs, rail_friction, "springForceUserFunction",
                                      connector)
