"""Rigid transforms in the `T_a_b` notation of the design notes.

`T_a_b` is a 4x4 homogeneous matrix that maps coordinates in frame b to frame
a, so `T_a_c = T_a_b @ T_b_c`: a product is right when the inner frame names
meet. Rotations go through `scipy.spatial.transform.Rotation`.

Tangent 6-vectors are `[rot rad (3), trans m (3)]`; perturbations are on the
right, `T_a_b @ se3_exp(xi)`, i.e. in the child frame b (see `se3`).

Modules: `se3` (build, invert, compose, exp/log, adjoint, rigidity),
`interpolation`, `averaging`, `metrics` (errors in deg and mm), `fixture`
(PT registration), `chain` (the seed paper's equations).
"""

from hybridd.geometry.averaging import mean_pose, mean_rotation
from hybridd.geometry.chain import (
    A_refrx_motion,
    B_fixture_motion,
    T_beacon_transmitter,
    T_world_rx,
    handeye_defect,
    los_recovery,
)
from hybridd.geometry.fixture import FixtureFix, FixtureGeometry, TooFewTranspondersError
from hybridd.geometry.interpolation import interpolate, interpolate_at, interpolate_stream
from hybridd.geometry.metrics import pose_error, rotation_error_deg, translation_error_mm
from hybridd.geometry.se3 import (
    T_from_pose,
    T_from_rotvec,
    T_from_Rp,
    T_inv,
    adjoint,
    compose,
    is_rigid,
    pose_from_T,
    relative,
    rotation_angle_deg,
    se3_exp,
    se3_log,
    skew,
    translation_m,
)

__all__ = [
    "A_refrx_motion",
    "B_fixture_motion",
    "FixtureFix",
    "FixtureGeometry",
    "T_beacon_transmitter",
    "T_from_Rp",
    "T_from_pose",
    "T_from_rotvec",
    "T_inv",
    "T_world_rx",
    "TooFewTranspondersError",
    "adjoint",
    "compose",
    "handeye_defect",
    "interpolate",
    "interpolate_at",
    "interpolate_stream",
    "is_rigid",
    "los_recovery",
    "mean_pose",
    "mean_rotation",
    "pose_error",
    "pose_from_T",
    "relative",
    "rotation_angle_deg",
    "rotation_error_deg",
    "se3_exp",
    "se3_log",
    "skew",
    "translation_error_mm",
    "translation_m",
]
