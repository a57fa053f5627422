"""The magnetic noise model gives what its first, plainer version gave.

It was rewritten for speed (no matmul dispatch for a three-element dot) and
is checked here bit for bit against the plain formula it replaced.
"""

from __future__ import annotations

import math

import numpy as np

from hybridd.fusion.noise import MagneticNoiseModel


def _plain_sigmas(model: MagneticNoiseModel, p: np.ndarray) -> tuple[float, float]:
    ratio = math.sqrt(float(p @ p)) / model.ref_range_m
    return (
        math.hypot(model.pos_sigma_m * ratio**model.pos_exponent, model.pos_floor_m),
        math.hypot(model.rot_sigma_rad * ratio**model.rot_exponent, model.rot_floor_rad),
    )


def test_sigmas_are_the_plain_formula_bit_for_bit():
    model = MagneticNoiseModel()
    rng = np.random.default_rng(0)
    for T in rng.normal(0.0, 1.0, (2000, 4, 4)) * rng.choice([1e-3, 1.0, 1e3], (2000, 1, 1)):
        for p in (T[:3, 3], T[3, :3], T[:3, 3].copy()):  # columns (paper.py), rows, copies
            assert model.sigmas(p) == _plain_sigmas(model, p)
