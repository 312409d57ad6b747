"""Sweep speed-up with two local worker processes (issue 8 target: at least 1.8x).

Eight closed-loop cases (case 4, line-2, loads 0-0.35 kg) serial and with the process
backend; caches are warm (the feedforward is on disk), so the ratio measures the
parallel execution.

Run:  python benchmarks/bench_sweep.py
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from lambda_exu.experiments.sweep import run_sweep


def spec(out):
    return {"sweep": {"out": str(out)}, "base": {"case": 4, "trajectory": "line-2"},
            "grid": {"load": [0.05 * k for k in range(8)]}}


def main():
    with tempfile.TemporaryDirectory() as tmp:
        run_sweep(spec(Path(tmp) / "warm"), progress=False, backend="serial")
        times = {}
        for backend in ("serial", "processes"):
            t = time.perf_counter()
            s = run_sweep(spec(Path(tmp) / backend), backend=backend, workers=2,
                          progress=False)
            times[backend] = time.perf_counter() - t
            assert s.done == 8
    ratio = times["serial"] / times["processes"]
    print(f"serial {times['serial']:.1f} s, 2 processes {times['processes']:.1f} s: "
          f"speed-up {ratio:.2f}x")
    out = Path(__file__).parent / "results" / "bench_sweep.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(dict(times, speedup=ratio), indent=2))


if __name__ == "__main__":
    main()
