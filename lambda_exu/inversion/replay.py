"""Replay a feedforward on the Exudyn model: the independent check of an inversion."""

from __future__ import annotations

import numpy as np

from ..exceptions import ParameterError
from ..models.assembly import build_model
from ..models.parameters import ManipulatorParameters
from ..models.simulation import DEFAULT_STEP, SimulationResult, integrate
from .feedforward import Feedforward

__all__ = ["replay", "path_error"]


def replay(plant: ManipulatorParameters, ff: Feedforward, *, actuation: str = "position",
           flexible: bool = True, step: float = DEFAULT_STEP,
           pd: tuple[float, float] | None = None, t_end: float | None = None,
           **build_kw) -> SimulationResult:
    """Apply a feedforward to a plant, open loop.

    The feedforward carries the model it was computed on (``ff.meta["params"]``); the
    plant may differ from it, which is how the sensitivity of a feedforward to model
    errors is measured. The result's ``meta`` records both and their difference.

    Parameters
    ----------
    plant : ManipulatorParameters
        What Exudyn simulates.
    ff : Feedforward
        From :func:`~lambda_exu.inversion.rigid.rigid_feedforward` or
        :func:`~lambda_exu.inversion.elastic.elastic_feedforward`.
    actuation : {"position", "force"}
        ``"position"`` prescribes the mover motion s(t); ``"force"`` applies the forces
        F(t) as a continuous-time signal.
    flexible : bool
        Flexible (default) or rigid plant.
    step : float
        Integration step [s].
    pd : (kp, kd), optional
        With force actuation: add a mover PD on the feedforward motion, kp [N/m] and
        kd [N s/m], sampled once per step (to stop the drift of an open-loop double
        integrator); None is pure open loop.
    t_end : float, optional
        End time [s]; default the feedforward's end.
    **build_kw
        Passed to :func:`~lambda_exu.models.assembly.build_model` (e.g. ``load``,
        ``friction``).
    """
    if actuation not in ("position", "force"):
        raise ParameterError(f"actuation = {actuation!r}; allowed: 'position', 'force'")
    if pd is not None and actuation != "force":
        raise ParameterError("pd applies to force actuation only: actuation = 'position' "
                             "prescribes the motion")
    s0 = (float(ff.s[0, 0]), float(ff.s[0, 1]))
    if actuation == "position":
        model = build_model(plant, s0=s0, motion=ff.motion(), flexible=flexible, **build_kw)
    else:
        controller = None
        if pd is not None:
            kp, kd = pd
            ref_s, ref_v = ff.motion(), ff.velocity()

            def controller(model, t):
                s, v = model.mover_state()
                sr, vr = ref_s(t), ref_v(t)
                return (kp * (sr[0] - s[0]) + kd * (vr[0] - v[0]),
                        kp * (sr[1] - s[1]) + kd * (vr[1] - v[1]))
        model = build_model(plant, s0=s0, actuation=actuation, forces=ff.forces(),
                            controller=controller, flexible=flexible, **build_kw)
    t_end = float(ff.t[-1]) if t_end is None else float(t_end)
    res = integrate(model, t_end, step, t_start=float(ff.t[0]))
    model_params = ff.meta.get("params")
    difference = (None if model_params is None else
                  plant.difference(ManipulatorParameters.from_dict(model_params)))
    res.meta.update(feedforward=ff.model, trajectory=ff.trajectory, replay=actuation,
                    model=model_params, plant=plant.to_dict(),
                    plant_difference=difference)
    return res


def path_error(res: SimulationResult, ff: Feedforward) -> np.ndarray:
    """e(t) = |E(t) - E_desired(t)| [m] on the result's time grid.

    Parameters
    ----------
    res : SimulationResult
        A replay (or any simulation) of ``ff``.
    ff : Feedforward
        Its ``E`` is the desired path.
    """
    Ed = np.column_stack([np.interp(res.t, ff.t, ff.E[:, k]) for k in range(2)])
    return np.linalg.norm(res.E - Ed, axis=1)
