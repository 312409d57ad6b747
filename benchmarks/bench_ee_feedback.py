"""Cost of the end-effector estimator and feedback (issue 14 target: the closed loop
with estimator and EE feedback at most 1.5x the same run without them).

Case 1 on line-0.5 over the whole 3 s run, with the 0.4 kg load and without, one
core, best of N in one process, the variants interleaved in each round; the
feedforward and the controller schedules are computed beforehand (cached per
process) and not timed. Per load:

- ``plain``: case 1 alone; ``lqr_curvature``: with curvature LQR;
- ``observe``: the estimator running, corrections zero (the filter's own cost);
- ``ee``: estimator and EE feedback; ``ee_relinearise_5``: refreshed twice as often;
- the split of each run's time into the controllers' Python (the pre-step user
  function, timed from inside) and Exudyn's integration, with its Newton
  iterations: the EE loop's extra integration effort is its corrections' stick-slip
  after the motion.

The per-sample kernels run compiled when numba is installed (``fast`` extra);
``python_*`` repeats the EE rows in a subprocess with ``NUMBA_DISABLE_JIT=1``.

``*_replay_us``: the EE controller's own cost per sample (estimator, controller,
bridge; :meth:`EEFeedbackController.update`) replaying the inputs recorded in one
closed-loop run, best of N back to back, without Exudyn in between: a number that
follows the code and hardly the machine's load (the whole-run ratios scatter by
+-10 % on a shared machine). ``*_in_run_us`` is the pre-step time per sample of the
EE run less the plain run's: the replay's cost plus the cascade's share and what
the integration between two samples costs the controller in caches.

``*_paired_ratio_median`` (and ``_iqr``, the quartiles): the ratio to the plain run
within each round, over the rounds; steadier than the ratio of the bests when the
machine slows down for a while.

Run:  taskset -c 0 python benchmarks/bench_ee_feedback.py [N]
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lambda_exu import _jit
from lambda_exu.controllers import closed_loop
from lambda_exu.controllers.ee_feedback import EEFeedbackController, ee_schedule
from lambda_exu.estimation.filter import EstimatorSettings
from lambda_exu.inversion.cache import cached_feedforward
from lambda_exu.models.parameters import ManipulatorParameters

LOADS = (0.4, 0.0)


class _PreStepTimer:
    """Wall time spent in the closed loop's pre-step user function."""

    def __init__(self) -> None:
        self.total = 0.0
        self.samples = 0  # calls that took a controller sample (others hold)
        self._call = closed_loop.CascadePair.__call__

    def __enter__(self) -> "_PreStepTimer":
        timer, call = self, self._call

        def timed(ctrl, model, t):
            last = ctrl.last_sample
            t0 = time.perf_counter()
            try:
                return call(ctrl, model, t)
            finally:
                timer.total += time.perf_counter() - t0
                timer.samples += ctrl.last_sample != last

        closed_loop.CascadePair.__call__ = timed
        return self

    def __exit__(self, *exc) -> None:
        closed_loop.CascadePair.__call__ = self._call


def interleaved_best(fns: dict, n: int, rounds: dict | None = None) -> dict:
    """Best of ``n`` wall times per callable, the callables interleaved in each round
    so that a drifting load of a shared machine hits them alike, in a new order each
    round (seeded): in a fixed order the plain run, always after the heaviest
    variant, read slower than the run with curvature LQR in two series. ``rounds``,
    if given, receives every round's times per callable."""
    best = {k: float("inf") for k in fns}
    order, rng = list(fns), random.Random(0)
    for _ in range(n):
        rng.shuffle(order)
        for key in order:
            t = time.perf_counter()
            fns[key]()
            dt = time.perf_counter() - t
            best[key] = min(best[key], dt)
            if rounds is not None:
                rounds.setdefault(key, []).append(dt)
    return best


def paired_ratios(rounds: dict, key: str) -> tuple[float, float, float]:
    """Quartiles and median of the round-by-round ratio of ``key``'s time to the plain
    run's: a slow moment of the machine that spoils one run's best (the best of ten
    plain runs read 0.57 s in an hour when it took 0.41-0.45 s at other times) moves
    the ratio of the bests but hardly the median of the rounds' ratios."""
    r = np.array(rounds[key]) / np.array(rounds["plain"])
    return tuple(float(v) for v in np.percentile(r, [25, 50, 75]))


def replay_cost(params, ff, run, n: int) -> float:
    """Best of ``n`` per-sample wall times [s] of the EE controller replaying the
    inputs that ``run(feedback="ee")`` gave it, through fresh controllers."""
    calls = []
    update = EEFeedbackController.update

    def recording(ctrl, *args):
        calls.append(args)
        return update(ctrl, *args)

    EEFeedbackController.update = recording
    try:
        run(feedback="ee")
    finally:
        EEFeedbackController.update = update
    h = params.drive.sample_time
    best = float("inf")
    for _ in range(n):
        ctrl = EEFeedbackController(params, ff, h,
                                    closed_loop.gauge_bridge(params, params, 0, 1, h))
        t = time.perf_counter()
        for args in calls:
            ctrl.update(*args)
        best = min(best, time.perf_counter() - t)
    return best / len(calls)


def measure(n: int, variants: bool = True) -> dict:
    params = ManipulatorParameters()
    ff = cached_feedforward(params, "line-0.5", "elastic", params.drive.sample_time)
    out: dict = {"repetitions": n, "compiled": _jit.COMPILED}
    t = time.perf_counter()
    ee_schedule.__wrapped__(params)  # uncached: 5 loads x 41 poses of LQR
    out["schedule_s"] = time.perf_counter() - t
    ee_schedule(params)
    for load in LOADS:
        def run(load=load, **kw):
            return closed_loop.run_closed_loop(case=1, trajectory="line-0.5", load=load,
                                               params=params, feedforward=ff, **kw)

        run(feedback="ee")  # warm the caches (reduced link, planar model, kernels)
        fns = {"plain": run, "ee": lambda run=run: run(feedback="ee")}
        if variants:
            fns["lqr_curvature"] = lambda run=run: run(curvature="lqr")
            fns["observe"] = lambda run=run: run(feedback="observe")
            fns["ee_relinearise_5"] = lambda run=run: run(
                feedback="ee", estimator=EstimatorSettings(relinearise=5))
        tag = f"{load:g}kg"
        rounds: dict = {}
        for key, val in interleaved_best(fns, n, rounds).items():
            out[f"{tag}_{key}_s"] = val
        for key in fns:
            out[f"{tag}_{key}_ratio"] = out[f"{tag}_{key}_s"] / out[f"{tag}_plain_s"]
            if key != "plain":
                q1, med, q3 = paired_ratios(rounds, key)
                out[f"{tag}_{key}_paired_ratio_median"] = med
                out[f"{tag}_{key}_paired_ratio_iqr"] = f"{q1:.3f}-{q3:.3f}"
        for key, kw in (("plain", {}), ("ee", {"feedback": "ee"})):
            with _PreStepTimer() as timer:
                t = time.perf_counter()
                res = run(**kw).result.solver
                wall = time.perf_counter() - t
            out[f"{tag}_{key}_controller_python_s"] = timer.total
            out[f"{tag}_{key}_exudyn_s"] = res.total_time - timer.total
            out[f"{tag}_{key}_wall_s"] = wall
            out[f"{tag}_{key}_steps"] = res.steps
            out[f"{tag}_{key}_newton_iterations"] = res.newton_iterations
            out[f"{tag}_{key}_samples"] = timer.samples
        out[f"{tag}_ee_replay_us"] = 1e6 * replay_cost(params, ff, run, max(n, 5))
        out[f"{tag}_ee_in_run_us"] = 1e6 * (
            out[f"{tag}_ee_controller_python_s"] / out[f"{tag}_ee_samples"]
            - out[f"{tag}_plain_controller_python_s"] / out[f"{tag}_plain_samples"])
    return out


def main(n: int = 3) -> dict:
    out = measure(n)
    if _jit.COMPILED:
        env = dict(os.environ, NUMBA_DISABLE_JIT="1")
        proc = subprocess.run([sys.executable, __file__, str(n), "--python"], env=env,
                              capture_output=True, text=True, check=True)
        python = json.loads(proc.stdout.splitlines()[-1])
        out.update({f"python_{k}": v for k, v in python.items()
                    if "_ee_" in k or k.endswith("plain_s")})
    for key, val in out.items():
        print(f"{key:36s} {val:.3f}" if isinstance(val, float) else f"{key:36s} {val}")
    path = Path(__file__).parent / "results" / "bench_ee_feedback.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("repeat", type=int, nargs="?", default=3, help="best of this many")
    parser.add_argument("--python", action="store_true",
                        help="only the plain and EE runs, one JSON line (the subprocess)")
    args = parser.parse_args()
    if args.python:
        print(json.dumps(measure(args.repeat, variants=False)))
    else:
        main(args.repeat)
