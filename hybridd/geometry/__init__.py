"""Rigid transforms in the `T_a_b` notation of the design notes.

`T_a_b` is a 4x4 homogeneous matrix that maps coordinates in frame b to frame
a, so `T_a_c = T_a_b @ T_b_c`: a product is right when the inner frame names
meet. Rotations go through `scipy.spatial.transform.Rotation`.
"""

from hybridd.geometry.se3 import (
    T_from_pose,
    T_from_rotvec,
    T_inv,
    pose_from_T,
    rotation_angle_deg,
    translation_m,
)

__all__ = [
    "T_from_pose",
    "T_from_rotvec",
    "T_inv",
    "pose_from_T",
    "rotation_angle_deg",
    "translation_m",
]
