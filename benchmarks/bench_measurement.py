"""Camera emulation and scoring of a 4.5 s run (issue 6 target: under 0.1 s).

Run:  taskset -c 0 python benchmarks/bench_measurement.py
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from lambda_exu.controllers.closed_loop import (camera_error, error_metrics, run_closed_loop,
                                                tracking_window)
from lambda_exu.inversion.trajectories import get_trajectory
from lambda_exu.models.parameters import ManipulatorParameters


def main():
    params = ManipulatorParameters()
    traj = get_trajectory("ellipse-2")
    run = run_closed_loop(case=4, trajectory=traj.name, params=params)  # rigid feedforward: no BVP to wait for
    best = float("inf")
    for seed in range(10):
        t = time.perf_counter()
        e = camera_error(params, traj, run.result, run.E_desired,
                         np.random.default_rng(seed))
        error_metrics(run.t, e, tracking_window(traj))
        best = min(best, time.perf_counter() - t)
    print(f"camera emulation + scoring of {run.t[-1]:.1f} s ({run.t.size} samples): "
          f"{best * 1e3:.1f} ms")
    out = Path(__file__).parent / "results" / "bench_measurement.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"camera_and_scoring_s": best}, indent=2))


if __name__ == "__main__":
    main()
