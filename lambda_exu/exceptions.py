"""Exceptions of lambda-exu: one base class, one subclass per kind of failure.

Every expected failure raises a subclass of :class:`LambdaExuError`, so a caller (and
the command line, which maps each kind to an exit code) can tell bad input from a solver
that did not converge. The input errors also derive from ``ValueError`` and the run-time
failures from ``RuntimeError``, the built-in types a Python user would catch.

========================  =====================================================  =========
exception                 raised when                                            CLI exit
========================  =====================================================  =========
ParameterError            a value outside its allowed range or of the wrong type     2
KinematicsError           a pose outside the workspace or at a singular pose         2
TrajectoryError           a trajectory that leaves the workspace or the limits       2
MeasurementError          bad sensor settings or signals                             2
FeedforwardMismatch       a feedforward used with a model it was not computed for    2
SweepSpecError            a sweep or robustness spec that does not parse             2
InversionError            the stable inversion (BVP) did not converge                3
ControlError              a closed loop went unstable and was stopped                3
SweepInterrupted          a sweep stopped by the user; finished cases are kept      130
========================  =====================================================  =========
"""

from __future__ import annotations

__all__ = ["LambdaExuError", "ParameterError", "KinematicsError", "TrajectoryError",
           "MeasurementError", "FeedforwardMismatch", "SweepSpecError", "InversionError",
           "ControlError", "SweepInterrupted"]


class LambdaExuError(Exception):
    """Base class of every exception the toolkit raises on purpose."""


class ParameterError(LambdaExuError, ValueError):
    """A parameter or setting outside its allowed range, or of the wrong type."""


class KinematicsError(ParameterError):
    """A pose that the mechanism cannot take (outside the workspace, singular)."""


class TrajectoryError(ParameterError):
    """A trajectory that leaves the workspace, the stroke or the current limit."""


class MeasurementError(ParameterError):
    """Sensor settings or signals that the measurement emulation cannot use."""


class FeedforwardMismatch(ParameterError):
    """A feedforward used with a model other than the one it was computed for."""


class SweepSpecError(ParameterError):
    """A sweep or robustness spec that does not parse or names unknown settings."""


class InversionError(LambdaExuError, RuntimeError):
    """The stable inversion did not converge (the message carries the diagnostics)."""


class ControlError(LambdaExuError, RuntimeError):
    """A closed loop went unstable (or ran into the stroke) and was stopped."""


class SweepInterrupted(LambdaExuError):
    """A sweep was interrupted by the user; finished cases are on disk."""
