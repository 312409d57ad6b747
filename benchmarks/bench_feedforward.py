"""Rigid feedforward speed (issue 3 target: any reference trajectory on a 1 ms grid in
under 50 ms). The FE mass properties are cached after the first call, which is timed
separately.

Run:  python benchmarks/bench_feedforward.py
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from lambda_exu.inversion.rigid import rigid_feedforward
from lambda_exu.inversion.trajectories import TRAJECTORY_NAMES
from lambda_exu.models.parameters import ManipulatorParameters


def main():
    params = ManipulatorParameters()
    t = time.perf_counter()
    rigid_feedforward(params, "line-0.5")
    first = time.perf_counter() - t
    rows = {}
    for name in TRAJECTORY_NAMES:
        best = min(_timed(params, name) for _ in range(10))
        rows[name] = best
        print(f"{name:10s} rigid feedforward, 1 ms grid: {best * 1e3:6.2f} ms")
    print(f"first call incl. FE mass properties: {first * 1e3:.1f} ms")
    out = Path(__file__).parent / "results" / "bench_feedforward.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"rigid_s": rows, "first_call_s": first}, indent=2))


def _timed(params, name):
    t = time.perf_counter()
    rigid_feedforward(params, name)
    return time.perf_counter() - t


if __name__ == "__main__":
    main()
