"""Cost of one closed-loop step against the model's floor (issue 15), so that the next
regression is visible.

Case 1 on ellipse-2, 4.5 s simulated, 1 ms steps, one core, feedforward computed
beforehand. For each run: CPU time of the whole ``run_closed_loop`` call (model build,
integration, metrics), steps per second and real-time factor of the integration,
Newton iterations and Jacobians per step (Exudyn's solver counters) and the share of
the solver time spent in Python (pre-step user function, timed from inside).

- closed loop: ``run_closed_loop(case=1, trajectory="ellipse-2")``, the drive cascades in the
  pre-step user function, rail friction as a symbolic connector;
- the same with curvature LQR;
- the floor: the same flexible model with the movers prescribed along the same
  feedforward by the drive constraints, whose offsets are an ``exudyn.symbolic`` user
  function (a binary IfThenElse tree over the 1 ms table with linear interpolation,
  evaluated in C++), no pre-step user function, no friction connector and no other
  Python during the integration; same markers, sensors, solver settings and step. It
  is what Exudyn needs for this model and motion; the closed loop adds the
  controller (Python), the friction connectors and the Newton iterations they cause.

``--baseline DIR`` also times the same closed-loop runs with the code in DIR (e.g. a
``git worktree add /tmp/base a51f1a8`` checkout) in a subprocess after this code's runs, best of ``--repeat`` each. ``--ablation`` adds one line per change of the
formulation (joint markers, linear solver, friction function, Newton tolerance), with
time and E against the previous formulation and against a 0.1 ms, tolerance 1e-10
reference run (quantisation off: with it on, round-off flips encoder counts and E
moves by about a micron whatever changed). The compiled Exudyn module is chosen with
``LAMBDA_EXU_EXUDYN`` (``fast`` or ``normal``); ``--modules`` runs both in
subprocesses.

Run:  taskset -c 0 python benchmarks/bench_step.py [--baseline /tmp/base] [--ablation]
      [--modules] [--repeat 5] [--json]
(writes benchmarks/results/bench_step.json)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lambda_exu.exudyn_module import exu, loaded_module
from lambda_exu.controllers.cases import get_case
from lambda_exu.controllers.closed_loop import CascadePair, run_closed_loop
from lambda_exu.inversion.cache import cached_feedforward
from lambda_exu.inversion.trajectories import get_trajectory
from lambda_exu.models.assembly import build_model
from lambda_exu.models.parameters import ManipulatorParameters
from lambda_exu.models.simulation import integrate

TRAJECTORY = "ellipse-2"
STEP = 1e-3

#: a persistent baseline process: one closed-loop run per request line ("closed" or
#: "lqr"), answering with the CPU time of the whole simulate call
_BASELINE = """
import sys, time
from lambda_exu.controllers.closed_loop import cached_feedforward, simulate
from lambda_exu.models.parameters import ManipulatorParameters
p = ManipulatorParameters()
ff = cached_feedforward(p, {traj!r}, "elastic", {step!r})
simulate(1, {traj!r}, params=p, feedforward=ff, curvature="lqr")  # warm caches
import lambda_exu
print("ready", lambda_exu.__file__, flush=True)
for line in sys.stdin:
    kw = {{"curvature": "lqr"}} if line.strip() == "lqr" else {{}}
    t = time.process_time()
    simulate(1, {traj!r}, params=p, feedforward=ff, **kw)
    print(time.process_time() - t, flush=True)
"""


class Timers:
    """CPU time of every ``SolveDynamic`` and wall time inside pre-step user functions
    while active (patches two ``MainSystem`` methods; the C++ -> Python dispatch of a
    pre-step call, about a microsecond, is not counted as Python)."""

    def __init__(self) -> None:
        self.python = 0.0
        self.solve_cpu = 0.0
        self.solve_wall = 0.0

    @contextlib.contextmanager
    def active(self):
        ms = exu.MainSystem
        set_pre, solve = ms.SetPreStepUserFunction, ms.SolveDynamic

        def set_timed(mbs, fn):
            def timed(mbs_, t):
                t0 = time.perf_counter()
                try:
                    return fn(mbs_, t)
                finally:
                    self.python += time.perf_counter() - t0
            return set_pre(mbs, timed)

        def solve_timed(mbs, *args, **kw):
            c, w = time.process_time(), time.perf_counter()
            try:
                return solve(mbs, *args, **kw)
            finally:
                self.solve_cpu += time.process_time() - c
                self.solve_wall += time.perf_counter() - w
        ms.SetPreStepUserFunction, ms.SolveDynamic = set_timed, solve_timed
        try:
            yield self
        finally:
            ms.SetPreStepUserFunction, ms.SolveDynamic = set_pre, solve


def _row(name: str, cpu: float, timers: Timers, solver, t_span: float) -> dict:
    integration = timers.solve_cpu
    return {"name": name, "cpu_s": cpu, "integration_cpu_s": integration,
            "steps": solver.steps, "steps_per_s": solver.steps / integration,
            "real_time_factor": t_span / integration,
            "iterations_per_step": solver.iterations_per_step,
            "jacobians_per_step": solver.jacobians_per_step,
            "python_share": timers.python / timers.solve_wall}


def closed_loop(params, ff, **kw) -> dict:
    """One closed-loop run: CPU time of the whole call and of the integration."""
    timers = Timers()
    with timers.active():
        t = time.process_time()
        run = run_closed_loop(case=1, trajectory=TRAJECTORY, params=params,
                              feedforward=ff, **kw)
        cpu = time.process_time() - t
    name = "closed loop" + (f", curvature {kw['curvature']}" if kw else "")
    return _row(name, cpu, timers, run.result.solver, get_trajectory(TRAJECTORY).t_end)


def best(rows: list[dict]) -> dict:
    return min(rows, key=lambda r: r["integration_cpu_s"])


def _symbolic_table(mbs, constraint, t: np.ndarray, y: np.ndarray):
    """Offset user function y(t) of a CoordinateConstraint: np.interp on the table,
    recorded as a binary IfThenElse tree (a symbolic Vector takes no symbolic index)."""
    from exudyn.advancedUtilities import CreateSymbolicUserFunction

    esym = exu.symbolic
    t, y = t.tolist(), y.tolist()

    def tree(x, lo, hi):
        if hi - lo == 1:
            slope = (y[hi] - y[lo]) / (t[hi] - t[lo])
            return y[lo] + slope * (x - t[lo])
        mid = (lo + hi) // 2
        return esym.IfThenElse(x < t[mid], tree(x, lo, mid), tree(x, mid, hi))

    def offset(mbs, t_, itemNumber, lOffset):
        return tree(t_, 0, len(t) - 1)

    return CreateSymbolicUserFunction(mbs, offset, "offsetUserFunction", constraint)


def floor(params, ff) -> dict:
    """One run of the no-Python floor (module docstring)."""
    t_end = get_trajectory(TRAJECTORY).t_end
    timers = Timers()
    with timers.active():
        t = time.process_time()
        model = build_model(params, s0=(float(ff.s[0, 0]), float(ff.s[0, 1])))
        keep = []  # the expression trees must outlive the integration
        for c, sign, k in zip(model.mover_constraints, (-1.0, 1.0), (0, 1)):
            uf = _symbolic_table(model.mbs, c, ff.t, sign * ff.s[:, k])
            model.mbs.SetObjectParameter(c, "offsetUserFunction", uf)
            keep.append(uf)
        res = integrate(model, t_end, STEP)
        cpu = time.process_time() - t
    return _row("floor (movers prescribed in C++, no friction)", cpu, timers, res.solver,
                t_end)


def _manual_closed_loop(params, ff, quantise: bool, step: float, build_kw: dict,
                        solver_kw: dict):
    ctrl = CascadePair(params, get_case(1), ff, STEP, quantise)
    model = build_model(params, s0=(float(ff.s[0, 0]), float(ff.s[0, 1])),
                        actuation="force", controller=ctrl, friction=params.friction,
                        **build_kw)
    return integrate(model, get_trajectory(TRAJECTORY).t_end, step, **solver_kw)


#: the formulation before issue 15, then each change in turn
ABLATION = (
    ("previous: 15-node rigid markers, sparse, Python friction, tol 1e-8",
     dict(joint_markers="section", friction_function="python"),
     dict(linear_solver="sparse", newton_tolerance=1e-8)),
    ("+ centre-node position markers", dict(friction_function="python"),
     dict(linear_solver="sparse", newton_tolerance=1e-8)),
    ("+ Exudyn's dense LU", dict(friction_function="python"),
     dict(linear_solver="exudyn-dense", newton_tolerance=1e-8)),
    ("+ Eigen's dense LU", dict(friction_function="python"),
     dict(newton_tolerance=1e-8)),
    ("+ symbolic friction (default)", {}, dict(newton_tolerance=1e-8)),
    ("+ Newton tolerance 1e-6", {}, dict(newton_tolerance=1e-6)),
    ("+ Newton tolerance 1e-4", {}, dict(newton_tolerance=1e-4)),
)


def ablation(params, ff, repeat: int) -> list[dict]:
    """One row per change: time, iterations, E against the previous formulation and
    against a 0.1 ms / 1e-10 reference (quantisation off and on)."""
    rows = []
    for quantise in (False, True):
        ref = _manual_closed_loop(params, ff, quantise, STEP / 10, {},
                                  dict(newton_tolerance=1e-10))
        previous = None
        for name, build_kw, solver_kw in ABLATION:
            fastest, res = float("inf"), None
            for _ in range(repeat):
                timers = Timers()
                with timers.active():
                    res = _manual_closed_loop(params, ff, quantise, STEP, build_kw,
                                              solver_kw)
                fastest = min(fastest, timers.solve_cpu)
            previous = res if previous is None else previous
            E_ref = np.column_stack([np.interp(res.t, ref.t, ref.E[:, k]) for k in (0, 1)])
            E_prev = np.column_stack([np.interp(res.t, previous.t, previous.E[:, k])
                                      for k in (0, 1)])
            rows.append({"name": name, "quantise": quantise, "integration_cpu_s": fastest,
                         "steps_per_s": res.solver.steps / fastest,
                         "iterations_per_step": res.solver.iterations_per_step,
                         "jacobians_per_step": res.solver.jacobians_per_step,
                         "dE_previous_m": float(np.abs(res.E - E_prev).max()),
                         "E_error_m": float(np.abs(res.E - E_ref).max())})
    return rows


def measure(repeat: int, with_ablation: bool, baseline: str | None = None) -> dict:
    """Best of ``repeat`` of each run, the runs interleaved (and with the baseline's,
    if given) so that a change of the machine's load hits all of them alike."""
    params = ManipulatorParameters()
    ff = cached_feedforward(params, TRAJECTORY, "elastic", STEP)
    run_closed_loop(case=1, trajectory=TRAJECTORY, params=params, feedforward=ff,
                    curvature="lqr")  # warm caches
    base = None
    if baseline:
        code = _BASELINE.format(traj=TRAJECTORY, step=STEP)
        env = dict(os.environ, PYTHONPATH=str(Path(baseline).resolve()))
        # cwd: "python -c" puts the working directory first on sys.path
        base = subprocess.Popen([sys.executable, "-c", code], env=env, text=True,
                                cwd=baseline, stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE)
        ready = base.stdout.readline().split()
        root = Path(baseline).resolve()
        if not ready or ready[0] != "ready" or root not in Path(ready[1]).resolve().parents:
            raise RuntimeError(f"the baseline in {baseline} did not start: {ready}")

    def base_run(kind: str) -> float:
        base.stdin.write(kind + "\n")
        base.stdin.flush()
        return float(base.stdout.readline())

    runs = {"closed": [], "lqr": [], "floor": [], "base closed": [], "base lqr": []}
    try:
        for _ in range(repeat):
            runs["closed"].append(closed_loop(params, ff))
            if base is not None:
                runs["base closed"].append(base_run("closed"))
            runs["lqr"].append(closed_loop(params, ff, curvature="lqr"))
            if base is not None:
                runs["base lqr"].append(base_run("lqr"))
            runs["floor"].append(floor(params, ff))
    finally:
        if base is not None:
            base.stdin.close()
            base.wait()
    out = {"module": loaded_module(), "exudyn": exu.__version__, "repeat": repeat,
           "rows": [best(runs["closed"]), best(runs["lqr"]), best(runs["floor"])]}
    if base is not None:
        closed, lqr = out["rows"][0]["cpu_s"], out["rows"][1]["cpu_s"]
        b, bl = min(runs["base closed"]), min(runs["base lqr"])
        out["baseline"] = {"path": baseline, "closed_cpu_s": b, "lqr_cpu_s": bl,
                           "speedup": b / closed, "speedup_lqr": bl / lqr}
    if with_ablation:
        out["ablation"] = ablation(params, ff, max(1, repeat // 2))
    return out


def _subprocess(code_or_args: list[str], env_extra: dict) -> dict:
    env = dict(os.environ, **env_extra)
    done = subprocess.run([sys.executable, *code_or_args], env=env, check=True,
                          capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _print(out: dict) -> None:
    print(f"Exudyn {out['exudyn']}, {out['module']} module; {TRAJECTORY}, "
          f"{get_trajectory(TRAJECTORY).t_end:.1f} s, {STEP * 1e3:g} ms steps; CPU "
          f"times, best of {out['repeat']}")
    for r in out["rows"]:
        print(f"  {r['name']:46s} {r['cpu_s']:.3f} s, integration "
              f"{r['integration_cpu_s']:.3f} s: {r['steps_per_s']:6.0f} steps/s "
              f"({r['real_time_factor']:4.1f}x real time), {r['iterations_per_step']:.2f} "
              f"it/step, {r['jacobians_per_step']:.2f} jac/step, Python "
              f"{100 * r['python_share']:4.1f} %")
    cl, lqr, fl = out["rows"]
    print(f"  closed loop at {100 * cl['steps_per_s'] / fl['steps_per_s']:.0f} % of the "
          f"floor's steps/s; curvature LQR {lqr['cpu_s'] / cl['cpu_s']:.2f}x the run "
          "without")
    if "baseline" in out:
        b = out["baseline"]
        print(f"  baseline {b['path']}: closed loop {b['closed_cpu_s']:.3f} s, with LQR "
              f"{b['lqr_cpu_s']:.3f} s: this code {b['speedup']:.2f}x / "
              f"{b['speedup_lqr']:.2f}x faster")
    for r in out.get("ablation", []):
        print(f"  [quantise {'on ' if r['quantise'] else 'off'}] {r['name']:62s} "
              f"integration {r['integration_cpu_s']:.3f} s {r['steps_per_s']:6.0f} steps/s "
              f"{r['iterations_per_step']:.2f} it/step  E vs previous "
              f"{r['dE_previous_m']:.2g} m, vs 0.1 ms ref {r['E_error_m']:.2g} m")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", help="source tree of the code to compare with")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--ablation", action="store_true")
    ap.add_argument("--modules", action="store_true",
                    help="also run with the other compiled Exudyn module")
    ap.add_argument("--json", action="store_true", help="print JSON only")
    a = ap.parse_args(argv)
    out = measure(a.repeat, a.ablation, a.baseline)
    if a.modules:
        other = "normal" if out["module"] == "fast" else "fast"
        out["other_module"] = _subprocess([__file__, "--json", "--repeat", str(a.repeat)],
                                          {"LAMBDA_EXU_EXUDYN": other})
    if a.json:
        print(json.dumps(out))
        return 0
    _print(out)
    if "other_module" in out:
        print("other module:")
        _print(out["other_module"])
    path = Path(__file__).parent / "results" / "bench_step.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
