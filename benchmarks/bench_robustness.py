"""Robustness study speed: per-plant cost and the process backend against serial
(issue 13 target: at least 1.8x with 2 workers).

A reduced version of ``examples/robustness_line.toml`` (same perturbations, cases 1
and 4 on line-0.5 without curvature control, ``--samples`` plants each, no tornado)
runs serial and on 2 local processes. The feedforwards are computed before the clock
starts (they are once per model, not part of a sample's cost); each plant rebuilds its
reduced link, since stiffness, density and E mass change it.

The clock includes the study's tables and plots (about 1 s, serial in both).

Run:  python benchmarks/bench_robustness.py [--samples 16] [--repeat 3]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import tempfile
import time
from pathlib import Path

from lambda_exu.experiments.robustness import run_robustness, run_sample

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "robustness_line.toml"


def spec(out: Path, samples: int, seed: int):
    import tomllib

    data = tomllib.loads(EXAMPLE.read_text())
    data["robustness"].update(out=str(out), samples=samples, oat=0.0, seed=seed)
    data["grid"] = {"case": [1, 4]}
    data["base"]["curvature"] = "off"
    return data


def timed_sample(settings: dict) -> dict:
    """:func:`run_sample` plus the worker's pid and the run's CPU time [s]."""
    t = time.process_time()
    out = run_sample(settings)
    return {**out, "cpu_time": time.process_time() - t, "pid": os.getpid()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=3, help="best of this many")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        # warm-up: feedforwards into the disk cache, imports, the nominal reduced link
        run_robustness(spec(Path(tmp) / "warm", 1, 0), backend="serial", progress=False)
        times: dict[str, float] = {}
        cpu: dict[str, dict[str, float]] = {}
        # other plants for every timed run (distinct seeds): forked workers would
        # otherwise inherit an earlier run's reduced links of the very same plants
        seed = 0
        for _ in range(args.repeat):
            for backend in ("serial", "processes"):
                seed += 1
                t = time.perf_counter()
                res = run_robustness(spec(Path(tmp) / f"{backend}{seed}", args.samples,
                                          seed), backend=backend, workers=2,
                                     progress=False, runner=timed_sample)
                wall = time.perf_counter() - t
                assert res.summary.failed == 0, res.summary
                if wall < times.get(backend, float("inf")):  # best of the repetitions
                    times[backend] = wall
                    with open(res.samples_csv) as f:
                        rows = list(csv.DictReader(f))
                    per_worker: dict[str, float] = {}
                    for r in rows:
                        per_worker[r["pid"]] = (per_worker.get(r["pid"], 0.0)
                                                + float(r["cpu_time"]))
                    cpu[backend] = per_worker
                runs = res.summary.done
    ratio = times["serial"] / times["processes"]
    serial_cpu = sum(cpu["serial"].values())
    # without other load each worker's wall time is its CPU time: the speed-up a quiet
    # machine gives is the serial CPU over the busier worker's CPU
    cpu_ratio = serial_cpu / max(cpu["processes"].values())
    print(f"{runs} runs (2 cases x {args.samples} plants + 2 nominal), best of "
          f"{args.repeat}: serial "
          f"{times['serial']:.1f} s ({times['serial'] / runs:.2f} s per run), "
          f"2 processes {times['processes']:.1f} s: wall speed-up {ratio:.2f}x at load "
          f"{os.getloadavg()[0]:.1f}; CPU: serial {serial_cpu:.1f} s, workers "
          f"{', '.join(f'{v:.1f}' for v in cpu['processes'].values())} s: "
          f"speed-up without other load {cpu_ratio:.2f}x")
    out = Path(__file__).parent / "results" / "bench_robustness.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"runs": runs, "times": times, "speedup": ratio,
                               "cpu": cpu, "cpu_speedup": cpu_ratio,
                               "per_run_serial": times["serial"] / runs}, indent=2))


if __name__ == "__main__":
    main()
