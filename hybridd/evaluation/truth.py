"""Ground truth for an emulated session: the scenario, its clock, which body is which.

The emulator's ground truth is an analytic function of scenario time
(`Scenario.body`), so the truth of any estimate can be evaluated exactly at
the estimate's own time stamp: scenario seconds are
`(t_ns - header["t0_ns"]) / 1e9` on the host clock the daemon stamps with.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from hybridd.emulator.scenario import Scenario
from hybridd.fusion.estimator import EstimatorConfig

FIXTURE = "fixture"


def scenario_for(header: dict) -> Scenario:
    """The `Scenario` a session's truth header describes (same name, seed, length, receivers;
    of a crew, worker 1's)."""
    return Scenario(
        header["scenario"],
        seconds=float(header["seconds"]),
        seed=int(header["seed"]),
        receivers=len(header["receivers"]),
    )


def scenario_s(t_ns: np.ndarray | int, header: dict) -> np.ndarray:
    """Host monotonic ns to scenario seconds."""
    return (np.asarray(t_ns, dtype=np.int64) - int(header["t0_ns"])) * 1e-9


def one_beacon_pair(header: dict) -> None:
    """The baselines and references of the accuracy bench read the truth's laser cycles in
    the header's one beacon frame: refuse a floor of several pairs (ValueError)."""
    pairs = header.get("beacon_pairs") or []
    if len(pairs) > 1:
        raise ValueError(f"a floor of {len(pairs)} beacon pairs: this takes one")


def one_worker(header: dict) -> None:
    """The baselines and references of the accuracy bench read the truth's laser cycles as
    one fixture's PTs: refuse a crew (ValueError)."""
    crew = header.get("workers") or []
    if len(crew) > 1:
        raise ValueError(f"a crew of {len(crew)} workers: this takes one")


def truth_bodies(config: EstimatorConfig) -> dict[str, str]:
    """Published component name -> the `Scenario.body` key of its true pose."""
    out = {config.head_name: FIXTURE}
    out.update({name: f"rx{a}" for a, name in config.components.items()})
    return out


def static_distortion(
    scenario: Scenario, address: int, t_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The deterministic magnetic distortion of a receiver's readings at times `t_s`.

    (position error m (N,), rotation error rad (N,)): the smooth field and
    the metal zone, without the white noise. A component's reading carries
    it where nothing else can measure it: it is the floor of a component's
    error even with the transmitter's world pose known exactly.
    """
    t = np.asarray(t_s, float)
    parts = scenario.body(t)
    T_world_rx = parts[f"rx{address}"]
    T_tx_rx = np.linalg.inv(parts["transmitter"]) @ T_world_rx
    d_p, d_r, _, _ = scenario.magnetic_errors(T_tx_rx, T_world_rx)
    return np.linalg.norm(d_p, axis=1), np.linalg.norm(d_r, axis=1)


def transmitter_sway_rad(scenario: Scenario, t_s: np.ndarray) -> np.ndarray:
    """How far the transmitter turns, at times `t_s`, from its mean orientation relative to
    the walking direction (rad, (N,)).

    A worker's lower back sways about the way they walk. With one PT in
    sight, the fixture and the transmitter can turn together about it unseen,
    and what pins their rotation is the transmitter's orientation relative to
    its walk, known only up to this sway: it is the floor of that rotation
    error for an estimator that does not model the gait's rhythm.
    """
    t = np.asarray(t_s, float)
    if not t.size:
        return np.zeros(0)
    R_tx = Rotation.from_matrix(scenario.body(t)["transmitter"][:, :3, :3])
    R_heading_tx = Rotation.from_euler("z", scenario.heading_rad(t)[:, None]).inv() * R_tx
    return (R_heading_tx * R_heading_tx.mean().inv()).magnitude()
