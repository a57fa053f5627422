"""Benchmark: how well could any causal filter know the transmitter's orientation?

The hands are composed with the transmitter, whose orientation only the head's
reference receiver sees; its error, 0.7 m from the head, is most of the hands'
7-8 mm with the laser in sight (bench/accuracy.py). This asks whether a better
motion model of the transmitter would help. On one emulated session (the
default scenario, virtual time), each reference reading gives the
transmitter's orientation from the TRUE fixture pose and X (so the laser's
noise is out of it): `R_world_fixture @ R_X @ R_reading^T`, off by the
reading's noise and the field's static distortion. Per Euler axis (ZYX,
unwrapped), causal linear Kalman filters (filterpy's `KalmanFilter`, its F and
Q set per reading interval) follow that sequence:

- constant velocity (white angular acceleration), a sweep of its density;
- constant acceleration (white angular jerk), a sweep;
- constant velocity plus a sway oscillator at the gait's TRUE frequency (half
  the step rate, from the true walking speed), a sweep of both densities;

and hybridd's own transmitter estimate (its object filter, after each
reference reading with the whole fixture in sight) is scored on the same
instants. Figures: RMS orientation error, degrees (the norm over three axes).

    .venv/bin/python bench/transmitter_filters.py [--seconds 60] [--seed 1]

The last line is a one-line summary.
"""

from __future__ import annotations

import argparse

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.spatial.transform import Rotation

from hybridd.emulator.scenario import STEP_LENGTH_M
from hybridd.evaluation.replay import emulated_session, replay, tracker_for_truth
from hybridd.evaluation.truth import scenario_for, scenario_s
from hybridd.fusion.kernels import warm_up
from hybridd.fusion.observations import MagneticObservation
from hybridd.geometry.se3 import T_from_pose

READING_SIGMA_RAD = np.radians(0.35)  # per axis, at the reference receiver's range


def _cv(h: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    F = np.array([[1.0, h], [0.0, 1.0]])
    Q = q * np.array([[h**3 / 3, h**2 / 2], [h**2 / 2, h]])
    return F, Q


def _ca(h: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    F = np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    Q = q * np.array(
        [
            [h**5 / 20, h**4 / 8, h**3 / 6],
            [h**4 / 8, h**3 / 3, h**2 / 2],
            [h**3 / 6, h**2 / 2, h],
        ]
    )
    return F, Q


def _cv_sway(h: float, q: tuple[float, float], w_rad_s: float) -> tuple[np.ndarray, np.ndarray]:
    """[angle, rate] constant velocity plus [sway, sway rate] oscillating at `w_rad_s`."""
    F, Q = np.zeros((4, 4)), np.zeros((4, 4))
    F[:2, :2], Q[:2, :2] = _cv(h, q[0])
    c, s = np.cos(w_rad_s * h), np.sin(w_rad_s * h)
    F[2:, 2:] = [[c, s / w_rad_s], [-w_rad_s * s, c]]
    Q[2:, 2:] = q[1] * np.array([[h**3 / 3, h**2 / 2], [h**2 / 2, h]])
    return F, Q


def follow(z: np.ndarray, dt_s: np.ndarray, model, H: np.ndarray) -> np.ndarray:
    """A causal filter's estimates of each reading's angle, one axis (`model(k)` gives the
    step to reading k: F, Q)."""
    kf = KalmanFilter(dim_x=len(H), dim_z=1)
    kf.x = np.zeros((len(H), 1))
    kf.x[0, 0] = z[0]
    kf.P = np.eye(len(H)) * 1e-2
    kf.H = H[None, :]
    kf.R = np.array([[READING_SIGMA_RAD**2]])
    out = np.empty(len(z))
    for k in range(len(z)):
        kf.F, kf.Q = model(k)
        kf.predict()
        kf.update(z[k])
        out[k] = float((H @ kf.x)[0])
    return out


def rms_deg(est: np.ndarray, true: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean(np.sum((est - true) ** 2, axis=1)))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    warm_up()
    session = emulated_session(seconds=args.seconds, seed=args.seed)
    header = session.header
    scenario = scenario_for(header)
    X = np.array(header["X_fixture_refrx"])
    ref = [
        e
        for e in session.capture.truth
        if e["type"] == "magnetic" and e["address"] == 1 and not e.get("corrupted")
    ]
    t_s = scenario_s(np.array([e["t_ns"] for e in ref]), header)
    body = scenario.body(t_s)
    T_reading = np.array([T_from_pose(e["sent_pose_tx"][:3], e["sent_pose_tx"][3:]) for e in ref])
    R_seen = (body["fixture"] @ X @ np.linalg.inv(T_reading))[:, :3, :3]
    true = np.unwrap(Rotation.from_matrix(body["transmitter"][:, :3, :3]).as_euler("ZYX"), axis=0)
    off = Rotation.from_matrix(R_seen).as_euler("ZYX") - Rotation.from_matrix(
        body["transmitter"][:, :3, :3]
    ).as_euler("ZYX")
    z = true + (np.mod(off + np.pi, 2 * np.pi) - np.pi)
    dt_s = np.diff(t_s, prepend=t_s[0] - 0.015)
    speed = scenario.walking_speed_m_s(t_s)
    w_sway = np.maximum(2 * np.pi * speed / (2 * STEP_LENGTH_M), 0.5)

    rows = [("one reading", rms_deg(z, true))]
    for q in (0.05, 0.2, 1.0):
        est = np.stack(
            [follow(z[:, j], dt_s, lambda k, q=q: _cv(dt_s[k], q), np.array([1.0, 0.0]))
             for j in range(3)], axis=1)  # fmt: skip
        rows.append((f"constant velocity, q {q:g} rad^2/s^3", rms_deg(est, true)))
    for q in (5.0, 20.0, 100.0):
        est = np.stack(
            [follow(z[:, j], dt_s, lambda k, q=q: _ca(dt_s[k], q), np.array([1.0, 0, 0]))
             for j in range(3)], axis=1)  # fmt: skip
        rows.append((f"constant acceleration, q {q:g} rad^2/s^5", rms_deg(est, true)))
    for q in ((0.02, 0.05), (0.02, 0.2), (0.1, 0.05)):
        H = np.array([1.0, 0.0, 1.0, 0.0])
        est = np.stack(
            [follow(z[:, j], dt_s, lambda k, q=q: _cv_sway(dt_s[k], q, w_sway[k]), H)
             for j in range(3)], axis=1)  # fmt: skip
        rows.append((f"+ sway oscillator, q {q[0]:g} / {q[1]:g}", rms_deg(est, true)))

    # hybridd's own transmitter, after each reference reading with the fixture in full sight
    tracker = tracker_for_truth(header)
    (est_obj,) = tracker.estimators.values()
    seen: list[tuple[int, np.ndarray]] = []

    class Probe:
        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def observe(self, obs):
            out = self.inner.observe(obs)
            e = self.inner
            if (
                isinstance(obs, MagneticObservation)
                and obs.address == e.config.reference_address
                and e.filter.tx is not None
                and e._fully_seen(obs.t_ns)
            ):
                seen.append((e.filter.t_ns, e.filter.tx.R.copy()))
            return out

    tracker.set_estimator(est_obj.name, Probe(est_obj))  # type: ignore[arg-type]
    replay(session, tracker)
    t_h = scenario_s(np.array([t for t, _ in seen]), header)
    R_true = scenario.body(t_h)["transmitter"][:, :3, :3]
    R_est = np.array([R for _, R in seen])
    err = Rotation.from_matrix(np.transpose(R_true, (0, 2, 1)) @ R_est).magnitude()
    hybridd_deg = float(np.degrees(np.sqrt(np.mean(err**2))))

    print(f"transmitter orientation, {args.seconds:g} s default scenario, seed {args.seed}")
    print(f"{'filter (per Euler axis, on the true fixture)':48s} RMS deg")
    for name, v in rows:
        print(f"{name:48s} {v:7.3f}")
    print(f"{'hybridd (its object filter, fixture in sight)':48s} {hybridd_deg:7.3f}")
    best = min(v for _, v in rows[1:])
    print(
        f"summary: the best causal filter tried {best:.3f} deg, hybridd {hybridd_deg:.3f} deg, "
        f"one reading {rows[0][1]:.3f} deg: a better transmitter model gains at most "
        f"{100 * (1 - best / hybridd_deg):.0f} %"
    )


if __name__ == "__main__":
    main()
