"""Precalibration of the hybrid tracker: X = T_fixture_refrx (the seed paper's T_TT).

- `handeye.calibrate`: N >= 3 still stations -> `HandEyeResult` (X, C =
  T_beacon_transmitter, 12x12 covariance, per-station residuals, outliers);
- `still.still_windows`: stations found in two pose streams (stop and go);
- `time_offset.estimate_time_offset`: the magnetic stream's lateness, from motion;
- `calfile`: the TOML calibration file;
- `closed_form`, `refine`, `motions`: the solver's parts; `opencv`: OpenCV's
  solvers on our poses, for comparison; `synthetic`: stations for tests and bench.
"""

from hybridd.calibration.errors import (
    CalibrationError,
    DegenerateMotionError,
    InvalidPoseError,
    TooFewStationsError,
)
from hybridd.calibration.handeye import METHODS, HandEyeResult, calibrate
from hybridd.calibration.noise import SensorNoise
from hybridd.calibration.still import StillWindow, still_windows
from hybridd.calibration.time_offset import TimeOffset, estimate_time_offset

__all__ = [
    "METHODS",
    "CalibrationError",
    "DegenerateMotionError",
    "HandEyeResult",
    "InvalidPoseError",
    "SensorNoise",
    "StillWindow",
    "TimeOffset",
    "TooFewStationsError",
    "calibrate",
    "estimate_time_offset",
    "still_windows",
]
