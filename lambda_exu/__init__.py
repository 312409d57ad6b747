"""lambda-exu: modelling, inversion and control of a flexible parallel lambda manipulator
with Exudyn.

The public API, as used in the README::

    import lambda_exu as lx

    p = lx.ManipulatorParameters()                 # the reference rig, SI units
    ff = lx.elastic_feedforward(p, "line-0.5")     # stable inversion
    run = lx.run_closed_loop(case=1, trajectory="line-0.5", feedforward=ff)
    print(run.metrics.e_max)                       # [m]

Building blocks: parameters (:class:`ManipulatorParameters`), trajectories
(:func:`get_trajectory`, :func:`line`, :func:`ellipse`), the Exudyn model
(:func:`build_model`, :func:`integrate`, :func:`linearize`), feedforward
(:func:`rigid_feedforward`, :func:`elastic_feedforward`, :func:`zero_dynamics`,
:func:`replay`), the closed loop (:class:`RunSettings`, :func:`run_closed_loop`), studies
(:func:`run_sweep`, :func:`reproduce`) and the exceptions (:class:`LambdaExuError` and
its subclasses).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("lambda-exu")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

# first: chooses Exudyn's compiled module (LAMBDA_EXU_EXUDYN) before anything imports it
from . import exudyn_module  # noqa: F401  # isort: skip
from .controllers.cases import CASES, ControlCase
from .controllers.closed_loop import Run, RunMetrics, run_closed_loop
from .controllers.settings import RunSettings
from .controllers.tuning import LqrMatch, match_lqr_corrections
from .exceptions import (ControlError, FeedforwardMismatch, InversionError,
                         KinematicsError, LambdaExuError, MeasurementError, ParameterError,
                         SweepInterrupted, SweepSpecError, TrajectoryError)
from .experiments.paper import reproduce
from .experiments.robustness import RobustnessResult, parse_robustness, run_robustness
from .experiments.sweep import run_sweep
from .inversion.cache import cached_feedforward
from .inversion.elastic import BVPReport, elastic_feedforward, zero_dynamics
from .inversion.feedforward import Feedforward
from .inversion.replay import path_error, replay
from .inversion.rigid import rigid_feedforward
from .inversion.trajectories import (TRAJECTORY_NAMES, Trajectory, ellipse,
                                     get_trajectory, line)
from .models import kinematics
from .models.assembly import Model, build_model
from .models.linear import LinearSystem, linearize
from .models.parameters import ManipulatorParameters
from .models.simulation import SimulationResult, integrate

__all__ = [
    "__version__",
    # parameters and trajectories
    "ManipulatorParameters", "Trajectory", "TRAJECTORY_NAMES", "get_trajectory", "line",
    "ellipse", "kinematics",
    # the Exudyn model
    "Model", "build_model", "integrate", "SimulationResult", "linearize", "LinearSystem",
    # feedforward
    "rigid_feedforward", "elastic_feedforward", "zero_dynamics", "cached_feedforward",
    "replay", "path_error", "Feedforward", "BVPReport",
    # closed loop
    "RunSettings", "run_closed_loop", "Run", "RunMetrics", "ControlCase", "CASES",
    "match_lqr_corrections", "LqrMatch",
    # studies
    "run_sweep", "run_robustness", "parse_robustness", "RobustnessResult", "reproduce",
    # exceptions
    "LambdaExuError", "ParameterError", "KinematicsError", "TrajectoryError",
    "MeasurementError", "FeedforwardMismatch", "SweepSpecError", "InversionError",
    "ControlError", "SweepInterrupted",
]
