"""A crew on the emulated floor (`hybridd.emulator.crew`): several workers, each with their own
fixture, PTs, magnetic tracker and place on the loop; one laser controller reporting every PT;
the controller's line budget (`hybridd.protocols.lbt1.budget`) and what check-config says of
it; each worker fused apart from the others, offline."""

from __future__ import annotations

import numpy as np
import pytest

from hybridd.config.checks import _laser_budget
from hybridd.config.emulated import emulated_config
from hybridd.emulator.crew import CrewView, crew, worker_pt_ids, workers_in
from hybridd.emulator.scenario import CYCLE_S, Scenario
from hybridd.evaluation.replay import emulated_session, replay, tracker_for_truth
from hybridd.protocols.lbt1 import LaserDecoder, budget
from hybridd.protocols.lbt1.sentences import encode_pos
from hybridd.records import LaserCycle, LaserError

SECONDS = 40.0


@pytest.fixture(scope="module")
def two_workers():
    return emulated_session(seconds=SECONDS, seed=1, workers=2, laser_baud=460800)


@pytest.fixture(scope="module")
def one_worker():
    return emulated_session(seconds=SECONDS, seed=1, laser_baud=460800)


def test_a_leading_scenario_is_the_same_walk_further_on():
    lead = 37.5
    led = Scenario("default", seconds=30.0, seed=4, lead_s=lead)
    base = Scenario("default", seconds=30.0 + lead + 1.0, seed=4)
    t = np.linspace(0.0, 29.9, 400)
    for part in ("fixture", "transmitter", "rx2", "rx3"):
        np.testing.assert_allclose(led.body(t)[part], base.body(t + lead)[part], atol=1e-12)
    np.testing.assert_allclose(led.heading_rad(t), base.heading_rad(t + lead), atol=1e-12)
    # its events are the timeline's, on the session's clock: none before 0 or after 30 s
    shifted = [(o.start_s - lead, o.end_s - lead) for o in base.outages]
    want = [(a, b) for a, b in shifted if b > 0.0 and a < 30.0]
    got = [(o.start_s, o.end_s) for o in led.outages]
    np.testing.assert_allclose(np.array(got), np.array(want), atol=1e-9)
    assert want  # the window holds an outage to compare
    np.testing.assert_array_equal(led.pt_status(t), base.pt_status(t + lead))


def test_the_crew_spreads_along_the_loop_with_ids_and_streams_of_their_own():
    workers = crew("default", seconds=SECONDS, seed=1, receivers=3, workers=3)
    assert [w.name for w in workers] == ["worker1", "worker2", "worker3"]
    assert [w.pt_ids for w in workers] == [(1, 2, 3), (4, 5, 6), (7, 8, 9)]
    assert [w.device for w in workers] == ["magnetic", "magnetic2", "magnetic3"]
    assert [w.scenario.lead_s for w in workers] == pytest.approx([0, CYCLE_S / 3, 2 * CYCLE_S / 3])
    assert workers[0].scenario.seed == 1 and len({w.scenario.seed for w in workers}) == 3
    assert len({w.magnetic_timing.crystal_ppm for w in workers}) == 3
    heads = np.array([w.scenario.body(np.array([5.0]))["fixture"][0, :3, 3] for w in workers])
    gaps = [np.linalg.norm(heads[i] - heads[j]) for i in range(3) for j in range(i)]
    assert min(gaps) > 10.0  # metres apart on the loop
    view = CrewView([w.scenario for w in workers])
    t = np.array([1.0, 2.0])
    assert view.pts_beacon_m(t).shape == (2, 9, 3) and view.pt_status(t).shape == (2, 9)
    np.testing.assert_array_equal(view.pts_beacon_m(t)[:, 3:6], workers[1].scenario.pts_beacon_m(t))
    with pytest.raises(ValueError, match="1 to 4 workers"):
        crew("default", seconds=1.0, seed=1, receivers=3, workers=5)
    with pytest.raises(ValueError, match="one fixture"):
        crew("calibration", seconds=1.0, seed=1, receivers=3, workers=2)


def test_worker_one_is_the_one_worker_floor(one_worker, two_workers):
    # the same seed, the same streams: worker 1's magnetic bytes do not change with the crew
    assert two_workers.capture.chunks["magnetic"] == one_worker.capture.chunks["magnetic"]
    assert list(two_workers.capture.chunks) == ["laser", "magnetic", "magnetic2"]
    header = two_workers.header
    assert header["pt_ids"] == [1, 2, 3]  # worker 1's, as on a one-worker floor
    assert [(w["name"], w["pt_ids"], w["device"], w["body_prefix"]) for w in header["workers"]] == [
        ("worker1", [1, 2, 3], "magnetic", ""),
        ("worker2", [4, 5, 6], "magnetic2", "worker2/"),
    ]
    assert "workers" not in one_worker.header


def test_one_controller_reports_every_workers_pts():
    session = emulated_session(seconds=5.0, seed=2, workers=2, laser_baud=460800)
    dec = LaserDecoder()
    for t, data in session.capture.chunks["laser"]:
        dec.receive_data(data, t)
    cycles = [e for e in dec.drain() if isinstance(e, LaserCycle)]
    assert len(cycles) > 200
    assert all(tuple(f.pt_id for f in c.fixes) == (1, 2, 3, 4, 5, 6) for c in cycles)
    assert dec.counters.crc_errors == dec.counters.malformed == dec.counters.lost_cycles == 0


def test_a_crew_at_115200_baud_overruns_the_controller_as_check_config_warns():
    session = emulated_session(seconds=5.0, seed=1, workers=3, laser_baud=115200)
    dec = LaserDecoder()
    for t, data in session.capture.chunks["laser"]:
        dec.receive_data(data, t)
    events = dec.drain()
    assert any(isinstance(e, LaserError) and e.code == 3 for e in events)
    assert dec.counters.lost_cycles > 10
    problems = _laser_budget("laser[0]", 115200, [i for k in (1, 2, 3) for i in worker_pt_ids(k)])
    assert [(p.key, p.severity) for p in problems] == [("laser[0].baud", "warning")]
    assert "230400 baud carries them" in problems[0].message
    assert _laser_budget("laser[0]", 460800, list(range(1, 10))) == []


def test_the_sentence_budget_is_the_longest_sentence_exactly():
    for n in range(1, budget.ALWAYS_FITS + 1):
        ids = list(range(64 - n + 1, 65))  # two-digit ids, the longest
        far = (-100.0, -100.0, -100.0)
        longest = encode_pos(2**32 - 1, 2**32 - 1, [(i, "V", far) for i in ids])
        assert budget.sentence_bytes_max(ids) == len(longest)
        assert len(longest) <= budget.MAX_SENTENCE_BYTES
    assert budget.wire_ms(1152, 115200) == pytest.approx(100.0)
    assert budget.fits_period([1, 2, 3], 115200)
    assert not budget.fits_period(list(range(1, 7)), 115200)
    assert budget.fits_period(list(range(1, 13)), 230400)
    assert _laser_budget("laser[0]", 460800, list(range(1, 14)))[0].severity == "warning"
    (err,) = _laser_budget("laser[0]", 460800, list(range(1, 18)))
    assert err.severity == "error" and "at most 16" in err.message


def test_the_emulated_configuration_has_an_object_per_worker():
    ports = {"laser": "/l", "magnetic": "/m1", "magnetic2": "/m2", "magnetic3": "/m3"}
    assert workers_in(ports) == 3 and workers_in({"laser": "/l", "magnetic": "/m"}) == 1
    doc = emulated_config(ports)
    objects = doc["object"]
    assert [o["name"] for o in objects] == ["worker1", "worker2", "worker3"]
    assert [o["fixture"]["pt_ids"] for o in objects] == [[1, 2, 3], [4, 5, 6], [7, 8, 9]]
    assert [o["magnetic"]["port"] for o in objects] == ["/m1", "/m2", "/m3"]
    assert doc["laser"][0]["baud"] == 460800  # the emulator's for a crew
    assert emulated_config({"laser": "/l", "magnetic": "/m"})["laser"][0]["baud"] == 115200


def test_each_worker_is_fused_from_their_own_pts_and_tracker(two_workers):
    header = two_workers.header
    poses = replay(two_workers, tracker_for_truth(header))
    workers = crew("default", seconds=SECONDS, seed=1, receivers=3, workers=2)
    motion = {w.name: w.scenario for w in workers}
    t0 = int(header["t0_ns"])
    seen = set()
    for name, sc in motion.items():
        other = motion["worker2" if name == "worker1" else "worker1"]
        for comp, part, limit_mm in (("head", "fixture", 1.0), ("left_hand", "rx2", 10.0)):
            mine = [p for p in poses if p.object == name and p.component == comp]
            laser = [p for p in mine if p.source == "laser" and (p.t_ns - t0) > 2e9]
            t_s = np.array([(p.t_ns - t0) / 1e9 for p in laser])
            in_sight = (sc.pt_status(t_s) == "V").all(axis=1)  # every PT of the fixture ...
            for o in (*sc.outages, *sc.partials):  # ... and for 0.5 s since (reacquisition)
                in_sight &= ~((t_s >= o.start_s) & (t_s < o.end_s + 0.5))
            laser = [p for p, v in zip(laser, in_sight, strict=True) if v]
            t_s = t_s[in_sight]
            assert len(laser) > 1000, (name, comp)
            p_m = np.array([p.p_world_m for p in laser])
            err = np.linalg.norm(p_m - sc.body(t_s)[part][:, :3, 3], axis=1)
            assert np.sqrt(np.mean(err**2)) * 1e3 < limit_mm, (name, comp)
            # not the other worker's
            away = np.linalg.norm(p_m - other.body(t_s)[part][:, :3, 3], axis=1)
            assert away.min() > 5.0, (name, comp)
            seen.add((name, comp))
    assert len(seen) == 4
    # worker 2's outages are their own: bridged while worker 1 is in the laser's sight
    bridged = {
        o: {round((p.t_ns - t0) / 1e9) for p in poses if p.object == o and p.source == "bridged"}
        for o in motion
    }
    assert bridged["worker1"] and bridged["worker2"] and bridged["worker1"] != bridged["worker2"]


def test_a_tracker_started_into_an_outage_waits_for_the_laser():
    # worker 4 of four stops and bends out of the laser's sight 2.1-12.1 s in (their 10 s
    # outage); their magnetic tracker's stream reaches the daemon only from 2.5 s, as when it
    # starts up later than the laser's. Its transmitter is placed only once the laser sees the
    # head again: placed from the head extrapolated 0.4 s past its last fix, through a bend,
    # worker 4 flew 12 m off (then, placed at rest, was 0.3 m and half a turn off), and their
    # hands stayed 1-2 m off for seconds after the laser was back
    session = emulated_session(seconds=16.0, seed=1, workers=4, laser_baud=460800)
    t0 = session.capture.t0_ns
    chunks = session.capture.chunks
    chunks["magnetic4"] = [(t, d) for t, d in chunks["magnetic4"] if t > t0 + 2_500_000_000]
    poses = replay(session, tracker_for_truth(session.header))
    w4 = crew("default", seconds=16.0, seed=1, receivers=3, workers=4)[3]
    (outage,) = [o for o in w4.scenario.outages if o.start_s < 3.0]
    assert outage.seconds == pytest.approx(10.0)
    mine = [p for p in poses if p.object == "worker4"]
    t_s = np.array([(p.t_ns - t0) / 1e9 for p in mine])
    assert not ((t_s > outage.start_s + 0.2) & (t_s < outage.end_s)).any()  # nothing to anchor
    assert (t_s < outage.start_s).sum() > 10  # the head, from the laser, before it
    # from the first fixes on (their velocity still unknown for a few cycles), as tracked
    for comp, part, rms_m in (("head", "fixture", 0.002), ("left_hand", "rx2", 0.015)):
        after = [p for p, t in zip(mine, t_s, strict=True) if t > outage.end_s + 0.3]
        after = [p for p in after if p.component == comp]
        t_a = np.array([(p.t_ns - t0) / 1e9 for p in after])
        true = w4.scenario.body(t_a)[part][:, :3, 3]
        err = np.linalg.norm(np.array([p.p_world_m for p in after]) - true, axis=1)
        assert len(err) > 100 and np.sqrt(np.mean(err**2)) < rms_m, (comp, err.max())
        assert err.max() < 20 * rms_m, comp


def test_a_lost_state_is_placed_anew_when_the_laser_is_back():
    # half-way through the 5 s outage the object's state is turned half round about the
    # vertical (what a divergence leaves): at the reacquisition the fixture is placed from
    # the rigid fix and the transmitter from the readings, within a tenth of a second
    session = emulated_session(seconds=64.0, seed=1)
    header = session.header
    tracker = tracker_for_truth(header)
    est = tracker.estimators["worker"]
    scenario = crew("default", seconds=64.0, seed=1, receivers=3, workers=1)[0].scenario
    (outage,) = [o for o in scenario.outages if o.seconds == pytest.approx(5.0)]
    t0 = int(header["t0_ns"])
    turned = []
    flip = np.diag([-1.0, -1.0, 1.0])

    def turn(p):
        f = est.filter
        if not turned and (p.t_ns - t0) / 1e9 > outage.start_s + 2.5:
            for body in (f.fixture, f.tx):
                body.R[:] = flip @ body.R
                body.p[:2] = 2 * body.p[:2].mean() - body.p[:2]  # moved a metre or so too
            turned.append(p.t_ns)

    poses = replay(session, tracker, on_pose=turn)
    assert turned
    assert est.stats.fixture_reanchored == 1 and est.stats.tx_reanchored == 1
    for comp, part, rms_m in (("head", "fixture", 0.002), ("left_hand", "rx2", 0.015)):
        after = [p for p in poses if p.component == comp]
        after = [p for p in after if outage.end_s + 0.3 < (p.t_ns - t0) / 1e9 < outage.end_s + 3]
        t_a = np.array([(p.t_ns - t0) / 1e9 for p in after])
        true = scenario.body(t_a)[part][:, :3, 3]
        err = np.linalg.norm(np.array([p.p_world_m for p in after]) - true, axis=1)
        assert len(err) > 100 and np.sqrt(np.mean(err**2)) < rms_m, (comp, err.max())
        assert err.max() < 20 * rms_m, comp


def test_a_tracker_started_into_a_partial_occlusion_waits_for_a_rigid_fix():
    # seed 12: from 3.87 s to 4.59 s the laser sees one PT of the fixture. The magnetic
    # tracker's stream reaches the daemon only from 4.0 s. Its transmitter is placed at the
    # first reading with the whole fixture in sight: placed from a fixture turned unseen
    # about its one visible PT (24 deg in 0.5 s), the hands were 0.1-0.36 m off until then
    session = emulated_session(seconds=8.0, seed=12)
    t0 = session.capture.t0_ns
    chunks = session.capture.chunks
    chunks["magnetic"] = [(t, d) for t, d in chunks["magnetic"] if t > t0 + 4_000_000_000]
    scenario = crew("default", seconds=8.0, seed=12, receivers=3, workers=1)[0].scenario
    (partial,) = [p for p in scenario.partials if p.start_s < 4.0 < p.end_s]
    assert len(partial.hidden) == 2  # one PT in sight
    tracker = tracker_for_truth(session.header)
    poses = replay(session, tracker)
    hands = [p for p in poses if p.component == "left_hand"]
    t_s = np.array([(p.t_ns - t0) / 1e9 for p in hands])
    assert t_s[0] > partial.end_s  # no transmitter before the fixture is seen whole
    # ... and the status says why the hands were absent: the readings it set aside
    (est,) = tracker.estimators.values()
    waited_s = partial.end_s - 4.0
    assert est.placement == "placed"
    assert 0.8 * waited_s * 66.7 < est.stats.refrx_awaiting_fix < 1.2 * waited_s * 66.7 + 3
    near = t_s < partial.end_s + 0.5
    true = scenario.body(t_s[near])["rx2"][:, :3, 3]
    err = np.linalg.norm(np.array([p.p_world_m for p in hands])[near] - true, axis=1)
    # the first few readings settle the transmitter's last degrees (64 mm at the first)
    rms_m = float(np.sqrt(np.mean(err**2)))
    assert near.sum() > 10 and rms_m < 0.02 and err.max() < 0.1, (rms_m, err.max())
