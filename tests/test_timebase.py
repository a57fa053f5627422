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
