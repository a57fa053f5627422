"""The oracle: eq. (6) with the true X and noise-free magnetic readings.

What no estimator can beat with these sensors. While the laser sees every
PT the oracle is the truth. Otherwise it is anchored at the true fixture pose
at the last laser epoch that saw every PT (a), and carried by eq. (6) with
the true reference receiver motion:

    T_beacon_fixture(b) = T_beacon_fixture(a) @ X @ A_ab @ inv(X),
    A_ab = inv(T_transmitter_refrx(a)) @ T_transmitter_refrx(b)   (true readings)

and the components by eq. (1) with that fixture and their true readings.
Both reduce to "the transmitter held where it was at a":
`T_world_rxi(b) = T_world_transmitter(a) @ T_transmitter_rxi(b)`, so the
oracle's error is exactly the transmitter's own motion since a, which no
estimator can see (nothing measures the transmitter in the world while the
laser is out).

Poses come at the instants the real sensors give them (laser epochs, the
receivers' measurement instants, from the session's truth events), so the
oracle is sampled like the estimators it is compared with. Its covariance is
zero: it has no uncertainty model, and its NEES and flags mean nothing.
"""

from __future__ import annotations

import numpy as np

from hybridd.emulator.scenario import Scenario
from hybridd.evaluation.replay import OBJECT, Session
from hybridd.evaluation.truth import FIXTURE, one_beacon_pair, one_worker, scenario_s
from hybridd.fusion.estimator import EstimatorConfig
from hybridd.fusion.observations import PoseEstimate
from hybridd.geometry.chain import A_refrx_motion, T_world_rx, los_recovery
from hybridd.geometry.se3 import T_from_pose, T_inv


def anchor_index(t_fix_s: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Index of the last fix time <= each t (-1 when there is none)."""
    return np.searchsorted(t_fix_s, t_s, side="right") - 1


def oracle_poses(
    scenario: Scenario,
    config: EstimatorConfig,
    t_fix_s: np.ndarray,
    times_s: dict[str, np.ndarray],
) -> dict[str, np.ndarray]:
    """Oracle world poses (N, 4, 4) per component at scenario times `times_s[component]`.

    `t_fix_s`: sorted laser epochs that saw every PT. Component names as
    published (`config.head_name` and `config.components`). Vectorised.
    """
    X = np.asarray(config.X_fixture_refrx, float)
    T_wb = scenario.site.T_world_beacon
    ref_key = f"rx{config.reference_address}"
    keys = {config.head_name: FIXTURE, **{n: f"rx{a}" for a, n in config.components.items()}}
    out: dict[str, np.ndarray] = {}
    for name, t in times_s.items():
        t = np.asarray(t, float)
        now = scenario.body(t)
        T_true = now[keys[name]]
        T_est = T_true.copy()
        k = anchor_index(t_fix_s, t)
        visible = np.all(scenario.pt_status(t) == "V", axis=1)
        bridge = (~visible) & (k >= 0)
        if bridge.any():
            then = scenario.body(t_fix_s[k[bridge]])
            T_tx_ref_a = T_inv(then["transmitter"]) @ then[ref_key]
            T_tx_ref_b = T_inv(now["transmitter"][bridge]) @ now[ref_key][bridge]
            A_ab = A_refrx_motion(T_tx_ref_a, T_tx_ref_b)
            T_beacon_fixture_a = T_inv(T_wb) @ then[FIXTURE]
            T_wf_b = T_wb @ los_recovery(T_beacon_fixture_a, X, A_ab)
            if keys[name] == FIXTURE:
                T_est[bridge] = T_wf_b
            else:
                T_tx_rx_b = T_inv(now["transmitter"][bridge]) @ T_true[bridge]
                T_est[bridge] = T_world_rx(np.eye(4), T_wf_b, X, T_tx_ref_b, T_tx_rx_b)
        out[name] = T_est
    return out


def oracle_estimates(
    session: Session, scenario: Scenario, config: EstimatorConfig
) -> list[PoseEstimate]:
    """The oracle's poses at the session's laser epochs (head) and magnetic instants."""
    header = session.header
    one_beacon_pair(header)
    one_worker(header)
    laser = [e for e in session.capture.truth if e["type"] == "laser"]
    mags = [e for e in session.capture.truth if e["type"] == "magnetic"]
    t_laser_ns = np.array([e["t_ns"] for e in laser], dtype=np.int64)
    all_v = np.array([set(str(e["status"])) == {"V"} for e in laser], dtype=bool)
    t_fix_s = np.sort(scenario_s(t_laser_ns[all_v], header))
    t_mag_ns = np.array([e["t_ns"] for e in mags], dtype=np.int64)
    addr = np.array([e["address"] for e in mags], dtype=int)
    stamps = {
        config.head_name: np.unique(
            np.concatenate([t_laser_ns[all_v], t_mag_ns[addr == config.reference_address]])
        )
    }
    for a, name in config.components.items():
        stamps[name] = np.sort(t_mag_ns[addr == a])
    poses = oracle_poses(
        scenario, config, t_fix_s, {n: scenario_s(t, header) for n, t in stamps.items()}
    )
    out: list[PoseEstimate] = []
    zero6, zero3 = np.zeros((6, 6)), np.zeros(3)
    for name, t_ns in stamps.items():
        t_s = scenario_s(t_ns, header)
        k = anchor_index(t_fix_s, t_s)
        visible = np.all(scenario.pt_status(t_s) == "V", axis=1)
        for i, t in enumerate(t_ns):
            age_ms = 0.0 if visible[i] or k[i] < 0 else (t_s[i] - t_fix_s[k[i]]) * 1e3
            T = poses[name][i]
            out.append(
                PoseEstimate(
                    object=OBJECT,
                    component=name,
                    t_ns=int(t),
                    R_world=T[:3, :3],
                    p_world_m=T[:3, 3],
                    v_world_m_s=zero3,
                    w_world_rad_s=zero3,
                    cov=zero6,
                    source="laser" if age_ms == 0.0 else "bridged",
                    bridged_ms=age_ms,
                    accuracy_ok=True,
                )
            )
    out.sort(key=lambda p: p.t_ns)
    return out


def true_transmitter_estimates(
    session: Session, scenario: Scenario, config: EstimatorConfig
) -> list[PoseEstimate]:
    """Components at their readings' instants from the TRUE transmitter pose and the raw,
    noisy readings: `T_world_transmitter(t) @ T_transmitter_rxi(t) measured`.

    Not an estimator: the magnetic floor of a component, what is left when the
    transmitter's world pose is known exactly (the readings' noise and static
    distortion), to tell that floor from the transmitter estimate's share.
    """
    header = session.header
    out: list[PoseEstimate] = []
    zero6, zero3 = np.zeros((6, 6)), np.zeros(3)
    for a, name in config.components.items():
        mags = [
            e
            for e in session.capture.truth
            if e["type"] == "magnetic" and e["address"] == a and not e.get("corrupted")
        ]
        if not mags:
            continue
        t_ns = np.array([e["t_ns"] for e in mags], dtype=np.int64)
        T_world_tx = scenario.body(scenario_s(t_ns, header))["transmitter"]
        for e, t, T_wt in zip(mags, t_ns, T_world_tx, strict=True):
            T = T_wt @ T_from_pose(e["sent_pose_tx"][:3], e["sent_pose_tx"][3:])
            out.append(
                PoseEstimate(
                    OBJECT,
                    name,
                    int(t),
                    T[:3, :3],
                    T[:3, 3],
                    zero3,
                    zero3,
                    zero6,
                    "magnetic-only",
                    0.0,
                    True,
                )
            )
    out.sort(key=lambda p: p.t_ns)
    return out
