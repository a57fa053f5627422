"""Time offset between the streams during the walk; still windows and stations in the
calibration scenario, end to end through the solver."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hybridd.calibration import SensorNoise, calibrate, estimate_time_offset, still_windows
from hybridd.emulator.measurements import sample_laser, sample_magnetic
from hybridd.emulator.scenario import LASER_SIGMA_M, Scenario
from hybridd.geometry import FixtureGeometry, T_from_Rp, TooFewTranspondersError, pose_error

LASER_HZ, MAGNETIC_HZ = 45.0, 66.0
T0_NS = 1_000_000_000_000


def _streams(scenario: Scenario, seed: int):
    """Laser fixture poses (registered from noisy PTs, skipped when fewer than 3 are seen)
    and magnetic refrx poses, each on its own clock, stamped in ns."""
    rng = np.random.default_rng(seed)
    t_l = np.arange(0.0, scenario.seconds, 1 / LASER_HZ)
    block = sample_laser(scenario, t_l, rng)
    geo = FixtureGeometry(scenario.fixture_pts_m, (1, 2, 3))
    keep, T_bf = [], []
    for k in range(len(t_l)):
        try:
            fix = geo.register(block.pts_m[k], block.status[k] == "V", sigma_m=LASER_SIGMA_M)
        except TooFewTranspondersError:
            continue
        keep.append(k)
        T_bf.append(fix.T_beacon_fixture)
    t_m = np.arange(0.004, scenario.seconds, 1 / MAGNETIC_HZ)
    t_m = t_m + rng.normal(0.0, 2e-4, len(t_m))  # arrival jitter
    mag = sample_magnetic(scenario, t_m, np.ones(len(t_m), int), rng)
    R = Rotation.from_quat(mag.quat_wxyz, scalar_first=True).as_matrix()
    T_tr = T_from_Rp(R, mag.pos_m)
    ns = lambda t: T0_NS + np.round(np.asarray(t) * 1e9).astype(np.int64)  # noqa: E731
    return ns(t_l[keep]), np.array(T_bf), ns(t_m), T_tr


@pytest.fixture(scope="module")
def walk_streams():
    return _streams(Scenario("default", seconds=120.0, seed=1), seed=5)


@pytest.mark.parametrize("offset_ms", [7.3, -4.1])
def test_recovers_an_emulated_offset_during_the_walk(walk_streams, offset_ms):
    t_l, T_bf, t_m, T_tr = walk_streams
    late = t_m + round(offset_ms * 1e6)  # magnetic stamps late by offset_ms
    est = estimate_time_offset(t_l, T_bf, late, T_tr)
    assert abs(est.offset_ms - offset_ms) < 1.0, est
    assert est.correlation > 0.8 and est.overlap_s > 100


def test_offset_sign_convention(walk_streams):
    """Correcting the magnetic stamps by the estimate leaves (close to) no offset."""
    t_l, T_bf, t_m, T_tr = walk_streams
    late = t_m + 25_000_000
    est = estimate_time_offset(t_l, T_bf, late, T_tr)
    again = estimate_time_offset(t_l, T_bf, late - round(est.offset_ms * 1e6), T_tr)
    assert est.offset_ms > 20 and abs(again.offset_ms) < 0.3


@pytest.fixture(scope="module")
def calibration_run():
    sc = Scenario("calibration", seconds=61.0, seed=4)
    return sc, _streams(sc, seed=6)


def test_still_windows_find_every_station(calibration_run):
    sc, (t_l, T_bf, t_m, T_tr) = calibration_run
    windows = still_windows(t_l, T_bf, t_m, T_tr)
    truth = sc.station_windows_s
    assert len(windows) == len(truth)
    for w, (a, b) in zip(windows, truth, strict=True):
        start_s, end_s = (w.start_ns - T0_NS) / 1e9, (w.end_ns - T0_NS) / 1e9
        # inside the still span (the first station is still from t = 0, the last to the end)
        assert start_s >= a or a == truth[0][0]
        assert end_s <= b or b == truth[-1][1]
        assert w.seconds >= 1.0
        assert w.n_laser > 40 and w.n_magnetic > 60


def test_stations_from_the_emulator_calibrate_x(calibration_run):
    """End to end: averaged still windows -> solver -> the site's true X.

    The magnetic static field distortion (up to 3 mm / 0.5 deg, the same at a
    station for the whole window) does not average out: it is told to the
    solver as the magnetic sigma.
    """
    sc, (t_l, T_bf, t_m, T_tr) = calibration_run
    windows = still_windows(t_l, T_bf, t_m, T_tr)
    Tb = np.array([w.T_beacon_fixture for w in windows])
    Ta = np.array([w.T_transmitter_refrx for w in windows])
    r = calibrate(Tb, Ta, laser=SensorNoise(0.01, 0.02), magnetic=SensorNoise(0.3, 2.0))
    rot_deg, trans_mm = pose_error(r.X_fixture_refrx, sc.site.X_fixture_refrx)
    assert rot_deg < 0.3 and trans_mm < 1.5
    assert rot_deg < 3 * r.sigma_rot_deg and trans_mm < 3 * r.sigma_trans_mm
    assert not r.outlier.any()


def test_smoothed_speeds_are_those_of_scipys_rotation_mean(calibration_run):
    """The running-sum means give, grid point by grid point, what `Rotation.mean` and a
    plain position mean over each half window give."""
    from hybridd.calibration.still import _smoothed_speeds

    _, (t_l, T_bf, _, _) = calibration_run
    half = 500_000_000
    grid = np.arange(t_l[0], t_l[-1], 250_000_000)
    rot, lin = _smoothed_speeds(t_l, T_bf, grid, half)
    assert np.isfinite(rot).sum() > 0.9 * len(grid)
    for k in range(0, len(grid), 7):
        lo, mid, hi = np.searchsorted(t_l, [grid[k] - half, grid[k], grid[k] + half])
        if mid - lo < 2 or hi - mid < 2:
            assert np.isinf(rot[k]) and np.isinf(lin[k])
            continue
        Rb = Rotation.from_matrix(T_bf[lo:mid, :3, :3]).mean()
        Ra = Rotation.from_matrix(T_bf[mid:hi, :3, :3]).mean()
        dp = T_bf[mid:hi, :3, 3].mean(0) - T_bf[lo:mid, :3, 3].mean(0)
        assert rot[k] == pytest.approx((Rb.inv() * Ra).magnitude() / 0.5, abs=1e-9)
        assert lin[k] == pytest.approx(np.linalg.norm(dp) / 0.5, abs=1e-9)


def _looks(collector, streams, looks_ns):
    """At each look: the collector fed the streams' samples up to it; (look, laser and
    magnetic samples so far, the collector's stations)."""
    t_l, T_bf, t_m, T_tr = streams
    kl = km = 0
    for now in looks_ns:
        nl, nm = int(np.searchsorted(t_l, now)), int(np.searchsorted(t_m, now))
        collector.t_laser_ns += t_l[kl:nl].tolist()
        collector.T_beacon_fixture += list(T_bf[kl:nl])
        collector.t_magnetic_ns += t_m[km:nm].tolist()
        collector.T_transmitter_refrx += list(T_tr[km:nm])
        kl, km = nl, nm
        yield now, nl, nm, collector.stations()


def _spans(windows):
    return [(w.start_ns, w.end_ns, w.n_laser, w.n_magnetic) for w in windows]


def test_the_live_collectors_stations_are_those_of_the_whole_streams(calibration_run):
    """Asked every second, the collector searches only past its settled stations and gives,
    at every look, bit for bit the windows of the whole streams collected so far."""
    from hybridd.calibration.live import StationCollector

    sc, (t_l, T_bf, t_m, T_tr) = calibration_run
    collector = StationCollector(FixtureGeometry(sc.fixture_pts_m, (1, 2, 3)))
    looks = np.arange(T0_NS + 2_000_000_000, t_l[-1] + 1_000_000_000, 1_000_000_000)
    for k, (now, nl, nm, live) in enumerate(_looks(collector, (t_l, T_bf, t_m, T_tr), looks)):
        if k % 4 and k != len(looks) - 1:
            continue  # the whole streams' search, every fourth look and at the end
        whole = still_windows(t_l[:nl], T_bf[:nl], t_m[:nm], T_tr[:nm])
        assert _spans(live) == _spans(whole), now
        for a, b in zip(live, whole, strict=True):
            assert np.array_equal(a.T_beacon_fixture, b.T_beacon_fixture)
            assert np.array_equal(a.T_transmitter_refrx, b.T_transmitter_refrx)
    assert len(collector.stations()) == len(sc.station_windows_s)
    assert len(collector._settled) == len(sc.station_windows_s) - 1  # searched past them


def _stop_and_go(t_s: np.ndarray, moves_s: list[tuple[float, float]]) -> np.ndarray:
    """Fixture poses at `t_s`: still, but for a 0.3 rad turn and a 5 cm step in each
    (start, end) of `moves_s` (noise-free)."""
    turned = np.zeros(len(t_s))
    for k, (a, b) in enumerate(moves_s):
        turned += np.clip((t_s - a) / (b - a), 0.0, 1.0) * (1 + k % 2)
    axis = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    R = Rotation.from_rotvec(0.3 * turned[:, None] * axis).as_matrix()
    return T_from_Rp(R, 0.05 * turned[:, None] * np.array([1.0, 0.0, 0.0]))


@pytest.mark.parametrize(
    ("laser_hz", "laser_from_s", "magnetic_from_s", "moves_s", "stations"),
    [
        # the laser streams a second before the tracker does, moving until 0.95 s
        (45.0, 0.0, 1.0, [(0.5, 0.95), (5.0, 5.4), (9.0, 9.4), (13.0, 13.4)], 4),
        # a sparse laser, stations 3.5 s apart: 28 cycles past a settled station
        (8.0, 0.0, 0.0, [(2.6, 2.8), (6.1, 6.3), (9.6, 9.8), (13.1, 13.3)], 5),
    ],
)
def test_the_live_collector_agrees_with_the_whole_search_on_odd_streams(
    laser_hz, laser_from_s, magnetic_from_s, moves_s, stations
):
    from hybridd.calibration.live import StationCollector

    end_s = moves_s[-1][1] + 3.0
    t_l = np.arange(laser_from_s, end_s, 1 / laser_hz)
    t_m = np.arange(magnetic_from_s, end_s, 1 / MAGNETIC_HZ)
    T_bf, T_tr = _stop_and_go(t_l, moves_s), _stop_and_go(t_m, moves_s)
    t_l = T0_NS + np.round(t_l * 1e9).astype(np.int64)
    t_m = T0_NS + np.round(t_m * 1e9).astype(np.int64)
    collector = StationCollector(FixtureGeometry(np.eye(3), (1, 2, 3)))
    seen = []
    looks = T0_NS + np.arange(1.5e9, end_s * 1e9 + 0.25e9, 0.25e9).astype(np.int64)
    for now, nl, nm, live in _looks(collector, (t_l, T_bf, t_m, T_tr), looks):
        if nl < 40 or nm < 40:
            assert live == []
            continue
        whole = still_windows(t_l[:nl], T_bf[:nl], t_m[:nm], T_tr[:nm])
        assert _spans(live) == _spans(whole), (now - T0_NS) / 1e9
        seen.append(len(live))
    # never fewer at a later look; every still span long enough is a station
    assert seen == sorted(seen) and seen[-1] == stations, seen


def test_the_live_collector_solves_again_only_when_its_stations_changed(calibration_run):
    from hybridd.calibration.live import StationCollector

    class Counting(StationCollector):
        solves = 0

        def solve(self, windows):
            type(self).solves += 1
            return super().solve(windows)

    sc, streams = calibration_run
    collector = Counting(FixtureGeometry(sc.fixture_pts_m, (1, 2, 3)))
    looks = np.arange(T0_NS + 2_000_000_000, streams[0][-1] + 1_000_000_000, 1_000_000_000)
    changed, hints = 0, []
    previous = None
    for now, _, _, live in _looks(collector, streams, looks):
        spans = _spans(live)
        changed += len(live) >= 3 and spans != previous
        previous = spans
        p = collector.progress(live, int(now))
        hints.append((p.stations, p.hint, p.result is None))
    assert 0 < Counting.solves == changed < len(looks)  # moving between stations: no solve
    # and what it says is what a fresh solve says
    fresh = StationCollector(collector.fixture).progress(live, int(now))
    assert hints[-1] == (fresh.stations, fresh.hint, fresh.result is None)


def test_a_live_streams_settling_second_and_backward_stamps_are_left_out():
    from hybridd.calibration.time_offset import settled

    t = np.array([0, 400, 900, 1000, 1100, 1050, 1200], np.int64) * 1_000_000
    T = np.arange(len(t))
    kept_t, kept_T = settled(t, T, skip_s=1.0)
    assert kept_t.tolist() == [1_000_000_000, 1_100_000_000, 1_200_000_000]
    assert kept_T.tolist() == [3, 4, 6]  # 1050 ms came after 1100 ms: out


def test_the_offsets_uncertainty_from_its_stretches(walk_streams):
    from hybridd.calibration.time_offset import offset_uncertainty_ms

    t_l, T_bf, t_m, T_tr = walk_streams
    late = t_m + 7_300_000
    stderr_ms, pieces = offset_uncertainty_ms(t_l, T_bf, late, T_tr)
    assert len(pieces) == 4 and all(abs(x - 7.3) < 2.0 for x in pieces), pieces
    assert 0 < stderr_ms < 1.0  # calibrate goes by an offset this sure (MAX_STDERR_MS)
    est = estimate_time_offset(t_l, T_bf, late, T_tr)
    assert abs(est.offset_ms - 7.3) < 2 * stderr_ms + 0.3  # the truth within its spread
