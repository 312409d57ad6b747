"""Prescribe a smooth mover motion on the flexible manipulator and look at the response.

Run:  python examples/simulate_mover_motion.py   (writes results/example_motion.{npz,png})
"""

import numpy as np

from lambda_exu.plotting import plot_motion_response
from lambda_exu.inversion.trajectories import rest_to_rest
from lambda_exu.models import kinematics
from lambda_exu.models.assembly import build_model
from lambda_exu.models.linear import linearize
from lambda_exu.models.parameters import ManipulatorParameters
from lambda_exu.models.simulation import integrate

params = ManipulatorParameters()                      # the reference rig
start = kinematics.inverse(params, (-0.6, -0.5))      # E -> s1, s2 (working mode)
s1, s2 = float(start.s1), float(start.s2)

# mover 2 travels 60 mm in 0.4 s (rest-to-rest), mover 1 stays: s1 + s2 changes,
# the long link bends
def motion(t):
    return s1, s2 - 0.06 * rest_to_rest((t - 0.2) / 0.4)[0]

print("locked-mover frequencies [Hz]:", np.round(linearize(params, s1, s2).frequencies(3), 2))
model = build_model(params, s0=(s1, s2), motion=motion)
res = integrate(model, t_end=2.0)
print(f"E moved from {res.E[0]} to {res.E[-1]} m; peak gauge curvature "
      f"{np.abs(res.kappa).max():.4f} 1/m")
res.save("results/example_motion.npz")
plot_motion_response(res, "results/example_motion.png")
