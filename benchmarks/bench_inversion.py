"""Stable-inversion speed (issue 15 target: ellipse-2 under 0.5 s, line-0.5 under 0.8 s on
one core at tol 1e-8, the same solution to 1e-10 m).

For each reference trajectory: wall and CPU time of :func:`elastic_feedforward` (best
of ``--repeat``), collocation nodes, iterations, tail iterations and max residual, and
the cost of one right-hand-side evaluation and one Jacobian per node. With ``--base
DIR`` the same trajectories are also timed on another checkout of the package (e.g.
``git worktree add /tmp/base-inv a51f1a8``) in a persistent subprocess, interleaved
with the runs here so that both see the same machine load, and the ratios and the
largest differences of the solutions (mover positions s [m], elastic coordinates q_e)
are printed. line-0.5 is also compared with the stored reference of the tests (one
boundary-value problem over the whole post-actuation, every 10th sample).

Run:  taskset -c 0 python benchmarks/bench_inversion.py [--base /tmp/base-inv]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lambda_exu.inversion.elastic import InternalDynamics, elastic_feedforward
from lambda_exu.inversion.planar import PlanarModel
from lambda_exu.inversion.trajectories import TRAJECTORY_NAMES, get_trajectory
from lambda_exu.models.parameters import ManipulatorParameters

#: stored reference solutions of the tests, sampled every 10th output step
REFERENCES = {"line-0.5": Path(__file__).parents[1] / "tests" / "reference"
              / "elastic_line_0p5.npz"}

# the worker the base checkout runs: reads a trajectory name and an .npz path per line,
# answers with the wall and CPU times and leaves the solution in the .npz
_WORKER = r"""
import json, sys, time
import numpy as np
from lambda_exu.inversion.elastic import elastic_feedforward
from lambda_exu.inversion.planar import PlanarModel
from lambda_exu.models.parameters import ManipulatorParameters
params = ManipulatorParameters()
pm = PlanarModel.from_params(params)
for line in sys.stdin:
    name, out = line.split()
    c, p = time.perf_counter(), time.process_time()
    ff = elastic_feedforward(params, name, model=pm)
    wall, cpu = time.perf_counter() - c, time.process_time() - p
    np.savez(out, s=ff.s, q=ff.q_e)
    print(json.dumps({"wall": wall, "cpu": cpu}), flush=True)
"""


def per_node_costs(pm: PlanarModel) -> tuple[float, float]:
    """Seconds per node of one right-hand side and one Jacobian (10000 nodes)."""
    dyn = InternalDynamics(pm, get_trajectory("line-0.5"))
    t = np.linspace(0.9, 2.0, 10000)
    y = np.full((2 * pm.n, t.size), 1e-4)
    costs = []
    for fun in (dyn.rhs, dyn.node_jacobian):
        fun(t, y)
        best = np.inf
        for _ in range(5):
            c = time.perf_counter()
            fun(t, y)
            best = min(best, time.perf_counter() - c)
        costs.append(best / t.size)
    return costs[0], costs[1]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", help="checkout of the code to compare with")
    ap.add_argument("--repeat", type=int, default=5, help="repetitions, best taken")
    args = ap.parse_args(argv)
    params = ManipulatorParameters()
    pm = PlanarModel.from_params(params)
    rhs, jac = per_node_costs(pm)
    print(f"internal-dynamics right-hand side {rhs * 1e6:.2f} us per node, "
          f"Jacobian {jac * 1e6:.2f} us per node ({jac / rhs:.1f} right-hand sides)")
    worker = None
    tmp = tempfile.TemporaryDirectory()
    if args.base:
        env = dict(os.environ, PYTHONPATH=str(Path(args.base).resolve()))
        worker = subprocess.Popen([sys.executable, "-c", _WORKER], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True, env=env,
                                  cwd=tmp.name)

    def base_run(name: str) -> tuple[np.ndarray, dict]:
        out = str(Path(tmp.name) / f"{name}.npz")
        worker.stdin.write(f"{name} {out}\n")
        worker.stdin.flush()
        answer = json.loads(worker.stdout.readline())
        return np.array([answer["wall"], answer["cpu"]]), dict(np.load(out))

    rows = {}
    for name in TRAJECTORY_NAMES:
        elastic_feedforward(params, name, model=pm)  # warm-up: imports, caches
        if worker:
            base_run(name)
        # best wall and best CPU time: on a shared machine the CPU time of the process
        # is the steadier figure
        best, best_base = np.full(2, np.inf), np.full(2, np.inf)
        for _ in range(args.repeat):
            c, p = time.perf_counter(), time.process_time()
            ff = elastic_feedforward(params, name, model=pm)
            best = np.minimum(best, [time.perf_counter() - c, time.process_time() - p])
            if worker:
                times, ref = base_run(name)
                best_base = np.minimum(best_base, times)
        bvp = ff.meta["bvp"]
        row = dict(bvp, total_s=best[0], cpu_s=best[1])
        line = (f"{name:10s} {best[0]:6.3f} s (CPU {best[1]:6.3f} s), {bvp['nodes']} nodes, "
                f"{bvp['iterations']} iterations, {bvp['tail_iterations']} tail "
                f"iterations, max residual {bvp['max_residual']:.2e}")
        if worker:
            ratio = best / best_base
            row.update(base_s=best_base[0], base_cpu_s=best_base[1], ratio=ratio[0],
                       cpu_ratio=ratio[1], ds=float(np.abs(ff.s - ref["s"]).max()),
                       dq=float(np.abs(ff.q_e - ref["q"]).max()))
            line += (f"\n{'':10s} base {best_base[0]:6.3f} s (CPU {best_base[1]:6.3f} s), "
                     f"ratio {ratio[0]:.2f} (CPU {ratio[1]:.2f}); same solution: "
                     f"|ds| {row['ds']:.1e} m, |dq_e| {row['dq']:.1e}")
        stored = REFERENCES.get(name)
        if stored is not None and stored.exists():
            ref = np.load(stored)
            row["ds_stored"] = float(np.abs(ff.s[::10] - ref["s"]).max())
            line += f"; stored reference |ds| {row['ds_stored']:.1e} m"
        print(line, flush=True)
        rows[name] = row
    if worker:
        worker.stdin.close()
        worker.wait()
    tmp.cleanup()
    out = Path(__file__).parent / "results" / "bench_inversion.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"rhs_s_per_node": rhs, "jacobian_s_per_node": jac,
                               "repeat": args.repeat, "base": args.base, "rows": rows},
                              indent=2))


if __name__ == "__main__":
    main()
