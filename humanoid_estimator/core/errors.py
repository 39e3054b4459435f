"""Exceptions raised by humanoid_estimator (one module, as rosbags does)."""


class EstimatorError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(EstimatorError):
    """A configuration file or value is invalid; the message names the key."""


class ModelError(EstimatorError):
    """The robot model cannot be loaded, or a configured frame or joint is missing."""


class MeasurementError(EstimatorError):
    """A sensor sample cannot be turned into a measurement (it is rejected and counted)."""


class NonFiniteError(MeasurementError):
    """A sample holds NaN or Inf."""


class JointNameError(MeasurementError):
    """A JointState lacks a configured joint, or its arrays do not match its names."""


class BagError(EstimatorError):
    """A bag cannot be read or written, or lacks a configured topic."""
