"""The headline demonstration: a smooth prescribed mover motion of the flexible model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..inversion.trajectories import rest_to_rest
from ..models import kinematics
from ..models.assembly import build_model
from ..models.parameters import ManipulatorParameters
from ..models.simulation import SimulationResult, simulate
from .. import plotting as plots


def example_mover_motion(params: ManipulatorParameters, stroke: float = 0.05,
                         t0: float = 0.2, T: float = 0.5):
    """Start pose (E at (-0.6, -0.5)) and a rest-to-rest motion of mover 1 by
    ``stroke`` [m] in ``T`` [s] from ``t0`` [s], mover 2 at rest; it changes s1 + s2
    and so bends the long link."""
    pose = kinematics.inverse(params, params.long_link.damping_pose)
    s0 = (float(pose.s1), float(pose.s2))

    def motion(t):
        return s0[0] + stroke * rest_to_rest((t - t0) / T)[0], s0[1]
    return s0, motion


def run_demo(out_dir: str | Path = "results", params: ManipulatorParameters | None = None,
             t_end: float = 2.0) -> dict:
    """Simulate the example motion and write ``demo.npz``, ``demo.png`` and
    ``demo.json`` (summary) under ``out_dir``."""
    params = ManipulatorParameters() if params is None else params
    s0, motion = example_mover_motion(params)
    model = build_model(params, s0=s0, motion=motion)
    res: SimulationResult = simulate(model, t_end)
    out = Path(out_dir)
    res.meta["experiment"] = "demo: prescribed mover-1 motion"
    res.save(out / "demo.npz")
    plots.plot_motion_response(res, out / "demo.png")
    summary = {"t_end": t_end, "E_end": res.E[-1].tolist(),
               "kappa_max": float(np.abs(res.kappa).max()),
               "loop_closure_max": float(np.abs(res.J - res.J_short).max()),
               "files": ["demo.npz", "demo.png"]}
    (out / "demo.json").write_text(json.dumps(summary, indent=2))
    return summary
