"""Animation of a 4.5 s run (issue 17 target: under 20 s) and where the time goes.

Run:  taskset -c 0 python benchmarks/bench_animation.py

Times, best of 3 in one process: the GIF of the whole ellipse-2 run at 25 frames/s
(113 frames, the default; static parts drawn once, moving artists blitted), the same
frames rendered without writing (raster only), one still snapshot, and once the naive
route through matplotlib's ``FuncAnimation.save`` (a full redraw per frame) for the
ratio. The run itself (rigid feedforward, no BVP) is not timed.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import matplotlib.pyplot as plt
from matplotlib import animation

from lambda_exu.controllers.closed_loop import run_closed_loop
from lambda_exu.visual import mechanism as mech


def _best(fn, n=3) -> float:
    best = float("inf")
    for _ in range(n):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main():
    run = run_closed_loop(case=4, trajectory="ellipse-2")
    rec = mech.RunRecord.from_run(run)
    idx = mech.frame_indices(rec.t, mech.DEFAULT_FPS)
    tmp = Path(tempfile.mkdtemp(prefix="bench-animation-"))
    mech.animate_run(rec, tmp / "warm.gif")  # imports, fonts, the reduced link's axis

    def raster():
        fig, drawing = mech._figure(rec, "auto", True, (8.6, 5.0))
        fig.set_dpi(80)
        for _ in mech._render_frames(fig, drawing, idx):
            pass
        plt.close(fig)

    def naive():
        fig, drawing = mech._figure(rec, "auto", True, (8.6, 5.0))
        anim = animation.FuncAnimation(fig, lambda i: drawing.update(int(idx[i])),
                                       frames=idx.size)
        anim.save(tmp / "naive.gif", writer=animation.PillowWriter(fps=mech.DEFAULT_FPS),
                  dpi=80)
        plt.close(fig)

    res = {"run_s": float(rec.t[-1]), "frames": int(idx.size),
           "gif_s": _best(lambda: mech.animate_run(rec, tmp / "a.gif")),
           "raster_only_s": _best(raster),
           "snapshot_s": _best(lambda: mech.snapshot(rec, 2.0, tmp / "s.png",
                                                     error_panel=True)),
           "naive_funcanimation_s": _best(naive, n=1)}
    res["gif_bytes"] = (tmp / "a.gif").stat().st_size
    print(f"{res['run_s']:.1f} s run, {res['frames']} frames at {mech.DEFAULT_FPS} fps:")
    per_frame = res["gif_s"] / res["frames"] * 1e3
    print(f"  GIF {res['gif_s']:.2f} s ({per_frame:.1f} ms/frame, "
          f"{res['gif_bytes'] / 1e3:.0f} kB); rendering alone {res['raster_only_s']:.2f} s")
    print(f"  snapshot PNG {res['snapshot_s']:.2f} s")
    naive = res["naive_funcanimation_s"]
    print(f"  FuncAnimation.save (full redraw per frame) {naive:.1f} s = "
          f"{naive / res['gif_s']:.1f}x the blitted GIF")
    out = Path(__file__).parent / "results" / "bench_animation.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
