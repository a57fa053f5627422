"""Clock mapping recovers the emulated devices' measurement instants from arrivals."""

from __future__ import annotations

import numpy as np
import pytest

from hybridd.drivers import DriverOptions, make_driver
from hybridd.emulator.offline import capture
from hybridd.emulator.shopfloor import ShopFloorOptions
from hybridd.records import LaserCycle, MagneticRecord
from hybridd.timebase import EnvelopeFit, LaserClock, SlotClock


@pytest.fixture(scope="module")
def session():
    drivers = {
        "laser": make_driver(DriverOptions("lbt1")),
        "magnetic": make_driver(DriverOptions("ascension", settle_s=0.0)),
    }
    cap = capture(
        ShopFloorOptions(seconds=20.0, seed=3),
        {k: d.startup for k, d in drivers.items()},
        {k: d.decoder for k, d in drivers.items()},
        poses=False,
    )
    assert all(r.ok for r in cap.startup.values())
    return cap, drivers


def _delays(n: int, kind: str, rng: np.random.Generator) -> np.ndarray:
    if kind == "pty":  # a few hundred microseconds, one-sided
        return rng.exponential(300e3, n)
    # FTDI latency timer: bytes wait for the next 16 ms tick
    return 16e6 - np.mod(np.arange(n) * 7.3e6, 16e6)


@pytest.mark.parametrize("kind", ["pty", "ftdi"])
def test_laser_epochs_from_the_controller_clock(session, kind):
    cap, drivers = session
    truth = {e["seq"]: e for e in cap.truth if e["type"] == "laser"}
    decoder = drivers["laser"].decoder.__class__()
    clock = LaserClock(latency_ns=2_000_000, byte_ns=86806)
    delays = _delays(len(cap.chunks["laser"]), kind, np.random.default_rng(1))
    errors = []
    for (t, data), d in zip(cap.chunks["laser"], delays, strict=True):
        decoder.receive_data(data, t + int(d))
        for ev in decoder.drain():
            if isinstance(ev, LaserCycle):
                errors.append(clock.epoch_ns(ev) - truth[ev.seq]["t_ns"])
    late = np.abs(errors[200:]) / 1e3  # after the first few seconds of fitting
    assert np.median(late) < 100 if kind == "pty" else np.median(late) < 300
    # the drift itself is known to ~10 ppm over a few seconds; what matters is the time error
    assert clock.drift_ppm == pytest.approx(-37.0, abs=12.0 if kind == "pty" else 60.0)


@pytest.mark.parametrize("kind", ["pty", "ftdi"])
def test_magnetic_instants_from_the_slot_cycle(session, kind):
    cap, _ = session
    truth = [e for e in cap.truth if e["type"] == "magnetic"]
    decoder = make_driver(DriverOptions("ascension")).decoder
    clock = SlotClock(
        [1, 2, 3], slot_ns=5_000_000, latency_ns=2_500_000, byte_ns=86806, record_bytes=15
    )
    delays = _delays(len(cap.chunks["magnetic"]), kind, np.random.default_rng(2))
    errors = []
    for (t, data), d in zip(cap.chunks["magnetic"], delays, strict=True):
        decoder.receive_data(data, t + int(d))
        for ev in decoder.drain():
            assert isinstance(ev, MagneticRecord)
            errors.append(clock.measured_ns(ev) - truth[len(errors)]["t_ns"])
    late = np.abs(errors[1000:]) / 1e3
    assert np.median(late) < 100 if kind == "pty" else np.median(late) < 600


def test_lost_cycles_keep_the_slot_numbers_right():
    clock = SlotClock([1, 2, 3], slot_ns=5_000_000, latency_ns=0, byte_ns=0, record_bytes=15)
    t = 10**12
    out = []
    for j in list(range(0, 30)) + list(range(36, 60)):  # two cycles lost in the middle
        rec = MagneticRecord(
            address=1 + j % 3, pos_m=(0, 0, 0), quat_wxyz=(1, 0, 0, 0), t_rx_ns=t + j * 5_000_000
        )
        out.append(clock.measured_ns(rec, maybe_lost=(j == 36)) - t)
    assert out[-1] == pytest.approx(59 * 5_000_000, abs=1000)


def test_envelope_ignores_late_arrivals():
    fit = EnvelopeFit(nominal_ns_per_unit=1000.0)
    rng = np.random.default_rng(0)
    for k in range(600):
        fit.add(k * 22000, 5_000_000 + int(k * 22000 * 1000 * (1 - 20e-6) + rng.exponential(2e6)))
    assert fit.host_ns(600 * 22000) == pytest.approx(
        5_000_000 + 600 * 22000 * 1000 * (1 - 20e-6), abs=200e3
    )


class _ReferenceEnvelopeFit:
    """The envelope fit as first written (argsort, array_split, np.percentile at every
    refit): the fast paths of `EnvelopeFit` must give its line bit for bit."""

    def __init__(self, nominal_ns_per_unit: float, window: int = 256) -> None:
        self.nominal = float(nominal_ns_per_unit)
        self._dev = np.zeros(window)
        self._host = np.zeros(window)
        self._n = self._i = self._since_fit = 0
        self._window = window
        self._origin_dev, self._origin_host = 0.0, 0
        self.slope, self.offset_ns = self.nominal, 0.0
        self._refit_every = max(16, window // 16)

    def reset(self) -> None:
        self._n = self._i = self._since_fit = 0
        self.slope = self.nominal

    def add(self, device_t: float, host_ns: int) -> None:
        if self._n == 0:
            self._origin_dev, self._origin_host = float(device_t), int(host_ns)
            self.offset_ns = 0.0
        self._dev[self._i] = device_t - self._origin_dev
        self._host[self._i] = host_ns - self._origin_host
        self._i = (self._i + 1) % self._window
        self._n = min(self._n + 1, self._window)
        self._since_fit += 1
        if self._n <= 8 or self._since_fit >= self._refit_every:
            self._fit()
        else:
            resid = (host_ns - self._origin_host) - self.slope * (device_t - self._origin_dev)
            self.offset_ns = min(self.offset_ns, resid)

    def _fit(self) -> None:
        self._since_fit = 0
        d, h = self._dev[: self._n], self._host[: self._n]
        span = d.max() - d.min() if self._n > 1 else 0.0
        if self._n >= 32 and span > 0:
            order = np.argsort(d)
            resid = h - self.nominal * d
            low = np.array([b[np.argmin(resid[b])] for b in np.array_split(order, 8)])
            dl, hl = d[low], h[low]
            dm, hm = dl.mean(), hl.mean()
            denom = np.dot(dl - dm, dl - dm)
            if denom > 0:
                slope = float(np.dot(dl - dm, hl - hm) / denom)
                if abs(slope / self.nominal - 1.0) < 1e-3:
                    self.slope = slope
        resid = h - self.slope * d
        self.offset_ns = float(np.percentile(resid, 0.5)) if self._n >= 32 else float(resid.min())


def _device_times(kind: str, n: int, rng: np.random.Generator) -> list[int]:
    if kind == "rising":  # a cycle counter or slot number, with a lost stretch
        steps = rng.choice([1, 1, 1, 2, 7], n)
    else:  # repeats and steps back now and then: the fit's sorting path
        steps = rng.choice([1, 1, 1, 1, 0, -3], n)
    return np.cumsum(steps).tolist()


@pytest.mark.parametrize("window", [256, 1024, 100])
@pytest.mark.parametrize("kind", ["rising", "disordered"])
@pytest.mark.parametrize("delays", ["pty", "ftdi"])
def test_envelope_fit_is_bit_for_bit_the_sorting_fit(window, kind, delays):
    rng = np.random.default_rng(window)
    n = 4 * window + 300
    unit_ns = 5_000_000.0
    dev = _device_times(kind, n, rng)
    late = _delays(n, delays, rng)
    fit, ref = EnvelopeFit(unit_ns, window=window), _ReferenceEnvelopeFit(unit_ns, window=window)
    sorting = 0  # arrivals after which the window was not in rising order
    for j, (t, d) in enumerate(zip(dev, late, strict=True)):
        if j == n // 2:  # a restart: the fit starts again from a new origin
            fit.reset()
            ref.reset()
        host_ns = 10**15 + int(t * unit_ns * (1 + 30e-6) + d)
        fit.add(t, host_ns)
        ref.add(t, host_ns)
        assert (fit.slope, fit.offset_ns) == (ref.slope, ref.offset_ns), j
        sorting += fit._rising < fit._n
    assert fit.host_ns(dev[-1] + 3) == ref._origin_host + round(
        ref.offset_ns + ref.slope * (dev[-1] + 3 - ref._origin_dev)
    )
    assert (sorting > 0) == (kind == "disordered")  # both ways of fitting were taken


def test_low_percentile_is_numpys():
    from hybridd.timebase.envelope import _low_percentile

    rng = np.random.default_rng(5)
    for n in [32, 33, 100, 255, 256, 1000, 1024]:
        for _ in range(20):
            values = rng.normal(0.0, 1e6, n).round(rng.integers(0, 3))  # ties too
            for q in (0.5, 1.0, 37.0, 99.9):
                assert _low_percentile(values, q) == float(np.percentile(values, q))


def _slot_stream(n: int, lost: set[int], delay_ns) -> list[tuple[MagneticRecord, int]]:
    """Records of a three-receiver tracker (5 ms slots), those in `lost` never sent, each
    arriving `delay_ns(j, t)` after its slot; (record, its true slot time)."""
    t0 = 10**12
    out = []
    for j in range(n):
        if j in lost:
            continue
        t = t0 + j * 5_000_000
        rec = MagneticRecord(1 + j % 3, (0, 0, 0), (1, 0, 0, 0), t + int(delay_ns(j, t)))
        out.append((rec, t))
    return out


def _ftdi(j: int, t: int) -> int:  # bytes wait for the adapter's next 16 ms tick
    return -t % 16_000_000


@pytest.mark.parametrize("lost", [range(600, 603), range(600, 660)], ids=["a cycle", "300 ms"])
def test_whole_cycles_lost_unflagged_are_caught_up_with(lost):
    """A tracker that skips whole records (a line too slow for it) leaves the framing
    intact, so nothing flags the loss: once every record of `LATE_WINDOW_NS` lags the
    fitted cycle, the numbering catches up. Before, the readings after such a loss were
    stamped early (a cycle, or 300 ms) for the fit's whole window, seconds."""
    from hybridd.timebase.slot_clock import LATE_WINDOW_NS

    clock = SlotClock([1, 2, 3], slot_ns=5_000_000, latency_ns=0, byte_ns=0, record_bytes=15)
    stream = _slot_stream(1400, set(lost), _ftdi)
    errors_ms = [(clock.measured_ns(rec) - t) / 1e6 for rec, t in stream]
    after = [e for (rec, t), e in zip(stream, errors_ms, strict=True)
             if t > 10**12 + lost[-1] * 5_000_000 + LATE_WINDOW_NS + 50_000_000]  # fmt: skip
    assert clock.silent_losses == 1
    assert len(after) > 500 and max(abs(e) for e in after) < 17.0  # the adapter's own tick
    assert abs(np.median(after)) < 1.0


@pytest.mark.parametrize("kind", ["ftdi", "pty", "a stall"])
def test_late_arrivals_alone_are_no_loss(kind):
    """The adapter's 16 ms tick, a pty's jitter, a host that stalls for 150 ms and then
    delivers everything at once: no cycle is taken for lost."""
    rng = np.random.default_rng(4)

    def delay(j: int, t: int) -> int:
        if kind == "ftdi":
            return _ftdi(j, t)
        if kind == "pty":
            return int(rng.exponential(300e3))
        stalled = 1000 <= j < 1030  # 150 ms of records, delivered when the stall ends
        return (1030 - j) * 5_000_000 if stalled else int(rng.exponential(300e3))

    clock = SlotClock([1, 2, 3], slot_ns=5_000_000, latency_ns=0, byte_ns=0, record_bytes=15)
    for rec, _ in _slot_stream(2000, set(), delay):
        clock.measured_ns(rec)
    assert clock.silent_losses == 0
