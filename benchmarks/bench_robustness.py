"""Robustness study speed: per-plant cost and the process backend against serial
(issue 13 target: at least 1.8x with 2 workers).

A reduced version of ``examples/robustness_line.toml`` (same perturbations, cases 1
and 4 on line-0.5 without curvature control, ``--samples`` plants each, no tornado)
runs serial and on 2 local processes. The feedforwards are computed before the clock
starts (they are once per model, not part of a sample's cost); each plant rebuilds its
reduced link, since stiffness, density and E mass change it.

Run:  python benchmarks/bench_robustness.py [--samples 6]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from lambda_exu.experiments.robustness import run_robustness

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "robustness_line.toml"


def spec(out: Path, samples: int):
    import tomllib

    data = tomllib.loads(EXAMPLE.read_text())
    data["robustness"].update(out=str(out), samples=samples, oat=0.0)
    data["grid"] = {"case": [1, 4]}
    data["base"]["curvature"] = "off"
    return data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=6)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        # warm-up: feedforwards into the disk cache, imports, the nominal reduced link
        run_robustness(spec(Path(tmp) / "warm", 1), backend="serial", progress=False)
        times, per_run = {}, {}
        for backend in ("serial", "processes"):
            t = time.perf_counter()
            res = run_robustness(spec(Path(tmp) / backend, args.samples),
                                 backend=backend, workers=2, progress=False)
            times[backend] = time.perf_counter() - t
            assert res.summary.failed == 0, res.summary
            info = json.loads(res.summary_json.read_text())
            per_run[backend] = info["run_wall_time_median"]
            runs = res.summary.done
    ratio = times["serial"] / times["processes"]
    print(f"{runs} runs (2 cases x {args.samples} plants + 2 nominal): serial "
          f"{times['serial']:.1f} s ({times['serial'] / runs:.2f} s per run), "
          f"2 processes {times['processes']:.1f} s: speed-up {ratio:.2f}x; median run "
          f"inside a worker {per_run['processes']:.2f} s (serial {per_run['serial']:.2f} s)")
    out = Path(__file__).parent / "results" / "bench_robustness.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"runs": runs, "times": times, "speedup": ratio,
                               "median_run": per_run,
                               "per_run_serial": times["serial"] / runs}, indent=2))


if __name__ == "__main__":
    main()
