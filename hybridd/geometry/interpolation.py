"""Interpolating poses: slerp on the rotation, linear on the translation.

Two poses `T_a_b0`, `T_a_b1` of the same frame b in the same frame a are
blended at a fraction f in [0, 1]: rotation `R0 * Exp(f * Log(R0^T R1))`
(the shortest arc, what scipy's `Slerp` does) and position
`(1 - f) p0 + f p1`. This is not the SE(3) geodesic (which would screw the
translation about the rotation axis): for a body moving between two samples
22 ms apart its centre moves nearly straight, which the linear blend models
better. The blend is written with Rotation products rather than `Slerp`
because `Slerp` takes one key sequence and we blend many independent pairs
at once.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.geometry.se3 import T_from_Rp


def interpolate(T_a_b0: np.ndarray, T_a_b1: np.ndarray, frac: np.ndarray | float) -> np.ndarray:
    """Poses of b in a at fractions `frac` (0 gives `T_a_b0`, 1 gives `T_a_b1`).

    Broadcasts: `T_a_b0`, `T_a_b1` (..., 4, 4) and `frac` (...) or a scalar.
    Fractions outside [0, 1] extrapolate with the same rule.
    """
    T0 = np.asarray(T_a_b0, float)
    T1 = np.asarray(T_a_b1, float)
    f = np.asarray(frac, float)
    shape = np.broadcast_shapes(T0.shape[:-2], T1.shape[:-2], f.shape)
    T0 = np.broadcast_to(T0, (*shape, 4, 4)).reshape(-1, 4, 4)
    T1 = np.broadcast_to(T1, (*shape, 4, 4)).reshape(-1, 4, 4)
    f = np.broadcast_to(f, shape).reshape(-1)
    R0 = Rotation.from_matrix(T0[:, :3, :3])
    R1 = Rotation.from_matrix(T1[:, :3, :3])
    step = (R0.inv() * R1).as_rotvec()
    R = R0 * Rotation.from_rotvec(step * f[:, None])
    p = (1.0 - f)[:, None] * T0[:, :3, 3] + f[:, None] * T1[:, :3, 3]
    return T_from_Rp(R.as_matrix(), p).reshape(*shape, 4, 4)


def interpolate_at(
    t_ns: np.ndarray | int,
    t0_ns: np.ndarray | int,
    T_a_b0: np.ndarray,
    t1_ns: np.ndarray | int,
    T_a_b1: np.ndarray,
) -> np.ndarray:
    """Pose of b in a at time `t_ns`, between `T_a_b0` taken at `t0_ns` and `T_a_b1` at `t1_ns`.

    Integer nanoseconds (host monotonic); differences are taken in int64
    before converting, so large stamps lose no precision.
    """
    t = np.asarray(t_ns, np.int64)
    t0 = np.asarray(t0_ns, np.int64)
    t1 = np.asarray(t1_ns, np.int64)
    span = (t1 - t0).astype(float)
    if np.any(span == 0):
        raise ValueError("interpolate_at needs t1_ns != t0_ns")
    return interpolate(T_a_b0, T_a_b1, (t - t0).astype(float) / span)


def interpolate_stream(
    t_query_ns: np.ndarray, t_stream_ns: np.ndarray, T_a_b_stream: np.ndarray
) -> np.ndarray:
    """A stamped pose stream (M,) / (M, 4, 4) sampled at query times (N,) -> (N, 4, 4).

    Stream stamps must increase strictly; queries outside [first, last] stamp
    raise ValueError rather than extrapolate silently.
    """
    tq = np.atleast_1d(np.asarray(t_query_ns, np.int64))
    ts = np.asarray(t_stream_ns, np.int64)
    if len(ts) < 2 or np.any(np.diff(ts) <= 0):
        raise ValueError("the stream needs two or more strictly increasing time stamps")
    if tq.min() < ts[0] or tq.max() > ts[-1]:
        raise ValueError("query times outside the stream's time span")
    k = np.clip(np.searchsorted(ts, tq, side="right") - 1, 0, len(ts) - 2)
    return interpolate_at(tq, ts[k], T_a_b_stream[k], ts[k + 1], T_a_b_stream[k + 1])
