"""End to end on pseudo-terminals: `hybridd simulate` in a child process, the real transport.

What the foundation issue asks: at least 10 s read from both emulators at the
real rates, record counts that match what the emulators sent, values that
match the ground truth within quantisation, and an unplug and replug that is
reported and recovered from.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import logging
import os
import tty

import numpy as np
import pytest
import uvloop
from e2e_helpers import make_reader, start_simulator, until

from hybridd.drivers import DriverOptions
from hybridd.records import LaserCycle, MagneticRecord

pytestmark = pytest.mark.e2e

POS_QUANTUM_M = 4 * 36 * 0.0254 / 32768  # 14 bits carried of a 36-inch full scale word
QUAT_QUANTUM = 4 / 32768


def _span_s(events: list[object], kind: type) -> float:
    ts = [e.t_rx_ns for e in events if isinstance(e, kind)]
    return (ts[-1] - ts[0]) / 1e9 if len(ts) > 1 else 0.0


def _decodes_to(r: MagneticRecord, e: dict) -> bool:
    p_sent, q_sent = np.array(e["sent_pose_tx"][:3]), np.array(e["sent_pose_tx"][3:])
    q = np.array(r.quat_wxyz)
    return bool(
        np.abs(np.array(r.pos_m) - p_sent).max() <= POS_QUANTUM_M
        and min(np.abs(q - q_sent).max(), np.abs(q + q_sent).max()) <= 2 * QUAT_QUANTUM
    )


def _match_magnetic(records: list[MagneticRecord], truth: list[dict]) -> dict[int, list]:
    """Pair decoded records with sent ones, per address, in order.

    Each decoded record is paired with the next sent record of its address
    (sent within 50 ms of its arrival) that it decodes to, or with None.
    """
    pairs: dict[int, list] = {}
    by_addr: dict[int, list[dict]] = {}
    for e in truth:
        if e["type"] == "magnetic":
            by_addr.setdefault(e["address"], []).append(e)
    cursor: dict[int, int] = {}
    for r in records:
        sent = by_addr[r.address]
        j = cursor.get(r.address)
        if j is None:
            j = bisect.bisect_left([e["t_write_ns"] for e in sent], r.t_rx_ns - 50_000_000)
        match = None
        k = j
        while k < len(sent) and sent[k]["t_write_ns"] <= r.t_rx_ns + 50_000_000:
            if _decodes_to(r, sent[k]):
                match = sent[k]
                j = k + 1
                break
            k += 1
        cursor[r.address] = j
        pairs.setdefault(r.address, []).append((r, match))
    return pairs


def test_reads_both_emulators_at_real_rates_and_matches_truth(tmp_path):
    async def main():
        sim = await start_simulator(tmp_path, "--seconds", "30", "--seed", "5")
        laser = make_reader("laser", sim.ports["laser"], DriverOptions("lbt1"))
        magnetic = make_reader("magnetic", sim.ports["magnetic"], DriverOptions("ascension"))
        laser.start()
        magnetic.start()
        await until(
            lambda: (
                _span_s(laser.events, LaserCycle) >= 10.5
                and _span_s(magnetic.events, MagneticRecord) >= 10.5
            ),
            timeout_s=25.0,
            what="10.5 s of records from both devices",
        )
        await laser.stop()
        await magnetic.stop()
        truth = await sim.stop()
        return laser, magnetic, truth

    laser, magnetic, truth = uvloop.run(main())

    # ---- laser: every cycle sent while we read was decoded, and decoded exactly
    cycles = [e for e in laser.events if isinstance(e, LaserCycle)]
    sent = {e["seq"]: e for e in truth if e["type"] == "laser"}
    t_first, t_last = cycles[0].t_rx_ns, cycles[-1].t_rx_ns
    sent_in_window = [s for s in sent.values() if t_first - 5e6 <= s["t_write_ns"] <= t_last - 5e6]
    got = {c.seq for c in cycles}
    assert {s["seq"] for s in sent_in_window} <= got
    assert laser.port.stats.decoder.crc_errors == 0 and laser.port.stats.decoder.lost_cycles == 0
    for c in cycles:
        s = sent[c.seq]
        assert c.t_us == s["t_us"]
        assert "".join(f.status for f in c.fixes) == s["status"]
        for f, p_sent in zip(c.fixes, s["sent_pts_beacon_m"], strict=True):
            if f.status == "V":
                assert np.allclose(f.pos_m, p_sent, atol=0.5e-5 + 1e-9)
            else:
                assert f.pos_m is None
    rate = (len(cycles) - 1) * 1e9 / (t_last - t_first)
    assert rate == pytest.approx(1e6 / 22000, rel=2e-3)
    lateness_ms = np.array([c.t_rx_ns - sent[c.seq]["t_write_ns"] for c in cycles]) / 1e6
    assert np.median(lateness_ms) < 2.0  # stamped on arrival of the last byte

    # ---- magnetic: every record of every receiver, at 200/3 Hz, within quantisation
    records = [e for e in magnetic.events if isinstance(e, MagneticRecord)]
    pairs = _match_magnetic(records, truth)
    assert sorted(pairs) == [1, 2, 3]
    for addr, matched in pairs.items():
        recs = [r for r, _ in matched]
        assert all(s is not None for _, s in matched), f"rx{addr}: a record matches nothing sent"
        sent_ids = {id(s) for _, s in matched}
        assert len(sent_ids) == len(recs), f"rx{addr}: two records matched one sent record"
        t0, t1 = recs[0].t_rx_ns, recs[-1].t_rx_ns
        sent_addr = [
            e
            for e in truth
            if e["type"] == "magnetic"
            and e["address"] == addr
            and t0 - 2e6 <= e["t_write_ns"] <= t1 - 5e6
        ]
        assert {id(e) for e in sent_addr} <= sent_ids, f"rx{addr}: records lost"
        rate = (len(recs) - 1) * 1e9 / (t1 - t0)
        assert rate == pytest.approx(200 / 3, rel=2e-3)
    c = magnetic.port.stats.decoder
    assert c.phase_errors == 0 and c.address_errors == 0 and c.discarded_bytes == 0


def test_unplug_is_reported_within_1_s_and_reading_resumes_after_replug(tmp_path):
    async def main():
        sim = await start_simulator(tmp_path, "--seconds", "40", "--seed", "6")
        readers = {
            "laser": make_reader("laser", sim.ports["laser"], DriverOptions("lbt1")),
            "magnetic": make_reader("magnetic", sim.ports["magnetic"], DriverOptions("ascension")),
        }
        for r in readers.values():
            r.start()
        results = {}
        for name, reader in readers.items():
            kind = LaserCycle if name == "laser" else MagneticRecord
            await until(
                lambda r=reader, k=kind: sum(isinstance(e, k) for e in r.events) > 20,
                10.0,
                f"{name} streaming",
            )
            assert (await sim.command(f"unplug {name}"))["ok"] == "unplug"
            t_unplug = len(reader.states)
            took = await until(
                lambda r=reader, n=t_unplug: any(
                    s in ("disconnected", "silent") for _, s in r.states[n:]
                ),
                1.0,
                f"{name} reported",
            )
            st = reader.port.stats
            await until(lambda s=st: s.last_error.startswith("cannot open"), 5.0, "a reopen")
            unplugged_error = st.last_error  # the OS's reason, not pyserial's text
            n_before = sum(isinstance(e, kind) for e in reader.events)
            assert (await sim.command(f"replug {name}"))["ok"] == "replug"
            await until(
                lambda r=reader, k=kind, n=n_before: (
                    sum(isinstance(e, k) for e in r.events) > n + 20
                ),
                10.0,
                f"{name} streaming again",
            )
            # streaming again: the open failure is over, the rates are this session's
            rates = [t.rate_hz() for t in st.sources.values()]
            results[name] = (took, st.reconnects, st.state, unplugged_error, st.last_error, rates)
        for r in readers.values():
            await r.stop()
        await sim.stop()
        return results

    results = uvloop.run(main())
    for name, (took, reconnects, state, unplugged, error, rates) in results.items():
        assert took < 1.0, name
        assert reconnects >= 1, name
        assert state == "streaming", name
        assert unplugged == "cannot open: No such file or directory", (name, unplugged)
        assert not error.startswith("cannot open"), (name, error)
        nominal = 45.45 if name == "laser" else 200 / 3
        assert rates and all(r > 0.8 * nominal for r in rates), (name, rates)


def _silent_pty() -> tuple[int, int, str]:
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    return master, slave, os.ttyname(slave)


@pytest.mark.parametrize("protocol", ["lbt1", "ascension"])
def test_silent_port_is_reported_and_retried_without_crashing(protocol, caplog):
    master, slave, path = _silent_pty()

    async def main():
        reader = make_reader(protocol, path, DriverOptions(protocol, timeout_s=0.2, settle_s=0.0))
        reader.start()
        await until(lambda: reader.port.stats.startup_failures >= 2, 5.0, "two failed start-ups")
        assert not reader.task.done()
        await reader.stop()
        return reader

    with caplog.at_level(logging.WARNING, logger="hybridd.transport"):
        reader = uvloop.run(main())
    os.close(master)
    os.close(slave)
    assert "no reply" in reader.port.stats.last_error
    assert any("start-up failed: no reply" in m and path in m for m in caplog.messages)


@pytest.mark.parametrize("protocol", ["lbt1", "ascension"])
def test_garbage_only_port_is_counted_and_reported(protocol, caplog):
    """A device at the wrong baud rate looks like random bytes to the host."""
    master, slave, path = _silent_pty()
    os.set_blocking(master, False)
    rng = np.random.default_rng(11)

    async def main():
        loop = asyncio.get_running_loop()

        def spew():
            noise = rng.integers(0, 256, 64, dtype=np.uint8).tobytes().replace(b"$", b"#")
            with contextlib.suppress(BlockingIOError):
                os.write(master, noise)
            handle[0] = loop.call_later(0.005, spew)

        handle = [loop.call_soon(spew)]
        reader = make_reader(protocol, path, DriverOptions(protocol, timeout_s=0.2, settle_s=0.0))
        reader.start()
        await until(lambda: reader.port.stats.startup_failures >= 2, 8.0, "two failed start-ups")
        handle[0].cancel()
        await reader.stop()
        return reader

    with caplog.at_level(logging.WARNING, logger="hybridd.transport"):
        reader = uvloop.run(main())
    os.close(master)
    os.close(slave)
    c = reader.port.stats.decoder
    assert c.discarded_bytes > 0 or c.malformed > 0 or c.phase_errors > 0
    assert c.records == 0
    assert reader.port.stats.last_error.startswith("start-up failed")
    assert any("start-up failed" in m for m in caplog.messages)


def test_line_noise_is_counted_and_clean_records_still_arrive(tmp_path):
    async def main():
        sim = await start_simulator(
            tmp_path, "--seconds", "20", "--seed", "8", "--line-noise", "0.0005"
        )
        laser = make_reader("laser", sim.ports["laser"], DriverOptions("lbt1"))
        magnetic = make_reader("magnetic", sim.ports["magnetic"], DriverOptions("ascension"))
        laser.start()
        magnetic.start()
        await until(
            lambda: (
                _span_s(laser.events, LaserCycle) >= 6
                and _span_s(magnetic.events, MagneticRecord) >= 6
            ),
            20.0,
            "6 s of records",
        )
        await laser.stop()
        await magnetic.stop()
        return laser, magnetic, await sim.stop()

    laser, magnetic, truth = uvloop.run(main())
    cycles = [e for e in laser.events if isinstance(e, LaserCycle)]
    sent = {e["seq"]: e for e in truth if e["type"] == "laser"}
    t_first, t_last = cycles[0].t_rx_ns, cycles[-1].t_rx_ns
    clean = [
        s
        for s in sent.values()
        if t_first <= s["t_write_ns"] <= t_last - 5e6 and not s.get("corrupted")
    ]
    got = {c.seq for c in cycles}
    assert {s["seq"] for s in clean} <= got  # CRC-16: a clean sentence is never lost
    for c in cycles:  # and no corrupted one gets through
        s = sent[c.seq]
        assert "".join(f.status for f in c.fixes) == s["status"]
    lc = laser.port.stats.decoder
    assert lc.crc_errors + lc.malformed + lc.discarded_bytes > 0

    records = [e for e in magnetic.events if isinstance(e, MagneticRecord)]
    pairs = _match_magnetic(records, truth)
    unmatched = [r for matched in pairs.values() for r, s in matched if s is None]
    assert len(unmatched) <= 0.03 * len(records)
    corrupted = [e for e in truth if e["type"] == "magnetic" and e.get("corrupted")]
    for r in unmatched:  # a record that decodes to nothing sent is an undetectable corruption
        assert any(abs(e["t_write_ns"] - r.t_rx_ns) < 50e6 for e in corrupted), r
    clean_sent = [
        e
        for e in truth
        if e["type"] == "magnetic"
        and not e.get("corrupted")
        and records[0].t_rx_ns <= e["t_write_ns"] <= records[-1].t_rx_ns - 5e6
    ]
    assert len(records) >= 0.95 * len(clean_sent)
    mc = magnetic.port.stats.decoder
    assert mc.phase_errors + mc.discarded_bytes + mc.address_errors > 0


def test_hung_device_is_reported_silent_and_restarted_when_it_answers_again(tmp_path):
    async def main():
        sim = await start_simulator(tmp_path, "--seconds", "40", "--seed", "9")
        reader = make_reader("laser", sim.ports["laser"], DriverOptions("lbt1", timeout_s=0.3))
        reader.start()
        await until(
            lambda: sum(isinstance(e, LaserCycle) for e in reader.events) > 20,
            10.0,
            "laser streaming",
        )
        await sim.command("mute laser")
        n = len(reader.states)
        took = await until(
            lambda: any(s == "silent" for _, s in reader.states[n:]), 2.0, "silence reported"
        )
        await until(lambda: reader.port.stats.startup_failures >= 1, 5.0, "a failed restart")
        count = sum(isinstance(e, LaserCycle) for e in reader.events)
        await sim.command("unmute laser")
        await until(
            lambda: sum(isinstance(e, LaserCycle) for e in reader.events) > count + 20,
            10.0,
            "streaming again",
        )
        stats = reader.port.stats
        state = stats.state
        await reader.stop()
        await sim.stop()
        return took, stats, state

    took, stats, state = uvloop.run(main())
    assert took <= 1.3  # the 1 s silence timeout plus one watchdog poll
    assert stats.silences >= 1 and state == "streaming"
    assert stats.state == "stopped"  # and said so once its task was cancelled
    assert "silent for 1 s" in stats.last_error or stats.last_error.startswith("start-up failed")


def test_a_host_that_skips_the_start_up_gets_no_data(tmp_path):
    import serial

    async def main():
        sim = await start_simulator(tmp_path, "--seconds", "20")
        got = {}
        for name in ("laser", "magnetic"):
            with serial.Serial(sim.ports[name], 115200, timeout=0.5) as port:
                got[name] = port.read(4096)
        await sim.stop()
        return got

    got = uvloop.run(main())
    assert got == {"laser": b"", "magnetic": b""}


def test_rate_per_receiver_is_200_over_k_hz_with_many_receivers(tmp_path):
    async def main():
        sim = await start_simulator(tmp_path, "--seconds", "30", "--receivers", "8")
        reader = make_reader(
            "magnetic",
            sim.ports["magnetic"],
            DriverOptions("ascension", addresses=tuple(range(1, 9))),
        )
        reader.start()
        await until(lambda: _span_s(reader.events, MagneticRecord) >= 6.0, 15.0, "6 s of records")
        await reader.stop()
        await sim.stop()
        return reader

    reader = uvloop.run(main())
    for a in range(1, 9):
        ts = [e.t_rx_ns for e in reader.events if isinstance(e, MagneticRecord) and e.address == a]
        rate = (len(ts) - 1) * 1e9 / (ts[-1] - ts[0])
        assert rate == pytest.approx(200 / 8, rel=5e-3), a
