"""A component rigidly mounted on another (a camera on the fixture): its pose from its parent's.

The mounting `T_parent_child` is calibrated once (`hybridd calibrate-camera`
writes `T_fixture_camera`); every pose of the parent then gives the child's:

    T_world_child = T_world_parent @ T_parent_child
    v_child = v_parent + w x r,  w_child = w_parent,  r = R_world_parent @ t_parent_child

where r is the lever arm, in the world frame, from the parent's origin to
the child's. The covariance is carried in the estimator's layout
(`COV_LAYOUT`: [rotation, position], the rotation error a left, world-frame
perturbation `R = Exp(d) @ R_est`, the position error additive in the
world). To first order the child's error is

    d_rot_child = d_rot_parent + R_world_child @ phi
    d_pos_child = d_pos_parent - skew(r) @ d_rot_parent + R_world_child @ rho

with `[phi, rho]` the calibration's own error (right perturbation in the
child frame, `T_parent_child_true = T_parent_child @ se3_exp([phi, rho])`,
the calibration files' convention), so

    cov_child = J @ cov_parent @ J.T + blockdiag(R, R) @ cov_mount @ blockdiag(R, R).T
    J = [[I, 0], [-skew(r), I]]                 (the mount's adjoint in this layout)

Source and outage timer are the parent's (the child is seen exactly when
the parent is); the accuracy flag is checked against the child's own limits
with the estimator's rule. Pure and deterministic: a replay gives the same
bits.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hybridd.fusion.estimator import AccuracyLimit
from hybridd.fusion.observations import PoseEstimate
from hybridd.geometry.se3 import skew


def _check_6x6(name: str, m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, float)
    if m.shape != (6, 6) or not np.isfinite(m).all():
        raise ValueError(f"{name} must be a finite 6x6 matrix, got shape {m.shape}")
    return m


@dataclass(frozen=True, slots=True, eq=False)
class RigidMount:
    """Component `name` of an object, fixed to its component `parent` by `T_parent_child`."""

    name: str
    parent: str
    T_parent_child: np.ndarray  # 4x4
    cov_mount: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))  # right, child frame
    limit: AccuracyLimit = field(default_factory=AccuracyLimit)

    def __post_init__(self) -> None:
        T = np.asarray(self.T_parent_child, float)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"mount {self.name!r}: T_parent_child must be a finite 4x4")
        object.__setattr__(self, "T_parent_child", T)
        object.__setattr__(self, "cov_mount", _check_6x6("cov_mount", self.cov_mount))

    def apply(self, parent: PoseEstimate) -> PoseEstimate:
        """The child's pose, velocity and covariance from one pose of the parent."""
        return mounted(parent, self.name, self.T_parent_child, self.cov_mount, self.limit)


def mount_jacobian(lever_world_m: np.ndarray) -> np.ndarray:
    """J (6x6): the parent's [rot, pos] error to the child's, for the world lever arm r."""
    J = np.eye(6)
    J[3:, :3] = -skew(np.asarray(lever_world_m, float))
    return J


def mounted(
    parent: PoseEstimate,
    name: str,
    T_parent_child: np.ndarray,
    cov_mount: np.ndarray,
    limit: AccuracyLimit,
) -> PoseEstimate:
    """The child's `PoseEstimate` (see the module docstring for the rules)."""
    R_wp = parent.R_world
    R_wc = R_wp @ T_parent_child[:3, :3]
    lever = R_wp @ T_parent_child[:3, 3]
    lx, ly, lz = float(lever[0]), float(lever[1]), float(lever[2])
    J = np.eye(6)  # mount_jacobian(lever), written out: this runs once per fixture pose
    J[3, 1], J[3, 2], J[4, 0], J[4, 2], J[5, 0], J[5, 1] = lz, -ly, -lz, lx, ly, -lx
    cov = J @ parent.cov @ J.T
    if cov_mount.any():
        Rc6 = np.zeros((6, 6))
        Rc6[:3, :3] = R_wc
        Rc6[3:, 3:] = R_wc
        cov += Rc6 @ cov_mount @ Rc6.T
    ok = limit.admits(cov)
    w = parent.w_world_rad_s
    wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
    w_cross_lever = np.array([wy * lz - wz * ly, wz * lx - wx * lz, wx * ly - wy * lx])
    return PoseEstimate(
        object=parent.object,
        component=name,
        t_ns=parent.t_ns,
        R_world=R_wc,
        p_world_m=parent.p_world_m + lever,
        v_world_m_s=parent.v_world_m_s + w_cross_lever,
        w_world_rad_s=w.copy(),
        cov=cov,
        source=parent.source,
        bridged_ms=parent.bridged_ms,
        accuracy_ok=bool(ok),
    )
