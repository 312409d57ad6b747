"""The headline demonstration, and the example mover motion used by the model checks."""

from __future__ import annotations

import json
from pathlib import Path


from ..inversion.trajectories import rest_to_rest
from ..models import kinematics
from ..models.parameters import ManipulatorParameters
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


def run_demo(out_dir: str | Path = "results", params: ManipulatorParameters | None = None
             ) -> dict:
    """The headline experiment: line-0.5 with elastic (case 1) and rigid (case 4)
    feedforward, closed loop with drive control.

    Writes ``demo_case1/`` and ``demo_case4/`` (npz, json, PNGs), ``demo_paths.png``
    and ``demo_table.csv`` / ``demo.json`` under ``out_dir`` and returns the summary.
    """
    from ..controllers.closed_loop import run_closed_loop
    from ..inversion.cache import cached_feedforward
    from ..storage import write_csv_atomic, write_text_atomic

    params = ManipulatorParameters() if params is None else params
    out = Path(out_dir)
    runs = {}
    for case, model in ((1, "elastic"), (4, "rigid")):
        ff = cached_feedforward(params, "line-0.5", model)
        runs[case] = run_closed_loop(case=case, trajectory="line-0.5", params=params,
                                     feedforward=ff)
        runs[case].save(out / f"demo_case{case}")
    plots.plot_paths({"case 1 (elastic feedforward)": runs[1],
                      "case 4 (rigid feedforward)": runs[4]}, "line-0.5",
                     out / "demo_paths.png")
    # SI units, as every JSON the toolkit writes
    rows = [{"case": c, "feedforward": r.ff.model, "e_rms": r.metrics.e_rms,
             "e_max": r.metrics.e_max, "mover_e_rms_1": r.metrics.mover_e_rms[0],
             "mover_e_rms_2": r.metrics.mover_e_rms[1]}
            for c, r in runs.items()]
    write_csv_atomic(out / "demo_table.csv", rows)
    summary = {"trajectory": "line-0.5", "rows": rows,
               "files": ["demo_paths.png", "demo_table.csv", "demo_case1/run.npz",
                         "demo_case4/run.npz"]}
    write_text_atomic(out / "demo.json", json.dumps(summary, indent=2))
    return summary
