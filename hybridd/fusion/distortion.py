"""Known places where metal bends the magnetic field: what they add to a component's covariance.

Near a machine the field is bent by centimetres and degrees, smoothly over a
metre or two, and the same every time a worker passes: a bias, not noise.
The estimator cannot see it on a component: nothing but its own reading
says where a hand is. Nor on the transmitter: the reference receiver's
bent readings, with the laser on the fixture, look like the transmitter
swaying, so its estimate takes the head's distortion in and hands it to
every component (rotated about the head, by the head-to-component lever).
Where a site's survey has marked such a zone, the published covariance of
each component there grows by what the bias may add, so that its accuracy
flag tells; the poses themselves stay as they are (averaging a bias as
noise would only make them lag). In an outage the transmitter carries the
bend it took in where the laser left the head: the components' share is
reckoned from there, and the head, now bridged by the reference receiver,
gets the bend's change since (nothing for a worker who bends where they
stand, the full bend for one who walks into a zone out of sight). With the
laser in sight the head does not use the magnetic readings.

A zone's bias falls off as a Gaussian of the distance from its centre, to
`pos_m` and `rot_rad` at the centre; zones add.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

# beyond this many sigmas a zone's bias is under 1e-4 of its peak: it adds nothing, and
# a component far from every zone (most of the floor) costs a distance or two
REACH_SIGMAS = 4.3


@dataclass(frozen=True, slots=True)
class DistortionZone:
    centre_world_m: tuple[float, float, float]
    sigma_m: float  # the falloff: the bias is exp(-d^2 / (2 sigma^2)) of its peak at d
    pos_m: float  # a reading's position bias at the centre
    rot_rad: float  # ... and orientation bias

    def weight(self, p_world_m: Sequence[float]) -> float:
        """The share of the peak bias at `p_world_m` (0 beyond `REACH_SIGMAS`)."""
        c = self.centre_world_m
        d2 = (p_world_m[0] - c[0]) ** 2 + (p_world_m[1] - c[1]) ** 2 + (p_world_m[2] - c[2]) ** 2
        s2 = self.sigma_m**2
        return 0.0 if d2 > REACH_SIGMAS**2 * s2 else math.exp(-0.5 * d2 / s2)


def component_bias_var(
    zones: Sequence[DistortionZone], pc: Sequence[float], ph: Sequence[float]
) -> tuple[float, float]:
    """(position m^2, rotation rad^2) per axis that the zones may add to a component at
    `pc` (world, m) of an object whose head (its reference receiver) is at `ph`: its own
    reading's bias, and the transmitter's, taken in at the head. (0, 0) far from every
    zone. Lists of floats are the fast argument (a pose's budget is microseconds)."""
    own_p = own_r = head_p = head_r = 0.0
    for z in zones:
        w, wh = z.weight(pc), z.weight(ph)
        own_p += w * z.pos_m
        own_r += w * z.rot_rad
        head_p += wh * z.pos_m
        head_r += wh * z.rot_rad
    if not (own_p or own_r or head_p or head_r):
        return 0.0, 0.0
    lever_m = math.dist(pc, ph)
    # a bias of this size in a random direction: a third of its square on each axis
    pos_var = (own_p**2 + head_p**2 + (head_r * lever_m) ** 2) / 3.0
    rot_var = (own_r**2 + head_r**2) / 3.0
    return pos_var, rot_var


def head_bias_var(
    zones: Sequence[DistortionZone], ph: Sequence[float], pf: Sequence[float], lever_m: float
) -> tuple[float, float]:
    """(position m^2, rotation rad^2) per axis the zones may add to a head bridged by the
    reference receiver at `ph` (world, m), whose transmitter took in the bend at `pf` (the
    laser's last fix): the bend's change since, turned about the transmitter `lever_m`
    away. Nothing for a worker bending where they stand."""
    d_p = d_r = 0.0
    for z in zones:
        dw = z.weight(ph) - z.weight(pf)
        d_p += dw * z.pos_m
        d_r += dw * z.rot_rad
    if not (d_p or d_r):
        return 0.0, 0.0
    return (d_p**2 + (d_r * lever_m) ** 2) / 3.0, d_r**2 / 3.0


def bias_cov(pos_var: float, rot_var: float) -> np.ndarray:
    """The per-axis variances as a 6x6 covariance in the published layout (rotation, then
    position: `observations.COV_LAYOUT`), to add to a pose's."""
    return np.diag([rot_var, rot_var, rot_var, pos_var, pos_var, pos_var])
