"""Typed errors of shunjun_drake.

Each subclasses a builtin so callers can catch either the precise type or the
builtin family (as pyserial and python-control do). Messages name the bad
value, the valid range or choices, and what to do next.
"""


class ShunjunError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(ShunjunError, ValueError):
    """A configuration file or value is malformed or out of range."""


class ModelFileError(ShunjunError, FileNotFoundError):
    """A model, scenario or data file is missing or unreadable."""


class JointLimitError(ShunjunError, ValueError):
    """A joint command is NaN or outside the joint limits."""


class UnreachableTargetError(ShunjunError, RuntimeError):
    """The planner cannot strike the requested target."""


class CalibrationError(ShunjunError, RuntimeError):
    """Calibration data cannot determine the parameters, or the solve failed."""


class PerceptionError(ShunjunError, ValueError):
    """A camera frame or replay folder is malformed."""


class ServoTimeoutError(ShunjunError, TimeoutError):
    """A servo did not answer in time."""


class ServoProtocolError(ShunjunError, IOError):
    """Bytes on the servo bus do not follow the ICS protocol."""


class ServoEchoError(ServoProtocolError):
    """The adapter's loop-back echo differs from the bytes sent (collision or line noise)."""


class ServoPortError(ShunjunError, OSError):
    """The servo bus's serial port cannot be opened, configured, read or written."""


class ServoValueError(ShunjunError, ValueError):
    """A servo ID, parameter, position or EEPROM value is outside what the ICS protocol allows."""


class CameraDeviceError(ShunjunError, OSError):
    """An RGB-D camera (or its recording) cannot be found, opened or read."""


class MissingExtraError(ShunjunError, ImportError):
    """An optional extra (a hardware SDK) that the configuration needs is not installed."""
