"""Online estimation of the end effector from what a rig measures (encoders, strain
gauges, current commands) on the reduced flexible model of the inversion."""

from .filter import CHANNELS, EndEffectorEstimator, EstimateLog, EstimatorSettings
from .model import ConstrainedDynamics, StateLayout

__all__ = ["CHANNELS", "ConstrainedDynamics", "EndEffectorEstimator", "EstimateLog",
           "EstimatorSettings", "StateLayout"]
