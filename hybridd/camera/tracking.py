"""The camera as a tracked component: its world pose at an image's time stamp.

The tracker publishes the fixture's pose as a stamped stream (host
monotonic ns); an image is stamped on the same clock. The camera's pose at
the image is the fixture's pose interpolated to that stamp (slerp and
linear, `hybridd.geometry.interpolation`) times the calibrated mounting:
`T_world_camera(t) = T_world_fixture(t) @ T_fixture_camera`. An image that
falls outside the stream, or in a gap wider than `max_gap_ns` (the tracker
lost the fixture), gets no pose: the error names the images.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hybridd.geometry.interpolation import interpolate_stream

MAX_GAP_NS = 50_000_000  # two laser cycles and a bit


def camera_poses(
    t_image_ns: Sequence[int] | np.ndarray,
    t_fixture_ns: np.ndarray,
    T_world_fixture: np.ndarray,
    T_fixture_camera: np.ndarray,
    *,
    names: Sequence[str] | None = None,
    max_gap_ns: int = MAX_GAP_NS,
) -> np.ndarray:
    """`T_world_camera` (N, 4, 4) at the image stamps (N,) from a fixture pose stream (M,)."""
    tq = np.atleast_1d(np.asarray(t_image_ns, np.int64))
    ts = np.asarray(t_fixture_ns, np.int64)
    names = [f"image {i}" for i in range(len(tq))] if names is None else list(names)
    if len(ts) < 2 or np.any(np.diff(ts) <= 0):
        raise ValueError("the fixture pose stream needs two or more increasing time stamps")
    k = np.clip(np.searchsorted(ts, tq, side="right") - 1, 0, len(ts) - 2)
    outside = (tq < ts[0]) | (tq > ts[-1])
    gap = ~outside & (ts[k + 1] - ts[k] > max_gap_ns)
    if outside.any() or gap.any():
        bad = [n for n, o, g in zip(names, outside, gap, strict=True) if o or g]
        raise ValueError(
            f"no fixture pose within {max_gap_ns / 1e6:.0f} ms of {len(bad)} image(s) "
            "(outside the tracked span or in a tracking gap): " + ", ".join(bad)
        )
    return interpolate_stream(tq, ts, np.asarray(T_world_fixture, float)) @ T_fixture_camera
