"""Replay a feedforward on the Exudyn model: the independent check of an inversion."""

from __future__ import annotations

import numpy as np

from ..models.assembly import build_model
from ..models.parameters import ManipulatorParameters
from ..models.simulation import DEFAULT_STEP, SimulationResult, simulate
from .feedforward import Feedforward


def replay(params: ManipulatorParameters, ff: Feedforward, *, actuation: str = "position",
           flexible: bool = True, step: float = DEFAULT_STEP, **build_kw
           ) -> SimulationResult:
    """Apply a feedforward open loop to the model.

    ``actuation="position"`` prescribes the mover motion s(t); ``"force"`` applies the
    forces F(t) as a continuous-time signal, without any feedback.
    """
    s0 = (float(ff.s[0, 0]), float(ff.s[0, 1]))
    if actuation == "position":
        model = build_model(params, s0=s0, motion=ff.motion(), flexible=flexible, **build_kw)
    else:
        model = build_model(params, s0=s0, actuation=actuation, forces=ff.forces(),
                            flexible=flexible, **build_kw)
    res = simulate(model, float(ff.t[-1]), step, t_start=float(ff.t[0]))
    res.meta.update(feedforward=ff.model, trajectory=ff.trajectory, replay=actuation)
    return res


def path_error(res: SimulationResult, ff: Feedforward) -> np.ndarray:
    """e(t) = |E(t) - E_desired(t)| [m] on the result's time grid."""
    Ed = np.column_stack([np.interp(res.t, ff.t, ff.E[:, k]) for k in range(2)])
    return np.linalg.norm(res.E - Ed, axis=1)
