"""Speed and accuracy of the prescribed-motion simulation (issue 2 benchmark).

Measures, for the example mover motion over 2 s simulated time on one core:
- wall time and steps/s per step size, and the real-time factor;
- E accuracy per step size against a 0.1 ms reference;
- planar (Rxyz) against 3D (Euler-parameter) frame nodes.

Run:  python benchmarks/bench_model.py  (writes benchmarks/results/bench_model.json)
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from lambda_exu.experiments.demo import example_mover_motion
from lambda_exu.models.assembly import build_model
from lambda_exu.models.parameters import ManipulatorParameters
from lambda_exu.models.simulation import integrate

T_END = 2.0


def run(params, step, node_type="planar", repeat=3, **build_kw):
    s0, motion = example_mover_motion(params)
    best, res = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        model = build_model(params, s0=s0, motion=motion, node_type=node_type, **build_kw)
        t_build = time.perf_counter() - t
        t = time.perf_counter()
        res = integrate(model, T_END, step)
        best = min(best, time.perf_counter() - t)
    return best, t_build, res


def main():
    params = ManipulatorParameters()
    build_model(params)  # warm the reduction cache: measure the simulation, not the FE
    _, _, ref = run(params, 1e-4, repeat=1)
    rows = []
    for node_type in ("planar", "3d"):
        for step in (2e-3, 1e-3, 5e-4):
            wall, t_build, res = run(params, step, node_type)
            E_ref = np.array([np.interp(res.t, ref.t, ref.E[:, k]) for k in range(2)]).T
            rows.append({"node_type": node_type, "step_s": step, "wall_s": wall,
                         "build_s": t_build, "steps_per_s": T_END / step / wall,
                         "real_time_factor": T_END / wall,
                         "E_error_max_m": float(np.abs(res.E - E_ref).max())})
            print(f"{node_type:6s} h={step * 1e3:4.1f} ms  wall {wall:5.2f} s  "
                  f"{rows[-1]['steps_per_s']:7.0f} steps/s  {rows[-1]['real_time_factor']:5.1f}x "
                  f"real time  E error {rows[-1]['E_error_max_m'] * 1e6:7.3f} um  "
                  f"(build {t_build:.2f} s)")
    # issue 15: the joints on the 15-node rigid sections (the previous formulation)
    wall, _, res = run(params, 1e-3, joint_markers="section")
    wall_c, _, res_c = run(params, 1e-3)
    section = {"wall_s": wall, "centre_wall_s": wall_c,
               "E_difference_m": float(np.abs(res.E - res_c.E).max())}
    print(f"planar h=1.0 ms, 15-node section markers: wall {wall:5.2f} s, "
          f"{wall / wall_c:.2f}x the centre-node markers' {wall_c:.2f} s, E differs by "
          f"{section['E_difference_m']:.2g} m")
    planar = {r["step_s"]: r["wall_s"] for r in rows if r["node_type"] == "planar"}
    d3 = {r["step_s"]: r["wall_s"] for r in rows if r["node_type"] == "3d"}
    ratio = {str(h): d3[h] / planar[h] for h in planar}
    print("3d / planar wall-time ratio:", {k: round(v, 2) for k, v in ratio.items()})
    out = Path(__file__).parent / "results" / "bench_model.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "ratio_3d_over_planar": ratio,
                               "section_markers": section}, indent=2))


if __name__ == "__main__":
    main()
