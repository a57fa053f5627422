"""The transponder fixture's pose from its PT positions: paired-point registration.

The fixture frame (the seed paper's PT frame) has its origin at the centre of
the circle through the first three transponders (their circumcentre), x
toward PT 1, z along the normal `(p2 - p1) x (p3 - p1)`, y completing a
right-handed frame. `FixtureGeometry.from_measured` builds that frame from PT
positions measured in any frame (a survey, a CMM, the laser itself).

`FixtureGeometry.register` takes the PTs seen by the laser in the beacon frame
and returns `T_beacon_fixture` by least-squares paired-point registration
without scale (Arun/Horn/Kabsch): the centroids give the translation,
`Rotation.align_vectors` (scipy's SVD-based Kabsch) the rotation.

Uncertainty, to first order, for isotropic per-axis laser noise sigma on
each PT: write the estimate as `T_beacon_fixture_true @ se3_exp(xi)` (a
RIGHT perturbation, expressed in the fixture frame), `xi = [rot rad (3),
trans m (3)]`. With fixture-frame PT coordinates p_k the residual of PT k
(rotated into the fixture frame, which leaves isotropic noise isotropic) has
Jacobian `J_k = [-skew(p_k), I]`, so `cov(xi) = sigma^2 (sum_k J_k^T J_k)^-1`.
In the fixture frame this depends only on which PTs are visible, not on the
pose. (If the origin sat at the visible PTs' centroid, rotation and
translation would decouple; at the circumcentre of an unequal triangle, or
with PTs missing, they do not, and the full 6x6 is kept.)

Consistency: `sum |residual|^2 / sigma^2` follows chi-square with `3n - 6`
degrees of freedom; above its 99.9 % quantile the fix is flagged (a PT moved,
a reflection swapped two PTs, or the laser's sigma is wrong). With three PTs
only their three mutual distances are checked (3 dof), so a swap of two PTs
of an equilateral triangle fits exactly and cannot be seen from residuals.

Two or fewer visible PTs give no pose: `register` raises `TooFewTranspondersError`
(the fusion uses single PTs as point measurements itself).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from hybridd.geometry.se3 import T_from_Rp, skew

CHI2_QUANTILE = 0.999


class TooFewTranspondersError(ValueError):
    """Fewer than three PTs visible: the fixture's pose cannot be registered."""


def circumcentre(p1: np.ndarray, p2: np.ndarray, p3: np.ndarray) -> np.ndarray:
    """Centre of the circle through three points (3,), in the points' frame."""
    a = np.asarray(p1, float) - p3
    b = np.asarray(p2, float) - p3
    axb = np.cross(a, b)
    n2 = float(axb @ axb)
    if n2 < 1e-18:
        raise ValueError("the three points are collinear: no circumcentre")
    return p3 + np.cross(a @ a * b - b @ b * a, axb) / (2.0 * n2)


@dataclass(frozen=True, slots=True)
class FixtureFix:
    """One registration of the fixture in the beacon frame.

    `cov_fixture` is the 6x6 covariance of the right perturbation
    `[rot rad, trans m]` in the fixture frame (see the module docstring).
    `consistent` is False when the residuals fail the chi-square test.
    """

    T_beacon_fixture: np.ndarray
    cov_fixture: np.ndarray
    rms_m: float
    residuals_m: np.ndarray  # (n_visible, 3), beacon frame
    chi2: float
    dof: int
    chi2_limit: float
    consistent: bool
    ids_used: tuple[int, ...]

    @property
    def n_visible(self) -> int:
        return len(self.ids_used)

    def cov_beacon(self) -> np.ndarray:
        """The same covariance as a left perturbation in the beacon (parent) frame.

        `T_true = T @ Exp(xi)` equals `Exp(Ad(T) xi) @ T`; to first order the
        rotation and translation errors just turn with `R_beacon_fixture`.
        """
        R = self.T_beacon_fixture[:3, :3]
        A = np.zeros((6, 6))
        A[:3, :3] = R
        A[3:, 3:] = R
        return A @ self.cov_fixture @ A.T


@dataclass(frozen=True, slots=True)
class FixtureGeometry:
    """PT positions in the fixture frame (N, 3), with the PT ids in the same order."""

    pts_fixture_m: np.ndarray
    ids: tuple[int, ...]

    def __post_init__(self) -> None:
        pts = np.asarray(self.pts_fixture_m, float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
            raise ValueError("a fixture needs three or more PT positions (N, 3)")
        if len(self.ids) != len(pts):
            raise ValueError("one id per PT")
        if np.linalg.matrix_rank(pts - pts.mean(axis=0), tol=1e-6) < 2:
            raise ValueError("the PTs are collinear: the fixture has no orientation")
        object.__setattr__(self, "pts_fixture_m", pts)

    @classmethod
    def from_measured(
        cls, pts_any_m: np.ndarray, ids: Sequence[int] | None = None
    ) -> tuple[FixtureGeometry, np.ndarray]:
        """Build the fixture frame from PT positions measured in any frame `any`.

        Returns the geometry and `T_any_fixture` (where the new frame sits in
        the measuring frame). Origin: circumcentre of the first three PTs;
        x toward PT 1; z normal to their plane, `(p2 - p1) x (p3 - p1)`.
        """
        pts = np.asarray(pts_any_m, float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
            raise ValueError("need three or more PT positions (N, 3)")
        ids = tuple(range(1, len(pts) + 1)) if ids is None else tuple(int(i) for i in ids)
        o = circumcentre(pts[0], pts[1], pts[2])
        x = pts[0] - o
        x /= np.linalg.norm(x)
        z = np.cross(pts[1] - pts[0], pts[2] - pts[0])
        z /= np.linalg.norm(z)
        y = np.cross(z, x)
        T_any_fixture = T_from_Rp(np.column_stack([x, y, z]), o)
        R_t = T_any_fixture[:3, :3].T
        return cls((pts - o) @ R_t.T, ids), T_any_fixture

    def covariance(self, visible_mask: np.ndarray | None = None, sigma_m: float = 0.0002):
        """The 6x6 fixture-frame covariance of a registration from the visible PTs."""
        pts = self.pts_fixture_m if visible_mask is None else self.pts_fixture_m[visible_mask]
        J = np.concatenate([-skew(pts), np.broadcast_to(np.eye(3), (len(pts), 3, 3))], axis=2)
        H = np.einsum("kji,kjl->il", J, J)
        return sigma_m**2 * np.linalg.inv(H)

    def register(
        self,
        pts_beacon_m: np.ndarray,
        visible_mask: np.ndarray | None = None,
        sigma_m: float = 0.0002,
    ) -> FixtureFix:
        """`T_beacon_fixture` from the visible PTs' beacon-frame positions (N, 3).

        `visible_mask` (N,) bool selects the PTs to use (default: every PT
        with finite coordinates). Raises `TooFewTranspondersError` below three.
        """
        q_all = np.asarray(pts_beacon_m, float)
        if q_all.shape != self.pts_fixture_m.shape:
            raise ValueError(f"expected PT positions {self.pts_fixture_m.shape}, got {q_all.shape}")
        finite = np.all(np.isfinite(q_all), axis=1)
        mask = finite if visible_mask is None else np.asarray(visible_mask, bool) & finite
        n = int(mask.sum())
        if n < 3:
            raise TooFewTranspondersError(
                f"{n} PT(s) visible: a fixture pose needs three; use single PTs as points"
            )
        p = self.pts_fixture_m[mask]
        q = q_all[mask]
        if np.linalg.matrix_rank(p - p.mean(axis=0), tol=1e-6) < 2:
            raise TooFewTranspondersError("the visible PTs are collinear: no orientation")
        p_c, q_c = p.mean(axis=0), q.mean(axis=0)
        R, _ = Rotation.align_vectors(q - q_c, p - p_c)
        R_beacon_fixture = R.as_matrix()
        t = q_c - R_beacon_fixture @ p_c
        T = T_from_Rp(R_beacon_fixture, t)
        res = q - (p @ R_beacon_fixture.T + t)
        ssr = float(np.sum(res**2))
        dof = 3 * n - 6
        stat = ssr / sigma_m**2
        limit = float(chi2.ppf(CHI2_QUANTILE, dof))
        return FixtureFix(
            T_beacon_fixture=T,
            cov_fixture=self.covariance(mask, sigma_m),
            rms_m=float(np.sqrt(ssr / n)),
            residuals_m=res,
            chi2=stat,
            dof=dof,
            chi2_limit=limit,
            consistent=bool(stat <= limit),
            ids_used=tuple(i for i, m in zip(self.ids, mask, strict=True) if m),
        )
