"""Ground-truth motion of an emulated shop floor: one worker, seeded, vectorised in time.

The default scenario is fixed so that accuracy figures measured on it mean
the same thing from one session to the next: a worker walks a stadium-shaped
loop 20 to 60 m from laser beacon A at about 1.2 m/s, with the transponder
fixture on the helmet, the reference receiver on the fixture, a receiver in
each hand and the magnetic transmitter on the lower back. Five stop-and-bend
events hide all three transponders for 0.5, 1, 2, 5 and 10 s while the
transmitter drifts by up to 15 mm and 3 degrees; short partial occlusions
(one or two PTs) happen while walking.

The `calibration` scenario sets the fixture down at stations near a
transmitter on a stand, as the seed paper's precalibration does. The
`survey` scenario maps the field's bend near the emulated press: the
transmitter stands still on a stand at each of `SURVEY_STANDS_M` in turn
(carried from one to the next), while the fixture is carried around it with
the laser in sight (`hybridd survey` fits distortion zones to it).

Everything is a pure function of (scenario name, seed, duration, receivers)
and of time in seconds since the scenario's start, evaluated on numpy arrays
of times so that a whole session can be sampled at once (offline benchmarks)
or one instant at a time (the real-time emulators).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from hybridd.geometry import T_from_rotvec

ScenarioName = Literal["default", "calibration", "survey"]

GRID_S = 0.001  # resolution of the tabulated speed / bend / drift profiles
WALK_SPEED_M_S = 1.2
STEP_LENGTH_M = 0.67
FIXTURE_SIDE_M = 0.200  # the PT triangle's side
DEFAULT_OUTAGES_S = (0.5, 1.0, 2.0, 5.0, 10.0)
CYCLE_S = 100.0  # the default timeline repeats with this period
EVENT_STARTS_S = (8.0, 22.0, 38.0, 56.0, 76.0)  # stop-and-bend starts within a cycle
DECEL_S = 0.8
BEND_RAMP_S = 0.6

COMPONENT_NAMES = {1: "refrx", 2: "left_hand", 3: "right_hand"}

# the survey's transmitter stands (world xy, m), beside the press's zone along the lower
# straight, at the height the transmitter is worn; moved from one to the next in this time
SURVEY_STANDS_M = ((41.8, -7.7), (43.2, -7.6), (44.6, -7.7), (46.0, -7.6))
SURVEY_STAND_Z_M = 1.0
SURVEY_MOVE_S = 4.0


def component_name(address: int) -> str:
    """The component a magnetic receiver address is attached to."""
    return COMPONENT_NAMES.get(address, f"rx{address}")


def fixture_points_m(side_m: float = FIXTURE_SIDE_M) -> np.ndarray:
    """PT positions in the fixture frame: an equilateral triangle, origin at its circumcentre."""
    r = side_m / np.sqrt(3.0)
    ang = np.radians([0.0, 120.0, 240.0])
    return np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros(3)], axis=1)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _ramp(t: np.ndarray, t0: float, dur: float) -> np.ndarray:
    """0 before t0, 1 after t0+dur, smooth in between."""
    if dur <= 0:
        return (t >= t0).astype(float)
    return _smoothstep((t - t0) / dur)


def _T(R: Rotation, p: np.ndarray) -> np.ndarray:
    n = len(p)
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = R.as_matrix()
    T[:, :3, 3] = p
    T[:, 3, 3] = 1.0
    return T


@dataclass(frozen=True, slots=True)
class Outage:
    """A full line-of-sight outage: every PT hidden over [start_s, end_s)."""

    start_s: float
    end_s: float

    @property
    def seconds(self) -> float:
        return self.end_s - self.start_s


@dataclass(frozen=True, slots=True)
class PartialOcclusion:
    """Some PTs hidden over [start_s, end_s); `status` is what the laser reports for them."""

    start_s: float
    end_s: float
    hidden: tuple[int, ...]  # indices into the fixture's PTs
    status: str  # "A", "B" or "N"


@dataclass(frozen=True, slots=True)
class Site:
    """Where things stand on the floor, fixed for every scenario."""

    T_world_beacon: np.ndarray
    X_fixture_refrx: np.ndarray  # the paper's T_TT, what precalibration recovers
    T_pelvis_transmitter: np.ndarray
    path_centre_m: tuple[float, float]
    path_half_straight_m: float
    path_radius_m: float
    metal_zone_m: np.ndarray  # centre of the metal near one machine, world frame
    metal_zone_sigma_m: float


def default_site() -> Site:
    T_world_beacon = T_from_rotvec([0.0, 0.0, 3.0], [0.0, 0.0, np.radians(15.0)])
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("xyz", [8.0, -12.0, 35.0], degrees=True).as_matrix()
    X[:3, 3] = [0.035, -0.025, -0.060]
    T_pelvis_tx = np.eye(4)
    T_pelvis_tx[:3, :3] = Rotation.from_euler("zx", [180.0, 10.0], degrees=True).as_matrix()
    T_pelvis_tx[:3, 3] = [-0.14, 0.0, 0.05]
    centre = (40.0, 0.0)
    return Site(
        T_world_beacon=T_world_beacon,
        X_fixture_refrx=X,
        T_pelvis_transmitter=T_pelvis_tx,
        path_centre_m=centre,
        path_half_straight_m=12.0,
        path_radius_m=8.0,
        # beside the lower straight (y = -8 m), 0.6 m outside the path, hand height
        metal_zone_m=np.array([44.0, -8.6, 1.0]),
        metal_zone_sigma_m=1.2,
    )


@dataclass(frozen=True, slots=True)
class MagneticNoise:
    """Pulsed-DC magnetic tracker errors, as the foundation issue fixes them."""

    pos_sigma_m: float = 0.0005  # per axis at the reference range
    rot_sigma_rad: float = float(np.radians(0.1))  # per axis at the reference range
    ref_range_m: float = 0.5
    pos_exponent: float = 4.0
    rot_exponent: float = 3.0
    field_pos_m: float = 0.003  # smooth static distortion, peak
    field_rot_rad: float = float(np.radians(0.5))
    metal_pos_m: float = 0.020  # metal zone, peak
    metal_rot_rad: float = float(np.radians(3.0))


LASER_SIGMA_M = 0.0002  # per axis per PT


class Scenario:
    """One seeded ground truth. Times are seconds since the scenario's start."""

    def __init__(
        self,
        name: ScenarioName = "default",
        *,
        seconds: float = 120.0,
        seed: int = 1,
        receivers: int = 3,
        site: Site | None = None,
        magnetic: MagneticNoise | None = None,
        lead_s: float = 0.0,
    ) -> None:
        if not 1 <= receivers <= 30:
            raise ValueError(f"receivers must be 1..30, got {receivers}")
        if seconds <= 0:
            raise ValueError("seconds must be positive")
        if lead_s and name != "default":
            raise ValueError("only the default scenario's walk can lead (lead_s)")
        self.name = name
        self.seconds = float(seconds)
        # the walk's timeline runs this far ahead of the session's clock: a second worker on
        # the same loop, elsewhere on it and at another point of its events
        self.lead_s = float(lead_s)
        self.seed = seed
        self.receivers = receivers
        self.addresses = tuple(range(1, receivers + 1))
        self.site = site or default_site()
        self.magnetic = magnetic or MagneticNoise()
        self.fixture_pts_m = fixture_points_m()
        rng = np.random.default_rng(seed)
        self._grid_t = np.arange(0.0, self.seconds + 2.0, GRID_S)
        self._period_s: float | None = None
        self._field_modes = self._draw_field_modes(rng)
        self._extra = self._draw_extra_receivers(rng)
        if name == "default":
            self._build_walk(rng)
        elif name == "calibration":
            self._build_calibration(rng)
        elif name == "survey":
            self._build_survey(rng)
        else:
            raise ValueError(
                f"unknown scenario {name!r}; choose 'default', 'calibration' or 'survey'"
            )

    # ------------------------------------------------------------ timeline

    def _build_walk(self, rng: np.random.Generator) -> None:
        """Tabulate one 100 s cycle of speed, bend and drift; the timeline repeats."""
        t = np.arange(0.0, CYCLE_S + GRID_S / 2, GRID_S)
        self._grid_t = t
        speed = np.full_like(t, WALK_SPEED_M_S)
        bend = np.zeros_like(t)
        drift = np.zeros((len(t), 6))  # transmitter drift in its own frame: rotvec, pos
        outages: list[Outage] = []
        stops: list[tuple[float, float]] = []
        for k, (te, outage_s) in enumerate(zip(EVENT_STARTS_S, DEFAULT_OUTAGES_S, strict=True)):
            ramp = min(BEND_RAMP_S, outage_s)
            hold = outage_s - ramp
            t1 = te + DECEL_S  # standing still, starts bending
            o_start = t1 + ramp / 2
            t_walk = t1 + 2 * ramp + hold + 0.2
            outages.append(Outage(o_start, o_start + outage_s))
            stops.append((te, t_walk + DECEL_S))
            slow = _ramp(t, te, DECEL_S) * (1.0 - _ramp(t, t_walk, DECEL_S))
            speed *= 1.0 - slow
            bend = np.maximum(bend, _ramp(t, t1, ramp) * (1.0 - _ramp(t, t1 + ramp + hold, ramp)))
            # the lower back shifts while the worker is bent: up to 15 mm and 3 degrees
            frac = 0.5 + 0.5 * (k + 1) / len(DEFAULT_OUTAGES_S)
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            target = np.concatenate(
                [axis * np.radians(3.0) * frac * 0.95, direction * 0.015 * frac * 0.95]
            )
            shape = _ramp(t, o_start, outage_s) * (1.0 - _ramp(t, t_walk, DECEL_S))
            drift += shape[:, None] * target[None, :]
        partials = self._draw_partials(rng, stops)
        # the events of the timeline's cycles that the session's [0, seconds) meets, on the
        # session's clock (the timeline's instant minus the lead)
        lead = self.lead_s
        cycles = range(int(lead // CYCLE_S), int(np.ceil((lead + self.seconds) / CYCLE_S)))
        shifts = [c * CYCLE_S - lead for c in cycles]

        def meets(a: float, b: float) -> bool:
            return b > 0.0 and a < self.seconds

        self.outages = tuple(
            Outage(o.start_s + d, o.end_s + d)
            for d in shifts
            for o in outages
            if meets(o.start_s + d, o.end_s + d)
        )
        self.stops = tuple((a + d, b + d) for d in shifts for a, b in stops if meets(a + d, b + d))
        self.partials = tuple(
            PartialOcclusion(p.start_s + d, p.end_s + d, p.hidden, p.status)
            for d in shifts
            for p in partials
            if meets(p.start_s + d, p.end_s + d)
        )
        self._speed = speed
        self._bend = bend
        self._drift = drift
        self._s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * GRID_S)])
        self._period_s = CYCLE_S
        self._stations = None
        self._survey = None

    def _draw_partials(
        self, rng: np.random.Generator, stops: list[tuple[float, float]]
    ) -> tuple[PartialOcclusion, ...]:
        out: list[PartialOcclusion] = []
        t = 2.0 + rng.uniform(1.0, 3.0)
        while t < CYCLE_S - 2.0:
            dur = float(rng.uniform(0.2, 1.5))
            clear = all(t + dur + 0.5 < a or t - 0.5 > b for a, b in stops)
            if clear:
                n_hidden = int(rng.integers(1, 3))
                hidden = tuple(sorted(rng.choice(3, size=n_hidden, replace=False).tolist()))
                status = str(rng.choice(["A", "B", "N"]))
                out.append(PartialOcclusion(t, t + dur, hidden, status))
            t += dur + float(rng.uniform(3.0, 7.0))
        return tuple(out)

    def _build_calibration(self, rng: np.random.Generator) -> None:
        """Stations: the fixture set down still for 3 s, moved for 2 s between stations."""
        hold_s, move_s = 3.0, 2.0
        n = max(3, int((self.seconds - 1.0) // (hold_s + move_s)))
        base = Rotation.from_euler("z", 20.0, degrees=True)
        rots, pos = [], []
        for i in range(n):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            angle = np.radians(rng.uniform(20.0, 60.0)) if i else 0.0
            rots.append(Rotation.from_rotvec(axis * angle) * base)
            pos.append(np.array([0.45, 0.0, 0.25]) + rng.uniform(-0.15, 0.15, size=3))
        times = []
        for i in range(n):
            t0 = 1.0 + i * (hold_s + move_s)
            times.append((t0, t0 + hold_s))
        self._stations = (Rotation.concatenate(rots), np.array(pos), tuple(times))
        self._survey = None
        self._no_walk()

    def _build_survey(self, rng: np.random.Generator) -> None:
        """Stands: the transmitter still for an equal share of the session at each, carried
        to the next in `SURVEY_MOVE_S`; the fixture's tour around it, seeded phases."""
        self._stations = None
        self._survey = rng.uniform(0.0, 2 * np.pi, size=6)
        self._no_walk()

    def _no_walk(self) -> None:
        """No worker walking the path: no outages, occlusions, stops, speed, bend, drift."""
        self.outages = ()
        self.partials = ()
        self.stops = ()
        self._speed = np.zeros_like(self._grid_t)
        self._bend = np.zeros_like(self._grid_t)
        self._drift = np.zeros((len(self._grid_t), 6))
        self._s = np.zeros_like(self._grid_t)

    @property
    def stand_windows_s(self) -> tuple[tuple[float, float], ...]:
        """Survey scenario: the (start, end) of each stand's still span."""
        if self._survey is None:
            return ()
        share = self.seconds / len(SURVEY_STANDS_M)
        return tuple(
            (k * share, (k + 1) * share - (SURVEY_MOVE_S if k < len(SURVEY_STANDS_M) - 1 else 0))
            for k in range(len(SURVEY_STANDS_M))
        )

    def _stand_xy(self, t: np.ndarray) -> np.ndarray:
        """The survey's stand (world xy) at times t: still, then carried to the next."""
        stands = np.array(SURVEY_STANDS_M)
        share = self.seconds / len(stands)
        k = np.clip((t // share).astype(int), 0, len(stands) - 1)
        nxt = np.minimum(k + 1, len(stands) - 1)
        frac = _smoothstep((t - (k + 1) * share + SURVEY_MOVE_S) / SURVEY_MOVE_S)
        return stands[k] + frac[:, None] * (stands[nxt] - stands[k])

    def _survey_body(self, t: np.ndarray) -> dict[str, np.ndarray]:
        ph = self._survey
        stand = self._stand_xy(t)
        R_tx = Rotation.from_rotvec(np.tile([0.0, 0.0, np.radians(200.0)], (len(t), 1)))
        T_world_tx = _T(R_tx, np.column_stack([stand, np.full(len(t), SURVEY_STAND_Z_M)]))
        # around the stand at 0.25-0.69 m, up and down, turning: every direction and range
        # the transmitter is worn at, through the press's zone at the stands near it
        theta = 2 * np.pi * 0.06 * t + 0.6 * np.sin(2 * np.pi * 0.013 * t + ph[0])
        radius = 0.47 + 0.22 * np.sin(2 * np.pi * 0.071 * t + ph[1])
        z = SURVEY_STAND_Z_M + 0.05 + 0.3 * np.sin(2 * np.pi * 0.093 * t + ph[2])
        p_fix = np.column_stack(
            [stand[:, 0] + radius * np.cos(theta), stand[:, 1] + radius * np.sin(theta), z]
        )
        R_fix = Rotation.from_euler(
            "zyx",
            np.column_stack(
                [
                    theta + np.pi + 0.5 * np.sin(2 * np.pi * 0.05 * t + ph[3]),
                    0.25 * np.sin(2 * np.pi * 0.08 * t + ph[4]),
                    0.2 * np.sin(2 * np.pi * 0.11 * t + ph[5]),
                ]
            ),
        )
        T_world_fixture = _T(R_fix, p_fix)
        return self._rigid_parts(T_world_fixture, T_world_tx)

    def _rigid_parts(self, T_world_fixture: np.ndarray, T_world_tx: np.ndarray) -> dict:
        """The bodies of a scenario without a worker's body: the fixture and its reference
        receiver, the transmitter and the other receivers fixed to it."""
        parts = {
            "fixture": T_world_fixture,
            "transmitter": T_world_tx,
            "rx1": T_world_fixture @ self.site.X_fixture_refrx,
        }
        for a in self.addresses:
            if a > 1:
                parts[f"rx{a}"] = T_world_tx @ T_from_rotvec(
                    [0.3, 0.1 * a, 0.0], [0.0, 0.0, 0.1 * a]
                )
        return parts

    @property
    def station_windows_s(self) -> tuple[tuple[float, float], ...]:
        """Calibration scenario: the (start, end) of each still window."""
        return self._stations[2] if self._stations else ()

    def _draw_field_modes(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        k = rng.normal(size=(4, 3, 3))  # [pos/rot/metal-pos/metal-rot][mode][xyz]
        k *= 2 * np.pi / rng.uniform(1.0, 2.5, size=(4, 3, 1))
        phase = rng.uniform(0, 2 * np.pi, size=(4, 3, 3))
        amp = rng.normal(size=(4, 3, 3))
        return {"k": k, "phase": phase, "amp": amp}

    def _draw_extra_receivers(self, rng: np.random.Generator) -> dict[int, tuple[str, np.ndarray]]:
        segments = ("torso", "left_arm", "right_arm", "pelvis")
        out = {}
        for a in self.addresses:
            if a <= 3:
                continue
            seg = segments[(a - 4) % len(segments)]
            T = T_from_rotvec(rng.uniform(-0.12, 0.12, size=3), rng.normal(scale=0.5, size=3))
            out[a] = (seg, T)
        return out

    # ------------------------------------------------------------ kinematics

    def _interp(self, table: np.ndarray, t: np.ndarray) -> np.ndarray:
        if self._period_s is not None:
            t = np.mod(t, self._period_s)
        return np.interp(t, self._grid_t, table)

    def _arc_length(self, t: np.ndarray) -> np.ndarray:
        s = self._interp(self._s, t)
        if self._period_s is not None:
            s = s + np.floor(t / self._period_s) * self._s[-1]
        return s

    def _path(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position (x, y) and heading on the stadium loop at arc length s."""
        site = self.site
        L, r = site.path_half_straight_m, site.path_radius_m
        cx, cy = site.path_centre_m
        per = 4 * L + 2 * np.pi * r
        u = np.mod(s, per)
        x = np.empty_like(u)
        y = np.empty_like(u)
        h = np.empty_like(u)
        a = u < 2 * L  # lower straight, heading +x
        x[a], y[a], h[a] = cx - L + u[a], cy - r, 0.0
        b = (~a) & (u < 2 * L + np.pi * r)  # right bend
        th = (u[b] - 2 * L) / r
        x[b], y[b], h[b] = cx + L + r * np.sin(th), cy - r * np.cos(th), th
        c = (~a) & (~b) & (u < 4 * L + np.pi * r)  # upper straight, heading -x
        x[c], y[c], h[c] = cx + L - (u[c] - 2 * L - np.pi * r), cy + r, np.pi
        d = ~(a | b | c)  # left bend
        th = (u[d] - 4 * L - np.pi * r) / r
        x[d], y[d], h[d] = cx - L - r * np.sin(th), cy + r * np.cos(th), np.pi + th
        return np.stack([x, y], axis=1), h

    def walking_speed_m_s(self, t_s: np.ndarray) -> np.ndarray:
        """The worker's walking speed at times `t_s` (N,): the gait's rate follows it (a
        step every `STEP_LENGTH_M`)."""
        t = np.atleast_1d(np.asarray(t_s, float)) + self.lead_s
        return self._interp(self._speed, t)

    def body(self, t_s: np.ndarray) -> dict[str, np.ndarray]:
        """World poses (N, 4, 4) of every body part at times `t_s` (N,)."""
        t = np.atleast_1d(np.asarray(t_s, float))
        if self._stations is not None:
            return self._calibration_body(t)
        if self._survey is not None:
            return self._survey_body(t)
        if self.lead_s:
            t = t + self.lead_s
        site = self.site
        speed = self._interp(self._speed, t)
        s = self._arc_length(t)
        bend = self._interp(self._bend, t)
        drift = np.stack([self._interp(self._drift[:, j], t) for j in range(6)], axis=1)
        xy, heading = self._path(s)
        step_phase = 2 * np.pi * s / STEP_LENGTH_M
        gait = speed / WALK_SPEED_M_S

        pelvis_p = np.column_stack([xy, 1.0 + 0.015 * np.sin(step_phase) * gait])
        R_pelvis = Rotation.from_euler(
            "zyx",
            np.column_stack(
                [
                    heading + 0.05 * np.sin(step_phase / 2) * gait,
                    np.zeros_like(t),
                    0.03 * np.sin(step_phase / 2) * gait,
                ]
            ),
        )
        T_world_pelvis = _T(R_pelvis, pelvis_p)

        R_torso = R_pelvis * Rotation.from_euler(
            "y", (np.radians(75.0) * bend + 0.03 * np.sin(step_phase) * gait)[:, None]
        )
        neck_p = pelvis_p + R_torso.apply([0.0, 0.0, 0.55])
        look_yaw = np.radians(25.0) * np.sin(2 * np.pi * 0.13 * t) + np.radians(20.0) * np.sin(
            2 * np.pi * 0.47 * t + 1.0
        )
        look_pitch = np.radians(8.0) * np.sin(2 * np.pi * 0.23 * t + 0.5) + np.radians(20.0) * bend
        R_head = R_torso * Rotation.from_euler(
            "zyx",
            np.column_stack([look_yaw, look_pitch, np.radians(4.0) * np.sin(2 * np.pi * 0.17 * t)]),
        )
        head_top_p = neck_p + R_head.apply([0.02, 0.0, 0.24])
        T_world_fixture = _T(R_head, head_top_p)

        parts: dict[str, np.ndarray] = {"fixture": T_world_fixture, "pelvis": T_world_pelvis}
        drift_T = _T(Rotation.from_rotvec(drift[:, :3]), drift[:, 3:])
        parts["transmitter"] = T_world_pelvis @ site.T_pelvis_transmitter @ drift_T
        parts["rx1"] = T_world_fixture @ site.X_fixture_refrx

        torso_T = _T(R_torso, neck_p)
        arms = {}
        for side, sign in (("left", 1.0), ("right", -1.0)):
            swing = np.radians(25.0) * np.sin(step_phase / 2) * gait * sign
            reach = np.radians(70.0) * bend
            R_arm = R_torso * Rotation.from_euler(
                "yx", np.column_stack([-swing + reach, np.full_like(t, np.radians(8.0) * sign)])
            )
            shoulder = neck_p + R_torso.apply([0.0, 0.18 * sign, -0.05])
            hand_p = shoulder + R_arm.apply([0.0, 0.0, -0.62])
            R_hand = R_arm * Rotation.from_euler(
                "z", (np.radians(20.0) * np.sin(2 * np.pi * 0.7 * t))[:, None]
            )
            arms[side] = _T(R_arm, shoulder)
            parts[f"{side}_hand"] = _T(R_hand, hand_p)
        if 2 in self.addresses:
            parts["rx2"] = parts["left_hand"]
        if 3 in self.addresses:
            parts["rx3"] = parts["right_hand"]
        seg_T = {
            "torso": torso_T,
            "left_arm": arms["left"],
            "right_arm": arms["right"],
            "pelvis": T_world_pelvis,
        }
        for a, (seg, T_seg_rx) in self._extra.items():
            parts[f"rx{a}"] = seg_T[seg] @ T_seg_rx
        return parts

    def heading_rad(self, t_s: np.ndarray) -> np.ndarray:
        """The worker's walking direction at times `t_s` (N,), rad about world z."""
        if self._stations is not None or self._survey is not None:
            raise ValueError(f"the {self.name} scenario has no walk, so no heading")
        t = np.atleast_1d(np.asarray(t_s, float)) + self.lead_s
        return self._path(self._arc_length(t))[1]

    def _calibration_body(self, t: np.ndarray) -> dict[str, np.ndarray]:
        rots, pos, windows = self._stations
        T_world_tx = np.broadcast_to(
            T_from_rotvec([40.0, 0.0, 1.0], [0.0, 0.0, np.radians(200.0)]), (len(t), 4, 4)
        ).copy()
        # station poses relative to the transmitter stand
        starts = np.array([w[0] for w in windows])
        ends = np.array([w[1] for w in windows])
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
        nxt = np.minimum(idx + 1, len(starts) - 1)
        frac = np.where(
            t > ends[idx],
            _smoothstep((t - ends[idx]) / np.maximum(starts[nxt] - ends[idx], 1e-9)),
            0.0,
        )
        frac = np.where(nxt == idx, 0.0, frac)
        p_rel = pos[idx] * (1 - frac[:, None]) + pos[nxt] * frac[:, None]
        R_rel = []
        for i, (a, b, f) in enumerate(zip(idx, nxt, frac, strict=True)):
            if a == b or f == 0.0:
                R_rel.append(rots[a])
            else:
                R_rel.append(Slerp([0.0, 1.0], Rotation.concatenate([rots[a], rots[b]]))([f])[0])
            del i
        R_rel = Rotation.concatenate(R_rel)
        T_tx_fixture = _T(R_rel, p_rel)
        T_world_fixture = T_world_tx @ T_tx_fixture
        return self._rigid_parts(T_world_fixture, T_world_tx)

    def rx_poses(self, t_s: np.ndarray) -> dict[int, np.ndarray]:
        """True `T_transmitter_rx` (N, 4, 4) per receiver address."""
        parts = self.body(t_s)
        T_tx_world = np.linalg.inv(parts["transmitter"])
        return {a: T_tx_world @ parts[f"rx{a}"] for a in self.addresses}

    def pt_status(self, t_s: np.ndarray) -> np.ndarray:
        """(N, n_pts) array of status letters V/A/B/N."""
        t = np.atleast_1d(np.asarray(t_s, float))
        st = np.full((len(t), len(self.fixture_pts_m)), "V", dtype="<U1")
        for o in self.outages:
            st[(t >= o.start_s) & (t < o.end_s)] = "N"
        for p in self.partials:
            m = (t >= p.start_s) & (t < p.end_s)
            for i in p.hidden:
                st[m, i] = p.status
        return st

    def pts_beacon_m(self, t_s: np.ndarray, T_world_beacon: np.ndarray | None = None) -> np.ndarray:
        """True PT positions in the beacon-A frame (the site's, or that of `T_world_beacon`),
        (N, n_pts, 3)."""
        T_world_fixture = self.body(t_s)["fixture"]
        T_wb = self.site.T_world_beacon if T_world_beacon is None else T_world_beacon
        T_beacon_fixture = np.linalg.inv(T_wb) @ T_world_fixture
        pts = self.fixture_pts_m
        return (
            np.einsum("nij,kj->nki", T_beacon_fixture[:, :3, :3], pts)
            + T_beacon_fixture[:, None, :3, 3]
        )

    # ------------------------------------------------------------ sensor errors

    def _field(self, which: int, p: np.ndarray) -> np.ndarray:
        """A smooth vector field (N, 3) of unit-ish amplitude over positions p (N, 3)."""
        k = self._field_modes["k"][which]
        ph = self._field_modes["phase"][which]
        amp = self._field_modes["amp"][which]
        out = np.zeros((len(p), 3))
        for m in range(3):
            out += np.sin(p @ k[m] + ph[m][0])[:, None] * amp[m][None, :]
        bound = np.linalg.norm(np.abs(amp).sum(axis=0))  # |out| <= 1 everywhere
        return out / (bound + 1e-12)

    def metal_weight(self, p_world_m: np.ndarray) -> np.ndarray:
        """The metal zone's share of its peak bend at world positions (N, 3): 1 at its
        centre, a Gaussian of the distance."""
        d2 = np.sum((np.asarray(p_world_m) - self.site.metal_zone_m) ** 2, axis=1)
        return np.exp(-0.5 * d2 / self.site.metal_zone_sigma_m**2)

    def magnetic_errors(
        self, T_tx_rx: np.ndarray, T_world_rx: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Deterministic distortion (pos, rotvec) and noise sigmas (pos, rot) per reading."""
        mag = self.magnetic
        p_tx = T_tx_rx[:, :3, 3]
        rng_m = np.linalg.norm(p_tx, axis=1)
        ratio = rng_m / mag.ref_range_m
        sig_p = mag.pos_sigma_m * ratio**mag.pos_exponent
        sig_r = mag.rot_sigma_rad * ratio**mag.rot_exponent
        d_p = mag.field_pos_m * self._field(0, p_tx)
        d_r = mag.field_rot_rad * self._field(1, p_tx)
        p_world = T_world_rx[:, :3, 3]
        w = self.metal_weight(p_world)[:, None]
        d_p = d_p + w * mag.metal_pos_m * _unit(self._field(2, p_world) + [0.3, 0.2, 0.1])
        d_r = d_r + w * mag.metal_rot_rad * _unit(self._field(3, p_world) + [0.1, 0.3, 0.2])
        return d_p, d_r, sig_p, sig_r


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
