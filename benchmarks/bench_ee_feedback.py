"""Cost of the end-effector estimator and feedback (issue 14 target: the closed loop
with estimator and EE feedback at most 1.5x the same run without them).

Case 1 on line-0.5 with the 0.4 kg load over the whole 3 s run, one core, best of N in
one process, the variants interleaved in each round; the feedforward and the controller schedules are computed beforehand
(cached per process) and not timed.

Run:  taskset -c 0 python benchmarks/bench_ee_feedback.py [N]
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from lambda_exu.controllers.closed_loop import ControlError, run_closed_loop
from lambda_exu.inversion.cache import cached_feedforward
from lambda_exu.controllers.ee_feedback import EEFeedbackDesign, ee_schedule
from lambda_exu.estimation.filter import EstimatorSettings
from lambda_exu.models.parameters import ManipulatorParameters


def interleaved_best(fns: dict, n: int) -> dict:
    """Best of ``n`` wall times per callable, the callables interleaved in each round
    so that a drifting load of a shared machine hits them alike."""
    best = {k: float("inf") for k in fns}
    for _ in range(n):
        for key, fn in fns.items():
            t = time.perf_counter()
            try:
                fn()
            except ControlError as err:  # the trade-off's other end: the filter diverges
                best[key] = str(err)
                continue
            if isinstance(best[key], float):
                best[key] = min(best[key], time.perf_counter() - t)
    return best


def main(n: int = 3) -> dict:
    params = ManipulatorParameters()
    ff = cached_feedforward(params, "line-0.5", "elastic", params.drive.sample_time)
    t = time.perf_counter()
    ee_schedule.__wrapped__(params)  # uncached: 5 loads x 41 poses of LQR
    t_schedule = time.perf_counter() - t
    ee_schedule(params)

    def run(**kw):
        return run_closed_loop(case=1, trajectory="line-0.5", load=0.4, params=params, feedforward=ff, **kw)

    run(feedback="ee")  # warm the caches (reduced link, planar model)
    out = {"schedule_s": t_schedule, "repetitions": n}
    variants = {"relinearise_2": EstimatorSettings(relinearise=2, relinearise_max=2),
                "relinearise_5": EstimatorSettings(relinearise=5),
                "at_rest_10": EstimatorSettings(relinearise_max=10),
                "engaged_at_rest": None}
    fns = {"plain": run, "lqr_curvature": lambda: run(curvature="lqr"),
           "observe": lambda: run(feedback="observe"), "ee": lambda: run(feedback="ee")}
    for name, settings in variants.items():
        if settings is None:  # the loop engaged before the motion too
            fns[f"ee_{name}"] = lambda: run(
                feedback="ee", ee_design=EEFeedbackDesign(engage_at_motion=False))
        else:
            fns[f"ee_{name}"] = lambda settings=settings: run(feedback="ee",
                                                              estimator=settings)
    for key, val in interleaved_best(fns, n).items():
        out[f"{key}_s" if isinstance(val, float) else key] = val
    for key in [k for k in out if k.endswith("_s") and k not in ("plain_s", "schedule_s")]:
        out[key.replace("_s", "_ratio")] = out[key] / out["plain_s"]
    # Exudyn's own share of the difference: the EE loop's corrections at rest make it
    # halve steps on the rail friction (its timer holds the Python pre-step too)
    for key, kw in (("plain", {}), ("ee", {"feedback": "ee"})):
        res = run(**kw).result.solver
        out[f"{key}_steps"], out[f"{key}_newton_iterations"] = res.steps, res.newton_iterations
    for key, val in out.items():
        print(f"{key:28s} {val:.3f}" if isinstance(val, float) else f"{key:28s} {val}")
    path = Path(__file__).parent / "results" / "bench_ee_feedback.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("repeat", type=int, nargs="?", default=3, help="best of this many")
    main(parser.parse_args().repeat)
