"""Reading the images the camera commands are given, and saying when OpenCV is missing.

Both `calibrate-camera` and `reconstruct` take image files by name and must
refuse, naming them, any that cannot be read; both need OpenCV, an optional
extra, and must say how to get it rather than fail on an import.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

OPENCV_MISSING = "needs OpenCV: pip install 'hybridd[camera]' (opencv-python-headless<5)"


def opencv_missing() -> str | None:
    """The message to give when OpenCV cannot be imported, else None."""
    try:
        import cv2  # noqa: F401
    except ImportError:
        return OPENCV_MISSING
    return None


def read_gray(paths: Sequence[Path]) -> list[np.ndarray] | str:
    """The images as 8-bit grey, in order; or an error naming every file that cannot be read."""
    import cv2

    out, bad = [], []
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) if p.is_file() else None
        if img is None:
            bad.append(str(p))
        else:
            out.append(img)
    if bad:
        return f"cannot read {len(bad)} image(s): " + ", ".join(bad)
    return out
