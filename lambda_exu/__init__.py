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
:func:`replay`), the closed loop (:class:`RunSettings`, :func:`run_closed_loop`;
the end-effector loop's :class:`EEFeedbackDesign`, :class:`EstimatorSettings` and
:class:`EstimateLog`), studies (:func:`run_sweep`, :func:`reproduce`) and the
exceptions (:class:`LambdaExuError` and its subclasses).
"""

import importlib.metadata as _metadata

try:
    __version__ = _metadata.version("lambda-exu")
except _metadata.PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

# first: chooses Exudyn's compiled module (LAMBDA_EXU_EXUDYN) before anything imports it
from . import exudyn_module  # noqa: F401  # isort: skip
from .exceptions import (ControlError, FeedforwardMismatch, InversionError,
                         KinematicsError, LambdaExuError, MeasurementError, ParameterError,
                         SweepInterrupted, SweepSpecError, TrajectoryError)

# The rest of the public API is imported on first use (PEP 562): ``import lambda_exu``
# and the command line stay light (numpy only), and python-control, scipy.signal and
# numba load only where a command needs them (importing everything took 2.5 s)
_LAZY_MODULES = {
    "controllers.cascade": ("CascadeGains",),
    "controllers.cases": ("CASES", "ControlCase"),
    "controllers.closed_loop": ("Run", "RunMetrics", "run_closed_loop"),
    "controllers.ee_feedback": ("EEFeedbackDesign",),
    "controllers.settings": ("RunSettings",),
    "controllers.tuning": ("LqrMatch", "match_lqr_corrections"),
    "estimation.filter": ("EstimatorSettings", "EstimateLog"),
    "experiments.paper": ("reproduce",),
    "experiments.robustness": ("RobustnessResult", "parse_robustness", "run_robustness"),
    "experiments.sweep": ("run_sweep",),
    "inversion.cache": ("cached_feedforward",),
    "inversion.elastic": ("BVPReport", "elastic_feedforward", "zero_dynamics"),
    "inversion.feedforward": ("Feedforward",),
    "inversion.replay": ("path_error", "replay"),
    "inversion.rigid": ("rigid_feedforward",),
    "inversion.trajectories": ("TRAJECTORY_NAMES", "Trajectory", "ellipse",
                               "get_trajectory", "line"),
    "models.assembly": ("Model", "build_model"),
    "models.linear": ("LinearSystem", "linearize"),
    "models.parameters": ("ManipulatorParameters",),
    "models.simulation": ("SimulationResult", "integrate"),
}
_LAZY = {name: module for module, names in _LAZY_MODULES.items() for name in names}
#: public submodules, imported on first use as well
_LAZY_SUBMODULES = {"kinematics": "models.kinematics"}


def __getattr__(name: str):
    from importlib import import_module

    if name in _LAZY_SUBMODULES:
        value = import_module(f".{_LAZY_SUBMODULES[name]}", __name__)
    elif name in _LAZY:
        value = getattr(import_module(f".{_LAZY[name]}", __name__), name)
    else:
        raise AttributeError(f"module 'lambda_exu' has no attribute {name!r}")
    globals()[name] = value  # once: later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_LAZY_SUBMODULES))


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
    "RunSettings", "run_closed_loop", "Run", "RunMetrics", "ControlCase", "CascadeGains",
    "CASES",
    "match_lqr_corrections", "LqrMatch",
    # end-effector feedback: its settings and the estimate's log
    "EEFeedbackDesign", "EstimatorSettings", "EstimateLog",
    # studies
    "run_sweep", "run_robustness", "parse_robustness", "RobustnessResult", "reproduce",
    # exceptions
    "LambdaExuError", "ParameterError", "KinematicsError", "TrajectoryError",
    "MeasurementError", "FeedforwardMismatch", "SweepSpecError", "InversionError",
    "ControlError", "SweepInterrupted",
]
