"""Regenerate the reference solutions under tests/reference/.

Run from the repository root:  python tests/reference/make_reference.py [name ...]

Each entry writes one small npz; the tests compare against them with stated
tolerances. Regenerate only for an intended change of the model, and say why in the
commit message.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
POSES = [(-0.6, -0.5), (-0.8, -0.3), (-0.75, -0.25)]


def model_frequencies():
    from lambda_exu.models import kinematics
    from lambda_exu.models.linear import linearize
    from lambda_exu.models.parameters import ManipulatorParameters

    p = ManipulatorParameters()
    rows = []
    for E in POSES:
        pose = kinematics.inverse(p, E)
        rows.append(linearize(p, float(pose.s1), float(pose.s2)).frequencies(6))
    np.savez(HERE / "model_frequencies.npz", poses=np.array(POSES), f_hz=np.array(rows))


def example_motion():
    from lambda_exu.experiments.demo import example_mover_motion
    from lambda_exu.models.assembly import build_model
    from lambda_exu.models.parameters import ManipulatorParameters
    from lambda_exu.models.simulation import integrate

    p = ManipulatorParameters()
    s0, motion = example_mover_motion(p)
    res = integrate(build_model(p, s0=s0, motion=motion), 2.0)
    k = slice(None, None, 10)  # 10 ms samples keep the file small
    np.savez(HERE / "example_motion.npz", t=res.t[k], E=res.E[k], kappa=res.kappa[k])


def rigid_replay():
    """Rigid feedforward replayed on the flexible model (positions prescribed)."""
    from lambda_exu.inversion.replay import path_error, replay
    from lambda_exu.inversion.rigid import rigid_feedforward
    from lambda_exu.inversion.trajectories import TRAJECTORY_NAMES
    from lambda_exu.models.parameters import ManipulatorParameters

    p = ManipulatorParameters()
    out = {}
    for name in TRAJECTORY_NAMES:
        ff = rigid_feedforward(p, name)
        res = replay(p, ff)
        e = path_error(res, ff)
        key = name.replace("-", "_").replace(".", "p")
        out[f"{key}_t"] = res.t[::10]
        out[f"{key}_E"] = res.E[::10]
        out[f"{key}_e_max"] = e.max()
    np.savez(HERE / "rigid_replay.npz", **out)


def elastic_line():
    """Elastic feedforward of line-0.5 (10 ms samples), solved as one boundary-value
    problem over the whole post-actuation (no tail), so that it checks the tail of the
    default solution independently (about 30 s)."""
    from lambda_exu.inversion.elastic import N_TAU, elastic_feedforward, zero_dynamics
    from lambda_exu.inversion.trajectories import REFERENCE_LINE
    from lambda_exu.models.parameters import ManipulatorParameters

    params = ManipulatorParameters()
    t_post = N_TAU / -zero_dynamics(params, REFERENCE_LINE[1]).stable.real.max()
    ff = elastic_feedforward(params, "line-0.5", t_bvp=t_post)
    k = slice(None, None, 10)
    np.savez(HERE / "elastic_line_0p5.npz", t=ff.t[k], s=ff.s[k], kappa=ff.kappa[k])


def closed_loop_case1():
    """Closed loop, case 1, line-0.5 (10 ms samples)."""
    from lambda_exu.controllers.closed_loop import run_closed_loop

    run = run_closed_loop(case=1, trajectory="line-0.5")
    k = slice(None, None, 10)
    np.savez(HERE / "closed_loop_case1_line_0p5.npz", t=run.t[k], E=run.result.E[k],
             mover_error=run.mover_error[k], e_rms=run.metrics.e_rms,
             e_max=run.metrics.e_max)


def curvature_p_load():
    """P curvature control, case 1, line-0.5 with the 0.4 kg load (10 ms samples)."""
    from lambda_exu.controllers.closed_loop import run_closed_loop

    run = run_closed_loop(case=1, trajectory="line-0.5", load=0.4, curvature="p")
    k = slice(None, None, 10)
    np.savez(HERE / "curvature_p_load_line_0p5.npz", t=run.t[k], E=run.result.E[k],
             kappa=run.result.kappa[k], Pcc=run.settings.Pcc,
             high_pass=run.settings.high_pass)


GENERATORS = {"curvature": curvature_p_load, "closed_loop": closed_loop_case1,
              "elastic_line": elastic_line, "model_frequencies": model_frequencies,
              "example_motion": example_motion, "rigid_replay": rigid_replay}

if __name__ == "__main__":
    for name in sys.argv[1:] or GENERATORS:
        GENERATORS[name]()
        print("wrote", name)
