"""How the drift high-pass of the curvature controller trades end error against return time.

Line-0.5, case 1, with the 0.4 kg load that neither the feedforward nor the controller
knows. For each corner the LQR is matched again to the P controller's largest mover
correction (the paper's rule), so both controllers are compared at the same correction.

Run:  python examples/curvature_high_pass.py   (30-60 s; prints a Markdown table)
"""

import numpy as np

from lambda_exu.controllers.closed_loop import run_closed_loop
from lambda_exu.controllers.tuning import match_lqr_corrections
from lambda_exu.inversion.trajectories import get_trajectory

TRAJECTORY, LOAD = "line-0.5", 0.4
CORNERS = (0.1, 0.15, 0.2, 0.3, 0.5)  # [Hz]
BACK = 2e-3  # E counts as back on its end point within this distance [m]
T_END = 6.0  # long enough for the slowest return [s]

t1 = get_trajectory(TRAJECTORY).window[1]


def row(label, run):
    t, e = run.t, run.e
    away = (t > t1) & (e > BACK)
    back = f"{t[away][-1] - t1:.2f} s" if away.any() else "0"
    if away.any() and t[away][-1] >= T_END - 0.01:
        back = f"> {T_END - t1:.1f} s"
    m = run.metrics
    settling = f"{m.curvature_settling_time:.2f} s"
    if not m.curvature_settled:
        settling = "> " + settling
    print(f"| {label} | {m.e_max * 1e3:.1f} | {m.end_overshoot * 1e3:.1f} | "
          f"{settling} | {back} | "
          f"{max(m.max_correction) * 1e3:.1f} |")


print("| curvature control | e_max [mm] | end overshoot [mm] | curvature settling | "
      f"E back within {BACK * 1e3:g} mm | largest correction [mm] |")
print("|---|---|---|---|---|---|")
row("off", run_closed_loop(case=1, trajectory=TRAJECTORY, load=LOAD, t_end=T_END))
for f in CORNERS:
    match = match_lqr_corrections(trajectory=TRAJECTORY, load=LOAD, high_pass=f,
                                  t_end=T_END)
    for cc in ("p", "lqr"):
        lqr = {"aggressiveness": match.aggressiveness} if cc == "lqr" else {}
        run = run_closed_loop(case=1, trajectory=TRAJECTORY, load=LOAD, curvature=cc,
                              high_pass=f, t_end=T_END, **lqr)
        row(f"{cc.upper()}, {f:g} Hz" + (f" (aggr. {match.aggressiveness:.2f})"
                                          if cc == "lqr" else ""), run)
print(f"\nideal E measurement; end overshoot: largest error in [t1, t1 + 0.5 s]; "
      f"{np.size(CORNERS)} corners")
