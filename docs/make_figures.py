"""Regenerate the images under docs/images/ that the README shows.

Run:  python docs/make_figures.py      (about 15 s from a warm feedforward cache; the
      first run also computes the elastic feedforward of line-0.5, a few seconds)

Writes headline.png (the demo's figure: line-0.5, elastic vs rigid feedforward),
animation_frame.png (one frame of the mechanism animation of the rigid-feedforward
run, where the link is bent most) and workspace.png. Each stays below 200 kB.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from lambda_exu.controllers.closed_loop import run_closed_loop
from lambda_exu.inversion.cache import cached_feedforward
from lambda_exu.experiments.demo import headline_figure
from lambda_exu.models.parameters import ManipulatorParameters
from lambda_exu.visual.geometry import magnified_axis, mechanism_frames
from lambda_exu.visual.mechanism import RunRecord, snapshot
from lambda_exu.visual.workspace import plot_workspace

OUT = Path(__file__).resolve().parent / "images"
#: largest file the README may embed [bytes]
MAX_BYTES = 200_000


def most_bent(run) -> float:
    """Time [s] of the largest deviation of the long link's axis from its chord."""
    rec = RunRecord.from_run(run)
    fr = mechanism_frames(rec.params, rec.t, rec.s, rec.E, rec.q_modal)
    dev = np.abs(magnified_axis(fr, rec.params.long_link.joint_position, 2.0) - fr.axis)
    return float(rec.t[np.argmax(dev.max(axis=(1, 2)))])


def main() -> None:
    params = ManipulatorParameters()
    t0 = time.perf_counter()
    runs = {case: run_closed_loop(case=case, trajectory="line-0.5", params=params,
                                  feedforward=cached_feedforward(params, "line-0.5",
                                                                 model))
            for case, model in ((1, "elastic"), (4, "rigid"))}
    print(f"runs: {time.perf_counter() - t0:.1f} s")
    files = [headline_figure(runs[1], runs[4], OUT / "headline.png"),
             snapshot(runs[4], most_bent(runs[4]), OUT / "animation_frame.png",
                      error_panel=True, dpi=90),
             plot_workspace(params, OUT / "workspace.png")]
    for f in files:
        size = f.stat().st_size
        print(f"{f.relative_to(OUT.parent.parent)}: {size / 1e3:.0f} kB")
        if size > MAX_BYTES:
            raise SystemExit(f"{f} is {size} bytes, more than {MAX_BYTES}: lower its dpi")


if __name__ == "__main__":
    main()
