"""Finding the chessboard's inner corners in an image, in the target frame's order.

`cv2.findChessboardCorners` then `cv2.cornerSubPix`. OpenCV may return the
corners starting from either end of the board (a 180-degree turn of the
target frame), which would break the hand-eye calibration (the target frame
must be the same in every image). With an odd number of columns plus rows
the board's two ends differ: the square diagonally outside corner 0 is
dark (`Chessboard.shade`), the one outside the last corner light; the order
is reversed when the image says otherwise.
"""

from __future__ import annotations

import numpy as np

from hybridd.camera.scene import Chessboard

SUBPIX_WINDOW_PX = 5


def _outside_grey(gray: np.ndarray, corners: np.ndarray, cols: int, first: bool) -> float:
    """Mean grey of the square diagonally outside the first (or last) corner."""
    c = corners if first else corners[::-1]
    p0, p_row, p_col = c[0], c[1], c[cols]
    centre = p0 - 0.5 * (p_row - p0) - 0.5 * (p_col - p0)
    r = max(1, int(0.15 * min(np.linalg.norm(p_row - p0), np.linalg.norm(p_col - p0))))
    x, y = round(float(centre[0])), round(float(centre[1]))
    h, w = gray.shape
    patch = gray[max(0, y - r) : min(h, y + r + 1), max(0, x - r) : min(w, x + r + 1)]
    return float(patch.mean()) if patch.size else float("nan")


def find_corners(gray: np.ndarray, board: Chessboard) -> np.ndarray | None:
    """Inner corners (N, 2) in pixels, in `board.corners_target_m()` order; None if not found."""
    import cv2

    cols, rows = board.pattern
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, board.pattern, flags=flags)
    if not ok or corners is None or len(corners) != cols * rows:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    w = SUBPIX_WINDOW_PX
    corners = cv2.cornerSubPix(gray, corners, (w, w), (-1, -1), crit).reshape(-1, 2)
    if (cols + rows) % 2 == 1:
        g_first = _outside_grey(gray, corners, cols, first=True)
        g_last = _outside_grey(gray, corners, cols, first=False)
        if not (np.isfinite(g_first) and np.isfinite(g_last)):
            return None
        if g_first > g_last:  # corner 0 must have the dark square outside it
            corners = corners[::-1].copy()
    return corners.astype(float)
