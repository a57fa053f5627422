"""The seed paper's equations (1)-(6) against each other, and against the paper's own order."""

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from hybridd.geometry import (
    A_refrx_motion,
    B_fixture_motion,
    T_beacon_transmitter,
    T_from_Rp,
    T_inv,
    T_world_rx,
    handeye_defect,
    los_recovery,
)
from hybridd.geometry.chain import (
    paper_eq4_rhs,
    paper_los_recovery,
    paper_T_Pab,
    paper_T_Rab,
    to_paper,
)

SETTINGS = settings(derandomize=True, max_examples=50, deadline=None)
seeds = st.integers(0, 2**32 - 1)


def random_T(rng, scale_m=3.0):
    return T_from_Rp(Rotation.random(rng=rng).as_matrix(), rng.uniform(-scale_m, scale_m, 3))


def world(rng):
    """A still transmitter, a fixture at two places a and b, X, a receiver on a hand."""
    T_world_beacon, X = random_T(rng), random_T(rng, 0.1)
    T_world_transmitter = random_T(rng)
    T_world_fixture = [random_T(rng), random_T(rng)]
    T_world_hand = random_T(rng)
    T_beacon_fixture = [T_inv(T_world_beacon) @ T for T in T_world_fixture]
    T_transmitter_refrx = [T_inv(T_world_transmitter) @ T @ X for T in T_world_fixture]
    return {
        "T_world_beacon": T_world_beacon,
        "X": X,
        "T_world_transmitter": T_world_transmitter,
        "T_world_fixture": T_world_fixture,
        "T_world_hand": T_world_hand,
        "T_beacon_fixture": T_beacon_fixture,
        "T_transmitter_refrx": T_transmitter_refrx,
        "T_transmitter_hand": T_inv(T_world_transmitter) @ T_world_hand,
    }


@SETTINGS
@given(seeds)
def test_eq1_puts_a_receiver_in_the_world(seed):
    w = world(np.random.default_rng(seed))
    for k in (0, 1):
        got = T_world_rx(
            w["T_world_beacon"],
            w["T_beacon_fixture"][k],
            w["X"],
            w["T_transmitter_refrx"][k],
            w["T_transmitter_hand"],
        )
        np.testing.assert_allclose(got, w["T_world_hand"], atol=1e-9)
        C = T_beacon_transmitter(w["T_beacon_fixture"][k], w["X"], w["T_transmitter_refrx"][k])
        np.testing.assert_allclose(w["T_world_beacon"] @ C, w["T_world_transmitter"], atol=1e-9)


@SETTINGS
@given(seeds)
def test_eq6_equals_the_eq1_chain_while_the_transmitter_is_still(seed):
    w = world(np.random.default_rng(seed))
    A_ab = A_refrx_motion(*w["T_transmitter_refrx"])
    got_b = los_recovery(w["T_beacon_fixture"][0], w["X"], A_ab)
    np.testing.assert_allclose(got_b, w["T_beacon_fixture"][1], atol=1e-9)
    # and eq (1) at b computed from the recovered fixture pose gives the hand in the world
    hand = T_world_rx(
        w["T_world_beacon"], got_b, w["X"], w["T_transmitter_refrx"][1], w["T_transmitter_hand"]
    )
    np.testing.assert_allclose(hand, w["T_world_hand"], atol=1e-9)


@SETTINGS
@given(seeds)
def test_ax_xb_holds_for_the_true_x_only(seed):
    rng = np.random.default_rng(seed)
    w = world(rng)
    B_ab = B_fixture_motion(*w["T_beacon_fixture"])
    A_ab = A_refrx_motion(*w["T_transmitter_refrx"])
    np.testing.assert_allclose(handeye_defect(B_ab, A_ab, w["X"]), 0.0, atol=1e-9)
    assert np.abs(handeye_defect(B_ab, A_ab, random_T(rng, 0.1))).max() > 1e-3
    assert np.abs(handeye_defect(B_ab, A_ab, T_inv(w["X"]))).max() > 1e-6


MAPS = {
    "same": lambda T: T,
    "inverse": lambda T: np.linalg.inv(T),
    "transpose": lambda T: T.T,
    "inverse-transpose": lambda T: np.linalg.inv(T).T,
}


def _paper_holds(w, f_bt, f_mt, f_tt) -> bool:
    """Do the paper's eqs (2)-(6), as printed, hold with these maps of our matrices?"""
    T_BTa, T_BTb = (f_bt(T) for T in w["T_beacon_fixture"])
    T_MTa, T_MTb = (f_mt(T) for T in w["T_transmitter_refrx"])
    T_TT = f_tt(w["X"])
    T_Pab = paper_T_Pab(T_BTa, T_BTb)  # (2)
    T_Rab = paper_T_Rab(T_MTa, T_MTb)  # (3)
    eq4 = np.allclose(T_Rab, paper_eq4_rhs(T_TT, T_Pab), atol=1e-8)  # (4), hence (5)
    eq6 = np.allclose(paper_los_recovery(T_TT, T_Rab, T_BTa), T_BTb, atol=1e-8)
    return eq4 and eq6


def test_the_papers_matrices_are_the_inverses_of_ours():
    """Try all 64 assignments; only 'all inverse' (and its row-vector twin) fits the paper."""
    rng = np.random.default_rng(2024)
    samples = [world(rng) for _ in range(5)]
    fits = {
        combo
        for combo in itertools.product(MAPS, repeat=3)
        if all(_paper_holds(w, *(MAPS[c] for c in combo)) for w in samples)
    }
    assert fits == {("inverse",) * 3, ("transpose",) * 3}
    # the paper's T_Pab and T_Rab are then our B_ba and A_ba
    w = samples[0]
    T_Pab = paper_T_Pab(*(to_paper(T) for T in w["T_beacon_fixture"]))
    np.testing.assert_allclose(T_Pab, B_fixture_motion(*w["T_beacon_fixture"][::-1]), atol=1e-9)
    T_Rab = paper_T_Rab(*(to_paper(T) for T in w["T_transmitter_refrx"]))
    np.testing.assert_allclose(T_Rab, A_refrx_motion(*w["T_transmitter_refrx"][::-1]), atol=1e-9)


def test_the_papers_eq1_composes_only_read_with_row_vectors():
    """x = T_MT^-1 T_TT T_BT T_WB x_m: under the inverse map the product is T_transmitter_world
    (it maps the wrong way); with transposes it is T_world_transmitter^T (row vectors)."""
    w = world(np.random.default_rng(7))
    T_world_transmitter = w["T_world_transmitter"]
    for f, expect in (
        (MAPS["inverse"], T_inv(T_world_transmitter)),
        (MAPS["transpose"], T_world_transmitter.T),
    ):
        product = (
            np.linalg.inv(f(w["T_transmitter_refrx"][0]))
            @ f(w["X"])
            @ f(w["T_beacon_fixture"][0])
            @ f(w["T_world_beacon"])
        )
        np.testing.assert_allclose(product, expect, atol=1e-9)
