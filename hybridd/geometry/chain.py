"""The seed paper's equations (1)-(6), in our `T_a_b` notation, and in its own.

Frames: world (paper WCS), beacon (B), fixture (PT), refrx (RT),
transmitter, rx<i> (R_i). `X = T_fixture_refrx` is the paper's T_TT.

Mapping to the paper's matrices, settled by `tests/test_geometry_chain.py`
(which tries every combination of identity / inverse / transpose for each
matrix and keeps those under which the paper's eqs (2)-(6) hold for random
poses): with column vectors, the paper's `T_XY` is the INVERSE of ours,

    paper T_BT = inv(T_beacon_fixture)    = T_fixture_beacon
    paper T_MT = inv(T_transmitter_refrx) = T_refrx_transmitter
    paper T_TT = inv(X)                   = T_refrx_fixture

i.e. the paper's `T_XY` maps frame-X coordinates into frame Y ("from B to
PT"), and its `T_Pab`, `T_Rab` are our `B_ba`, `A_ba`. The only other
assignment under which eqs (2)-(6) hold is every matrix transposed (the
paper read with row vectors), the same statement. Eq (1) as printed,
`x = T_MT^-1 T_TT T_BT T_WB x_m`, composes under neither reading with x_m on
the right: its product is `T_transmitter_world` under the inverse mapping
(it maps world coordinates to transmitter ones, the opposite of what the
text says) and `T_world_transmitter^T` under the transpose (right only as
`x^T = x_m^T (product)`, row vectors). Our eq (1) below is the one that
composes (inner frame names meet); `T_world_rx` includes the receiver's own
orientation, which the paper's point form leaves out.

Every function broadcasts over leading axes of (..., 4, 4) stacks.
"""

from __future__ import annotations

import numpy as np

from hybridd.geometry.se3 import T_inv


def T_world_rx(
    T_world_beacon: np.ndarray,
    T_beacon_fixture: np.ndarray,
    X_fixture_refrx: np.ndarray,
    T_transmitter_refrx: np.ndarray,
    T_transmitter_rxi: np.ndarray,
) -> np.ndarray:
    """Eq (1): a tracked receiver's pose in the world, all factors at one instant.

    Paper: `x = T_MT^-1 T_TT T_BT T_WB x_m` (see the module docstring for why
    that order does not compose with column vectors).
    Ours: `T_world_rxi = T_world_beacon @ T_beacon_fixture @ X @ inv(T_transmitter_refrx)
    @ T_transmitter_rxi`.
    """
    return (
        T_world_beacon
        @ T_beacon_fixture
        @ X_fixture_refrx
        @ T_inv(T_transmitter_refrx)
        @ T_transmitter_rxi
    )


def T_beacon_transmitter(
    T_beacon_fixture: np.ndarray, X_fixture_refrx: np.ndarray, T_transmitter_refrx: np.ndarray
) -> np.ndarray:
    """`C = T_beacon_fixture @ X @ inv(T_transmitter_refrx)`, constant while the transmitter
    is still.

    Ours only (the paper never names it); it is the Z of AX = ZB.
    """
    return T_beacon_fixture @ X_fixture_refrx @ T_inv(T_transmitter_refrx)


def B_fixture_motion(T_beacon_fixture_a: np.ndarray, T_beacon_fixture_b: np.ndarray) -> np.ndarray:
    """Eq (2): the fixture's motion from station a to b, `T_fixture(a)_fixture(b)`.

    Paper: `T_Pab = T_BTb T_BTa^-1`.
    Ours: `B_ab = inv(T_beacon_fixture(a)) @ T_beacon_fixture(b)` (in fixture frame a).
    Under the mapping above, paper `T_Pab = inv(B_ab) = B_ba`.
    """
    return T_inv(T_beacon_fixture_a) @ T_beacon_fixture_b


def A_refrx_motion(
    T_transmitter_refrx_a: np.ndarray, T_transmitter_refrx_b: np.ndarray
) -> np.ndarray:
    """Eq (3): the reference receiver's motion from a to b, `T_refrx(a)_refrx(b)`.

    Paper: `T_Rab = T_MTb T_MTa^-1`.
    Ours: `A_ab = inv(T_transmitter_refrx(a)) @ T_transmitter_refrx(b)`.
    Under the mapping above, paper `T_Rab = inv(A_ab) = A_ba`.
    """
    return T_inv(T_transmitter_refrx_a) @ T_transmitter_refrx_b


def handeye_defect(B_ab: np.ndarray, A_ab: np.ndarray, X_fixture_refrx: np.ndarray) -> np.ndarray:
    """Eqs (4)-(5): `B_ab @ X - X @ A_ab`, zero for the true X when the transmitter is still.

    Paper: `T_Rab = T_TT T_Pab T_TT^-1` (4), hence `T_Rab T_TT = T_TT T_Pab` (5), AX = XB.
    Ours: `B_ab @ X = X @ A_ab` (hand-eye AX = XB with A := B_ab, B := A_ab).
    """
    return B_ab @ X_fixture_refrx - X_fixture_refrx @ A_ab


def los_recovery(
    T_beacon_fixture_a: np.ndarray, X_fixture_refrx: np.ndarray, A_ab: np.ndarray
) -> np.ndarray:
    """Eq (6): the fixture at b from its last laser fix at a and the receiver's motion a -> b.

    Paper: `T_BTb = T_TT^-1 T_Rab T_TT T_BTa`.
    Ours: `T_beacon_fixture(b) = T_beacon_fixture(a) @ X @ A_ab @ inv(X)`.
    Valid while the transmitter stays still from a to b.
    """
    return T_beacon_fixture_a @ X_fixture_refrx @ A_ab @ T_inv(X_fixture_refrx)


# ----------------------------------------------------------- the paper's own forms


def paper_T_Pab(T_BTa: np.ndarray, T_BTb: np.ndarray) -> np.ndarray:
    """Eq (2) exactly as printed: `T_Pab = T_BTb T_BTa^-1` (paper matrices in, paper out)."""
    return T_BTb @ np.linalg.inv(T_BTa)


def paper_T_Rab(T_MTa: np.ndarray, T_MTb: np.ndarray) -> np.ndarray:
    """Eq (3) exactly as printed: `T_Rab = T_MTb T_MTa^-1`."""
    return T_MTb @ np.linalg.inv(T_MTa)


def paper_eq4_rhs(T_TT: np.ndarray, T_Pab: np.ndarray) -> np.ndarray:
    """Eq (4)'s right side as printed: `T_TT T_Pab T_TT^-1` (should equal `T_Rab`)."""
    return T_TT @ T_Pab @ np.linalg.inv(T_TT)


def paper_los_recovery(T_TT: np.ndarray, T_Rab: np.ndarray, T_BTa: np.ndarray) -> np.ndarray:
    """Eq (6) as printed: `T_BTb = T_TT^-1 T_Rab T_TT T_BTa`."""
    return np.linalg.inv(T_TT) @ T_Rab @ T_TT @ T_BTa


def to_paper(T_ours: np.ndarray) -> np.ndarray:
    """Our `T_a_b` as the paper's matrix for the same pair of frames: the inverse."""
    return T_inv(T_ours)
