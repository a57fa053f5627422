"""How noisy a pulsed-DC magnetic reading is, from how far it is from the transmitter.

The field falls with the cube of the range, so position noise grows roughly
with range^4 and orientation noise with range^3 (Nixon et al.; the field
notes). A floor stands for what white noise does not describe: the residual
static distortion, quantisation (0.11 mm at 36 inch full scale).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class MagneticNoiseModel:
    pos_sigma_m: float = 0.0005  # per axis at ref_range_m
    rot_sigma_rad: float = math.radians(0.1)
    ref_range_m: float = 0.5
    pos_exponent: float = 4.0
    rot_exponent: float = 3.0
    pos_floor_m: float = 0.0002
    rot_floor_rad: float = math.radians(0.03)

    def sigmas(self, p_tx_rx_m: np.ndarray) -> tuple[float, float]:
        """(position sigma m, rotation sigma rad), per axis, for a reading at this position."""
        # `.dot` is the `@` of two vectors (the same BLAS dot) without the matmul dispatch,
        # which costs more than the product of three elements
        ratio = math.sqrt(p_tx_rx_m.dot(p_tx_rx_m)) / self.ref_range_m
        sig_p = math.hypot(self.pos_sigma_m * ratio**self.pos_exponent, self.pos_floor_m)
        sig_r = math.hypot(self.rot_sigma_rad * ratio**self.rot_exponent, self.rot_floor_rad)
        return sig_p, sig_r
