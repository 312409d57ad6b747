"""A path and a drive-control case of your own: feedforward, closed loop, save and load.

A quarter arc of 0.1 m radius in 0.8 s, followed with the elastic feedforward under the
Table 1 cascade and under stiffer gains of your own; the first run is saved, loaded
back and drawn at the motion's middle.

Run:  python examples/own_path_and_case.py   (some 5-10 s; writes results/own_path/)
"""

import numpy as np

import lambda_exu as lx
from lambda_exu.visual.mechanism import snapshot

CENTRE, RADIUS = np.array([-0.65, -0.5]), 0.1


def arc(sigma):
    """Points and their first three derivatives with respect to sigma in [0, 1] [m];
    the trajectory checks the derivatives against difference quotients."""
    a = 0.5 * np.pi * np.asarray(sigma, dtype=float)
    c, s, k = np.cos(a), np.sin(a), 0.5 * np.pi
    return (CENTRE + RADIUS * np.stack([c, s], -1), RADIUS * k * np.stack([-s, c], -1),
            RADIUS * k**2 * np.stack([-c, -s], -1), RADIUS * k**3 * np.stack([s, -c], -1))


params = lx.ManipulatorParameters()
path = lx.Trajectory("quarter-arc", arc, T=0.8)      # rests 1 s before, 1.5 s after
ff = lx.elastic_feedforward(params, path)            # stable inversion of this path
print(ff)
stiff = lx.ControlCase(11, gain_scheduling=True, friction_compensation=True,
                       gains=lx.CascadeGains(Pp=30.0, Pv=8.0, Iv=600.0),
                       feedforward="elastic")
runs = {name: lx.run_closed_loop(case=case, trajectory=path, feedforward=ff)
        for name, case in (("Table 1 case 1", 1), ("stiffer gains", stiff))}
for name, run in runs.items():
    m = run.metrics
    print(f"{name:15s} e_rms {m.e_rms * 1e3:.3f} mm, e_max {m.e_max * 1e3:.3f} mm, "
          f"peak current {max(m.peak_current):.2f} A")

folder = runs["Table 1 case 1"].save("results/own_path/case1")
# a file keeps the path's name, not its function: give the trajectory back
back = lx.Run.load(folder, trajectory=path)
print(f"loaded {folder}: {back!r}")
t_mid = path.t0 + path.T / 2
print("snapshot", snapshot(back, t_mid, "results/own_path/middle.png"))
