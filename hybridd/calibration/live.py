"""Live precalibration: collect both streams, find the stations, solve, say what is missing.

The user sets the fixture down at a station, holds it still, moves it to the
next one with a rotation about another axis, and so on (the seed paper's
precalibration, Fig. 2). This collector keeps every laser fixture pose
(registered from three or more PTs) and every reference-receiver reading
with their host times, finds the still windows in both streams
(`still.still_windows`), and solves AX = ZB on the averaged station poses
(`handeye.calibrate`). Between stations it tells the user what the solver
would say: too few stations, rotations about one axis only, or the
accuracy reached so far. Pure: the CLI feeds it and prints its status.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hybridd.calibration.errors import CalibrationError
from hybridd.calibration.handeye import HandEyeResult, calibrate
from hybridd.calibration.noise import SensorNoise
from hybridd.calibration.still import StillWindow, still_windows
from hybridd.geometry.fixture import FixtureGeometry, TooFewTranspondersError

LASER_STATION_NOISE = SensorNoise(rot_deg=0.02, trans_mm=0.05)
# The static field distortion does not average out at a station, so a station's
# magnetic pose is worth what the residuals say, not what the white noise says:
# by default the solver weighs with typical figures and scales the covariance by
# the residuals (chi-square over degrees of freedom).


@dataclass(slots=True)
class Progress:
    """What the user is told after each look at the data."""

    stations: int
    still_now: bool
    result: HandEyeResult | None = None
    hint: str = ""
    done: bool = False


@dataclass(slots=True)
class StationCollector:
    fixture: FixtureGeometry
    reference_address: int = 1
    laser_sigma_m: float = 0.0002
    laser_noise: SensorNoise = LASER_STATION_NOISE
    magnetic_noise: SensorNoise | None = None
    min_stations: int = 6
    target_rot_deg: float = 0.1
    target_trans_mm: float = 0.5
    t_laser_ns: list[int] = field(default_factory=list)
    T_beacon_fixture: list[np.ndarray] = field(default_factory=list)
    t_magnetic_ns: list[int] = field(default_factory=list)
    T_transmitter_refrx: list[np.ndarray] = field(default_factory=list)
    # stations followed by another: final (`stations`); looked for again only after them
    _settled: list[StillWindow] = field(default_factory=list)
    # the last solve, by the spans of the stations it had: while the fixture moves between
    # stations nothing changes, and a solve costs some 50 ms of the event loop
    _solved: tuple[tuple[tuple[int, int], ...], HandEyeResult | CalibrationError] | None = None

    def add_laser(self, t_ns: int, pts_by_id: dict[int, tuple[float, float, float]]) -> bool:
        """One laser cycle's valid PTs (beacon frame, m); True if it gave a fixture pose."""
        mask = np.array([i in pts_by_id for i in self.fixture.ids])
        if mask.sum() < 3:
            return False
        pts = np.full((len(self.fixture.ids), 3), np.nan)
        for k, i in enumerate(self.fixture.ids):
            if i in pts_by_id:
                pts[k] = pts_by_id[i]
        try:
            fix = self.fixture.register(pts, mask, sigma_m=self.laser_sigma_m)
        except TooFewTranspondersError:
            return False
        if not fix.consistent:
            return False
        self.t_laser_ns.append(t_ns)
        self.T_beacon_fixture.append(fix.T_beacon_fixture)
        return True

    def add_magnetic(self, t_ns: int, address: int, T_tx_rx: np.ndarray) -> None:
        if address == self.reference_address:
            self.t_magnetic_ns.append(t_ns)
            self.T_transmitter_refrx.append(T_tx_rx)

    def stations(self) -> list[StillWindow]:
        """The still windows of everything collected so far: those `still_windows` finds in
        the whole streams, at a cost that does not grow with the session.

        The CLI asks every second. A station followed by another cannot change
        any more (the grid points that end it have all their samples), so it is
        kept, and only the streams from its end on are searched again, on the
        whole streams' grid. The grid points between its trimmed end and its
        last still point, whose smoothing windows the shorter streams cut, give
        a span of negative length; from the next one on each smoothing window
        is whole, so the same windows come out (the running sums start
        elsewhere: a speed within rounding of a threshold could tip, none has).
        """
        if len(self.t_laser_ns) < 40 or len(self.t_magnetic_ns) < 40:
            return []
        origin = max(self.t_laser_ns[0], self.t_magnetic_ns[0])
        tl = np.array(self.t_laser_ns)
        tm = np.array(self.t_magnetic_ns)
        kl = km = 0  # the first search takes everything: the samples one stream has before
        # the other's first are in the smoothing windows of the first grid points
        if self._settled:
            since = self._settled[-1].end_ns
            kl, km = int(np.searchsorted(tl, since)), int(np.searchsorted(tm, since))
        if kl == len(tl) or km == len(tm):
            return list(self._settled)
        fresh = still_windows(
            tl[kl:],
            np.array(self.T_beacon_fixture[kl:]),
            tm[km:],
            np.array(self.T_transmitter_refrx[km:]),
            grid_origin_ns=origin,
        )
        self._settled += fresh[:-1]
        return self._settled + fresh[-1:]

    def solve(self, windows: list[StillWindow]) -> HandEyeResult:
        """X from the stations; raises `CalibrationError` saying what motion to add."""
        return calibrate(
            np.array([w.T_beacon_fixture for w in windows]),
            np.array([w.T_transmitter_refrx for w in windows]),
            laser=self.laser_noise,
            magnetic=self.magnetic_noise,
        )

    def progress(self, windows: list[StillWindow], now_ns: int) -> Progress:
        still_now = bool(windows) and windows[-1].end_ns >= now_ns - 700_000_000
        p = Progress(stations=len(windows), still_now=still_now)
        if len(windows) < 3:
            p.hint = "set the fixture down and hold it still; then the next station"
            return p
        spans = tuple((w.start_ns, w.end_ns) for w in windows)
        if self._solved is None or self._solved[0] != spans:
            try:
                self._solved = (spans, self.solve(windows))
            except CalibrationError as exc:
                self._solved = (spans, exc)
        r = self._solved[1]
        if isinstance(r, CalibrationError):
            p.hint = str(r)
            return p
        p.result = r
        good = r.sigma_rot_deg <= self.target_rot_deg and r.sigma_trans_mm <= self.target_trans_mm
        p.done = good and len(windows) >= self.min_stations
        if not p.done:
            p.hint = (
                f"expected accuracy {r.sigma_rot_deg:.3f} deg / {r.sigma_trans_mm:.2f} mm "
                f"(target {self.target_rot_deg} / {self.target_trans_mm}): add a station, "
                "rotated about another axis"
            )
        return p
