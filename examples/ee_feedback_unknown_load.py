"""End-effector feedback against a load nobody told the controllers about.

Line-0.5, case 1 (elastic feedforward, cascade with friction compensation and gain
scheduling), with a point load at the link's tip that neither the feedforward nor the
controllers know. Per load three runs: no curvature control, curvature LQR, and the
end-effector loop (``feedback="ee"``: a Kalman filter on the reduced flexible model
estimates E online from the quantised encoders and the strain-gauge bridge, and learns
the load mass; the loop corrects the mover references from the estimated E error).
Ideal E measurement, seed 0.

Prints a Markdown table and writes ``results/ee_feedback.png``: the E error of the
three runs at the heaviest load, and the estimate's error against its 3-sigma bound.

Run:  python examples/ee_feedback_unknown_load.py [load ...]
      (loads in kg, default 0.2 0.4; about 10 s a load once the kernels are compiled)
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # noqa: E402  (a script that writes files, no window)
import matplotlib.pyplot as plt
import numpy as np

import lambda_exu as lx

TRAJECTORY = "line-0.5"
LOADS = [float(a) for a in sys.argv[1:]] or [0.2, 0.4]
CONTROL = {"no curvature control": {}, "curvature LQR": {"curvature": "lqr"},
           "end-effector feedback": {"feedback": "ee"}}

print("| load [kg] | control | e_max [mm] | end overshoot [mm] | estimate rms [um] | "
      "mean NEES | load estimate [kg] |")
print("|---|---|---|---|---|---|---|")
runs = {}
for load in LOADS:
    for label, kw in CONTROL.items():
        run = lx.run_closed_loop(case=1, trajectory=TRAJECTORY, load=load, **kw)
        runs[load, label] = run
        m = run.metrics
        est = ("-" if m.estimate_e_rms is None else
               f"{m.estimate_e_rms * 1e6:.0f} | {m.estimate_nees:.1f} | "
               f"{m.estimate_mass_end:.2f}")
        print(f"| {load:g} | {label} | {m.e_max * 1e3:.2f} | "
              f"{m.end_overshoot * 1e3:.2f} | " + (est if est != "-" else "- | - | -")
              + " |")
print("\nNEES: normalised estimation error squared of E, 2 when the covariance is "
      "consistent (chi-square, 2 degrees of freedom)")

heaviest = max(LOADS)
t0, t1 = lx.get_trajectory(TRAJECTORY).window  # the motion
fig, (ax, bx) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
for a in (ax, bx):
    a.axvspan(t0, t1, color="0.92")
for label in CONTROL:
    run = runs[heaviest, label]
    ax.plot(run.t, run.e * 1e3, label=label)
ax.set_ylabel("|E - E_d| [mm]")
ax.set_title(f"{TRAJECTORY}, unknown {heaviest:g} kg load")
ax.legend()
run = runs[heaviest, "end-effector feedback"]
est = run.estimate
err = est.error(run.t, run.result.E)
# 3 sigma of the covariance's larger principal axis
sigma = np.sqrt(np.linalg.eigvalsh(est.P_E)[:, -1])
bx.plot(est.t, err * 1e6, label="|E_est - E|")
bx.plot(est.t, 3 * sigma * 1e6, "--", label="3 sigma (larger axis)")
# the filter starts from the model's rest pose with a wide covariance: leave out its
# first 0.1 s from the scale
bx.set_ylim(0, 1.2 * 3e6 * sigma[est.t > est.t[0] + 0.1].max())
bx.set_xlabel("t [s] (shaded: the motion)")
bx.set_ylabel("[um]")
bx.legend()
out = Path("results") / "ee_feedback.png"
out.parent.mkdir(parents=True, exist_ok=True)
fig.tight_layout()
fig.savefig(out, dpi=120)
print(f"wrote {out}")
