"""Errors of the camera calibration: each says which files and what to do."""

from __future__ import annotations


class CameraCalibrationError(ValueError):
    """The camera could not be calibrated from these images (the message names them)."""


class TooFewImagesError(CameraCalibrationError):
    """Fewer usable images than the calibration needs."""


class NoTargetError(CameraCalibrationError):
    """The calibration target was not found in some images."""


class PosesFileError(CameraCalibrationError):
    """The poses file is unreadable, or images have no pose or time stamp in it."""
