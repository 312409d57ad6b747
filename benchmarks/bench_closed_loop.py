"""Closed-loop cost (issue 5 targets: controller overhead at most 1.3x the same model
with the movers prescribed; the closed-loop run at least 2x faster than real time).

Case 1 on ellipse-2 over the whole 4.5 s window, one core; the feedforward is
computed beforehand and not timed.

Run:  taskset -c 0 python benchmarks/bench_closed_loop.py
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from lambda_exu.controllers.closed_loop import cached_feedforward, run_closed_loop
from lambda_exu.inversion.replay import replay
from lambda_exu.inversion.trajectories import get_trajectory
from lambda_exu.models.parameters import ManipulatorParameters


def best_of(fn, n=5):
    best = float("inf")
    for _ in range(n):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main():
    params = ManipulatorParameters()
    ff = cached_feedforward(params, "ellipse-2", "elastic", 1e-3)
    t_end = get_trajectory("ellipse-2").t_end
    closed = best_of(lambda: run_closed_loop(case=1, trajectory="ellipse-2", params=params, feedforward=ff))
    prescribed = best_of(lambda: replay(params, ff, friction=params.friction, t_end=t_end))
    ratio = closed / prescribed
    with_lqr = best_of(lambda: run_closed_loop(case=1, trajectory="ellipse-2", params=params, feedforward=ff,
                                        curvature="lqr"))
    from lambda_exu.controllers.curvature import (curvature_schedule, design_mode,
                                                  state_maxima)

    t = time.perf_counter()
    # uncached: the 101-point design model, the Bryson scales and the LQR gains
    mode = design_mode.__wrapped__(params)
    curvature_schedule.__wrapped__(params, state_maxima(mode, ff))
    t_schedule = time.perf_counter() - t
    print(f"closed loop (case 1, ellipse-2, {t_end:.1f} s): {closed:.2f} s, "
          f"{t_end / closed:.1f}x real time")
    print(f"movers prescribed, same model:        {prescribed:.2f} s")
    print(f"controller overhead ratio: {ratio:.2f}")
    print(f"with curvature LQR: {with_lqr:.2f} s, {with_lqr / closed:.2f}x the run "
          f"without; 101-point schedule {t_schedule:.2f} s")
    out = Path(__file__).parent / "results" / "bench_closed_loop.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"closed_s": closed, "prescribed_s": prescribed,
                               "ratio": ratio, "t_end": t_end, "lqr_s": with_lqr,
                               "lqr_ratio": with_lqr / closed,
                               "schedule_s": t_schedule}, indent=2))


if __name__ == "__main__":
    main()
