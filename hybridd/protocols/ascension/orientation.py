"""Orientation conversions between the wire's three forms and a quaternion.

Scalar, hand-written and allocation-light on purpose: the decoder converts
every record one at a time, and `scipy.spatial.transform.Rotation` costs tens
of microseconds per call for a single rotation. The tests check every
function here against scipy.

Conventions (all rotations are the receiver's orientation R in the
transmitter frame, i.e. the rotation part of `T_transmitter_rx`, unless the
name says "wire"):

- quaternions are (w, x, y, z), scalar first;
- a matrix is a 9-tuple in row-major order (r11, r12, r13, r21, ...);
- Euler angles are (azimuth, elevation, roll) in radians with
  R = Rz(azimuth) @ Ry(elevation) @ Rx(roll), scipy's intrinsic "ZYX".
"""

from __future__ import annotations

import math

Quat = tuple[float, float, float, float]
Matrix9 = tuple[float, float, float, float, float, float, float, float, float]


def conjugate(q: Quat) -> Quat:
    """The inverse rotation of a unit quaternion."""
    return (q[0], -q[1], -q[2], -q[3])


def normalised(q: Quat) -> Quat:
    """`q / |q|`; the identity for a zero quaternion."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def matrix_to_quat(
    r11: float, r12: float, r13: float,
    r21: float, r22: float, r23: float,
    r31: float, r32: float, r33: float,
) -> Quat:  # fmt: skip
    """Unit quaternion of a (nearly orthonormal) rotation matrix, row-major.

    Shepperd's method: take the largest of w, x, y, z from the trace to keep
    the division well conditioned, then normalise (wire matrices are
    quantised, so not exactly orthonormal). Sign: w >= 0 unless w is 0.
    """
    trace = r11 + r22 + r33
    if trace >= r11 and trace >= r22 and trace >= r33:
        s = math.sqrt(max(1.0 + trace, 0.0)) * 2.0  # 4w
        if s == 0.0:
            return (1.0, 0.0, 0.0, 0.0)
        q = (0.25 * s, (r32 - r23) / s, (r13 - r31) / s, (r21 - r12) / s)
    elif r11 >= r22 and r11 >= r33:
        s = math.sqrt(max(1.0 + r11 - r22 - r33, 0.0)) * 2.0  # 4x
        q = ((r32 - r23) / s, 0.25 * s, (r12 + r21) / s, (r13 + r31) / s)
    elif r22 >= r33:
        s = math.sqrt(max(1.0 + r22 - r11 - r33, 0.0)) * 2.0  # 4y
        q = ((r13 - r31) / s, (r12 + r21) / s, 0.25 * s, (r23 + r32) / s)
    else:
        s = math.sqrt(max(1.0 + r33 - r11 - r22, 0.0)) * 2.0  # 4z
        q = ((r21 - r12) / s, (r13 + r31) / s, (r23 + r32) / s, 0.25 * s)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return normalised(q)


def quat_to_matrix(q: Quat) -> Matrix9:
    """Row-major rotation matrix of a quaternion (normalised first)."""
    w, x, y, z = normalised(q)
    return (
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )  # fmt: skip


def euler_zyx_to_quat(azimuth_rad: float, elevation_rad: float, roll_rad: float) -> Quat:
    """Quaternion of R = Rz(azimuth) @ Ry(elevation) @ Rx(roll)."""
    cz, sz = math.cos(0.5 * azimuth_rad), math.sin(0.5 * azimuth_rad)
    cy, sy = math.cos(0.5 * elevation_rad), math.sin(0.5 * elevation_rad)
    cx, sx = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    return (
        cz * cy * cx + sz * sy * sx,
        cz * cy * sx - sz * sy * cx,
        cz * sy * cx + sz * cy * sx,
        sz * cy * cx - cz * sy * sx,
    )


def quat_to_euler_zyx(q: Quat) -> tuple[float, float, float]:
    """(azimuth, elevation, roll) in radians with R = Rz(az) @ Ry(el) @ Rx(roll).

    Elevation lies in [-pi/2, pi/2]; at gimbal lock (|elevation| = pi/2) the
    roll is set to 0 and the whole rotation about the vertical goes to azimuth.
    """
    r11, r12, _, r21, r22, _, r31, r32, r33 = quat_to_matrix(q)
    s = max(-1.0, min(1.0, -r31))
    elevation = math.asin(s)
    if abs(s) > 1.0 - 1e-12:
        # R = Rz(az) Ry(+-90 deg) Rx(roll) depends only on az -+ roll: all in az.
        return math.atan2(-r12, r22), elevation, 0.0
    return math.atan2(r21, r11), elevation, math.atan2(r32, r33)
