"""End-effector feedback against a load nobody told the controllers about.

Line-0.5, case 1 (elastic feedforward, cascade with friction compensation and gain
scheduling), with a point load at the link's tip that neither the feedforward nor the
controllers know. Per load three runs: no curvature control, curvature LQR, and the
end-effector loop (``feedback="ee"``: a Kalman filter on the reduced flexible model
estimates E online from the quantised encoders and the strain-gauge bridge, and learns
the load mass; the loop corrects the mover references from the estimated E error).
Ideal E measurement, seed 0.

Prints a Markdown table and writes ``results/ee_feedback.png``: the E error of the
three runs at the heaviest load, the estimate's error and its NEES (whether the
filter's covariance is consistent with the error it makes).

Run:  python examples/ee_feedback_unknown_load.py [load ...]
      (loads in kg, default 0.2 0.4; about 10 s a load; the first run on a machine
      first compiles the estimator's kernels with numba, some 45 s without output)
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # a script that writes files, no window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import lambda_exu as lx  # noqa: E402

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
        try:
            run = lx.run_closed_loop(case=1, trajectory=TRAJECTORY, load=load, **kw)
        except lx.ControlError as err:  # e.g. the estimator diverged (1 kg and more)
            print(f"| {load:g} | {label} | {err} | | | | |")
            continue
        runs[load, label] = run
        m = run.metrics
        est = ("- | - | -" if m.estimate_nees is None else
               f"{m.estimate_e_rms * 1e6:.0f} | {m.estimate_nees:.1f} | "
               f"{m.estimate_mass_end:.2f}")
        print(f"| {load:g} | {label} | {m.e_max * 1e3:.2f} | "
              f"{m.end_overshoot * 1e3:.2f} | {est} |")
print("\nideal E measurement, seed 0 (the README's table: the camera, mean of three "
      "seeds); estimate rms over the motion; NEES: normalised estimation error "
      "squared of E, 2 when the covariance is consistent (chi-square, 2 degrees of "
      "freedom)")

# the heaviest load whose three runs all ran
complete = [load for load in LOADS if all((load, c) in runs for c in CONTROL)]
if not complete:
    sys.exit("no load ran all three controls: nothing to plot")
heaviest = max(complete)
t0, t1 = lx.get_trajectory(TRAJECTORY).window  # the motion
fig, (ax, bx, cx) = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
for a in (ax, bx, cx):
    a.axvspan(t0, t1, color="0.92")
for label in CONTROL:
    run = runs[heaviest, label]
    ax.plot(run.t, run.e * 1e3, label=label)
ax.set_ylabel("|E - E_d| [mm]")
ax.set_title(f"{TRAJECTORY}, unknown {heaviest:g} kg load")
ax.legend()
run = runs[heaviest, "end-effector feedback"]
est = run.estimate
E_true = run.result.E  # the plant's E, which the filter never sees
bx.plot(est.t, est.error(run.t, E_true) * 1e6)
bx.set_ylabel("|E_est - E| [um]")
bx.set_title("end-effector feedback: the estimate's error and its consistency")
# the NEES over 0.1 s windows: 2 on average where the covariance is consistent
win = max(1, round(0.1 / float(np.median(np.diff(est.t)))))  # samples in 0.1 s
nees = np.convolve(est.nees(run.t, E_true), np.ones(win) / win, mode="valid")
cx.plot(est.t[win - 1:], nees, label="NEES of E, mean over 0.1 s")
cx.axhline(2.0, color="k", ls="--", lw=1, label="2: consistent")
cx.set_ylim(0, max(6.0, 1.1 * nees[est.t[win - 1:] > est.t[0] + 0.1].max()))
cx.set_xlabel("t [s] (shaded: the motion)")
cx.legend()
out = Path("results") / "ee_feedback.png"
out.parent.mkdir(parents=True, exist_ok=True)
fig.tight_layout()
fig.savefig(out, dpi=120)
print(f"wrote {out}")
