"""Why a calibration cannot be computed, in words that say what to do about it.

Every error is a `CalibrationError` (a `ValueError`); the message names the
problem and the motion or data to add. The solver raises these instead of
returning NaN, an identity, or a transform it cannot support.
"""


class CalibrationError(ValueError):
    """The stations given cannot determine the calibration."""


class TooFewStationsError(CalibrationError):
    """Fewer stations than the solver needs."""


class InvalidPoseError(CalibrationError):
    """A station's pose is not a finite rigid transform."""


class DegenerateMotionError(CalibrationError):
    """The motions between stations leave part of X unobservable."""
