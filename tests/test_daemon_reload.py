"""Reloading the configuration: what a reload may take live, and the estimator taking it.

The daemon's SIGHUP path runs live in `tests/test_daemon_e2e.py`, and a reload's `config`
event in a capture replays bit for bit in `tests/test_recording.py`."""

from __future__ import annotations

import asyncio
import copy
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import uvloop

from hybridd.config.emulated import emulated_config, emulated_distortion_zone
from hybridd.config.model import HybriddConfig
from hybridd.config.specs import accuracy_limits, distortion_zones
from hybridd.config.toml_out import dumps
from hybridd.daemon.reload import differences, named, plan_reload
from hybridd.evaluation.replay import (
    emulated_session,
    estimator_config_for_truth,
    replay,
    tracker_for_truth,
)
from hybridd.fusion.estimator import AccuracyLimit

PORTS = {"laser": "/dev/null", "magnetic": "/dev/zero"}  # two character devices


def _cfg(doc: dict) -> HybriddConfig:
    return HybriddConfig.model_validate(doc)


def test_limits_and_zones_are_live_and_the_rest_needs_a_restart():
    doc = emulated_config(PORTS)
    base = _cfg(doc)
    assert plan_reload(base, _cfg(copy.deepcopy(doc))).live == []  # nothing changed
    tuned = copy.deepcopy(doc)
    tuned["object"][0]["fixture"]["accuracy_limit_mm"] = 3.0
    tuned["object"][0]["component"][1]["accuracy_limit_deg"] = 0.5
    tuned["estimator"]["distortion_zone"] = [emulated_distortion_zone(), {
        **emulated_distortion_zone(), "centre_m": [10.0, 0.0, 1.0]}]  # fmt: skip
    plan = plan_reload(base, _cfg(tuned))
    assert plan.restart == []
    assert plan.live == [
        "estimator.distortion_zone",  # one more zone: the list, as one key
        "object[0].component[1].accuracy_limit_deg",
        "object[0].fixture.accuracy_limit_mm",
    ]
    # anything else, even beside a live change: all or nothing
    moved = copy.deepcopy(tuned)
    moved["laser"][0]["baud"] = 460800
    moved["estimator"]["mode"] = "paper"
    plan = plan_reload(base, _cfg(moved))
    assert plan.restart == ["estimator.mode", "laser[0].baud"]


def _worker(doc: dict, name: str, port: str, pt_ids: list[int]) -> dict:
    obj = copy.deepcopy(doc["object"][0])
    obj["name"], obj["magnetic"]["port"], obj["fixture"]["pt_ids"] = name, port, pt_ids
    return obj


def test_objects_are_added_removed_and_remade_by_name():
    doc = emulated_config(PORTS)
    doc["object"].append(_worker(doc, "worker2", "/dev/full", [4, 5, 6]))
    base = _cfg(doc)
    # a third worker, the first one gone, the second one's magnetic tracker on another port
    # and its limit tightened: its track starts again (the limit with it, not as a live key)
    new = copy.deepcopy(doc)
    new["object"] = [new["object"][1], _worker(doc, "worker3", "/dev/zero", [7, 8, 9])]
    new["object"][0]["magnetic"]["port"] = "/dev/random"
    new["object"][0]["fixture"]["accuracy_limit_mm"] = 3.0
    plan = plan_reload(base, _cfg(new))
    assert (plan.added, plan.removed, plan.remade) == (["worker3"], ["worker1"], ["worker2"])
    assert plan.restart == [] and plan.live == [] and plan.objects_change
    assert plan.changes == ["worker3 added", "worker1 removed", "worker2 tracked anew"]
    # the same objects in another order: nothing changed; a limit: live, named where it is now
    swapped = copy.deepcopy(doc)
    swapped["object"].reverse()
    assert plan_reload(base, _cfg(swapped)) == plan_reload(base, base)
    swapped["object"][0]["fixture"]["accuracy_limit_mm"] = 3.0
    plan = plan_reload(base, _cfg(swapped))
    assert plan.live == ["object[0].fixture.accuracy_limit_mm"] and not plan.objects_change
    # a calibration file rewritten under its name: that object is tracked anew
    plan = plan_reload(base, base, recalibrated={"worker2"})
    assert plan.remade == ["worker2"] and plan.live == []


def test_differences_name_keys_as_check_config_does():
    assert differences({"a": {"b": [1, {"c": 2}]}}, {"a": {"b": [1, {"c": 3}]}}) == ["a.b[1].c"]
    assert differences({"a": 1}, {"a": 1, "b": 2}) == ["b"]
    assert named([f"k{i}" for i in range(14)]).endswith("k11 and 2 more")


def test_a_retuned_estimator_flags_by_the_new_limits_and_keeps_its_track():
    """Halfway through a session the head's limit goes down to 0.01 mm: from then on every
    head pose is flagged, and the poses themselves are those of the untouched run."""
    session = emulated_session(seconds=6.0, seed=4)
    cfg = estimator_config_for_truth(session.header)
    plain = replay(session, tracker_for_truth(session.header, cfg))
    tracker = tracker_for_truth(session.header, cfg)
    t_switch = plain[len(plain) // 2].t_ns
    tight = {**cfg.limits, cfg.head_name: AccuracyLimit(1e-5, 1.0)}
    feed = tracker.on_record
    (name,) = tracker.estimators

    def on_record(port, record, maybe_lost=False):
        if record.t_rx_ns >= t_switch and tracker.estimators[name].config.limits != tight:
            tracker.retune(name, tight, cfg.distortion_zones)
        return feed(port, record, maybe_lost)

    tracker.on_record = on_record  # type: ignore[method-assign]
    tuned = replay(session, tracker)
    assert [(p.component, p.t_ns) for p in tuned] == [(p.component, p.t_ns) for p in plain]
    for a, b in zip(plain, tuned, strict=True):
        assert (a.p_world_m == b.p_world_m).all() and (a.cov == b.cov).all()
    heads = [(a, b) for a, b in zip(plain, tuned, strict=True) if a.component == cfg.head_name]
    late = [(a, b) for a, b in heads if b.t_ns > t_switch + 50_000_000]
    assert late and all(a.accuracy_ok for a, _ in late[:20])  # ok under the old limit ...
    assert not any(b.accuracy_ok for _, b in late)  # ... flagged under the new one
    assert all(a.accuracy_ok == b.accuracy_ok for a, b in heads if b.t_ns < t_switch)


@pytest.mark.parametrize("mode", ["paper", "hold"])
def test_the_baselines_take_a_reload_too(mode):
    session = emulated_session(seconds=3.0, seed=4)
    cfg = estimator_config_for_truth(session.header)
    tracker = tracker_for_truth(session.header, cfg, mode)
    (name,) = tracker.estimators
    tracker.retune(name, {cfg.head_name: AccuracyLimit(1e-5, 1e-5)}, ())
    heads = [p for p in replay(session, tracker) if p.component == cfg.head_name]
    assert heads and not any(p.accuracy_ok for p in heads)


def test_the_configurations_limits_and_zones_in_the_estimators_units():
    doc = emulated_config(PORTS)
    doc["object"][0]["fixture"]["accuracy_limit_mm"] = 4.0
    cfg = _cfg(doc)
    limits = accuracy_limits(cfg.object[0])
    assert limits[cfg.object[0].fixture.component].pos_m == pytest.approx(0.004)
    (zone,) = distortion_zones(cfg)
    assert zone == replace(zone)  # a value, comparable
    assert zone.sigma_m == emulated_distortion_zone()["sigma_m"]


# ------------------------------------------------------------ the daemon's reload, in-process


def _daemon(path):
    from hybridd.config.load import load_config
    from hybridd.daemon.app import Daemon
    from hybridd.daemon.sd_notify import Notifier

    return Daemon(load_config(path, ports_must_exist=False), Notifier(env={}))


def _head_limit_m(daemon) -> float:
    return daemon.tracker.estimators["worker1"].config.limits["head"].pos_m


def test_a_reload_reads_the_file_a_link_points_to_now(tmp_path):
    """/etc entries that are links (deployment tools re-point them): the file as named."""
    doc = emulated_config(PORTS)
    (tmp_path / "v1.toml").write_text(dumps(doc))
    doc["object"][0]["fixture"]["accuracy_limit_mm"] = 3.0
    (tmp_path / "v2.toml").write_text(dumps(doc))
    link = tmp_path / "hybridd.toml"
    link.symlink_to(tmp_path / "v1.toml")
    daemon = _daemon(link)
    link.unlink()
    link.symlink_to(tmp_path / "v2.toml")
    daemon.reload()
    assert daemon.reloads.last == "applied" and _head_limit_m(daemon) == pytest.approx(0.003)


async def _running(daemon, body) -> int:
    """`body()` while `daemon` runs in this loop (its ports retried: no device answers)."""
    from e2e_helpers import until

    stop = asyncio.Event()
    task = asyncio.get_running_loop().create_task(daemon.run(stop))
    try:
        await until(lambda: daemon._port_tasks or task.done(), 60.0, "the daemon running")
        await body()
    finally:
        stop.set()
    return await asyncio.wait_for(task, 10.0)


def _config_on_loopback(tmp_path, doc: dict) -> Path:
    from e2e_helpers import free_tcp_port

    doc["zenoh"]["listen"] = [f"tcp/127.0.0.1:{free_tcp_port()}"]
    path = tmp_path / "hybridd.toml"
    path.write_text(dumps(doc))
    return path


def test_objects_added_removed_and_recalibrated_in_a_running_daemon(tmp_path):
    calib = Path(__file__).parents[1] / "config" / "calibration" / "worker1.toml"
    (tmp_path / "cal.toml").write_text(calib.read_text())
    doc = emulated_config(PORTS)
    doc["object"][0].pop("X_fixture_refrx", None)
    doc["object"][0]["calibration"] = "cal.toml"
    doc["laser"][0]["baud"] = 230400  # six PTs
    path = _config_on_loopback(tmp_path, doc)
    daemon = _daemon(path)
    seen: dict[str, object] = {}

    async def reload(outcome: str) -> None:
        from e2e_helpers import until

        n = daemon.reloads.count
        daemon.reload()
        assert daemon.reloads.count == n + 1
        await until(lambda: daemon.reloads.last != "applying", 10.0, "the reload")
        assert daemon.reloads.last == outcome, daemon.reloads.problems

    async def body() -> None:
        first = daemon.tracker.estimators["worker1"]
        # a second worker: its estimator, port, states and keys, worker1's untouched
        doc["object"].append(_worker(doc, "worker2", "/dev/full", [4, 5, 6]))
        doc["object"][1]["calibration"] = "cal2.toml"
        (tmp_path / "cal2.toml").write_text(calib.read_text())
        path.write_text(dumps(doc))
        await reload("applied")
        assert list(daemon.tracker.estimators) == ["worker1", "worker2"]
        assert daemon.tracker.estimators["worker1"] is first
        assert sorted(daemon.ports) == ["laser", "worker1/magnetic", "worker2/magnetic"]
        assert "worker2" in daemon.output._d.object_tokens
        assert ("worker2", "head") in daemon.components and ("worker2", "head") in daemon.histories
        assert set(daemon._port_tasks) == set(daemon.ports)
        seen["status"] = daemon.status()
        # worker1's calibration file rewritten under its name: worker1 tracked anew, its
        # sequence numbers on, its last pose (of the old track) no longer the latest
        head = daemon.components[("worker1", "head")]
        head.seq, head.last_payload = 7, b"a pose of the old track"
        (tmp_path / "cal.toml").write_text(calib.read_text() + "\n# recalibrated\n")
        await reload("applied")
        assert daemon.tracker.estimators["worker1"] is not first
        assert daemon.components[("worker1", "head")] is head and head.seq == 7
        assert head.last_payload == b"" and head.last is None
        assert list(daemon.tracker.estimators) == ["worker2", "worker1"]
        # worker2 gone: its port stopped, its keys undeclared
        doc["object"].pop()
        path.write_text(dumps(doc))
        await reload("applied")
        assert list(daemon.tracker.estimators) == ["worker1"]
        assert "worker2" not in daemon.output._d.object_tokens
        assert not any(o == "worker2" for o, _ in daemon.components)
        assert set(daemon._port_tasks) == set(daemon.ports) and len(daemon.ports) == 2
        assert daemon.reloads.applied == 3

    assert uvloop.run(_running(daemon, body)) == 0
    status = seen["status"]
    assert set(status["objects"]) == {"worker1", "worker2"}  # type: ignore[index]
    assert {p["object"] for p in status["ports"].values()} == {None, "worker1", "worker2"}  # type: ignore[index]


def test_a_reload_that_fails_takes_nothing_and_says_so(tmp_path):
    doc = emulated_config(PORTS)
    path = tmp_path / "hybridd.toml"
    path.write_text(dumps(doc))
    daemon = _daemon(path)

    class FullDisk:  # a recording whose disk is full when the reload comes
        def __getattr__(self, name):
            return lambda *args: None

        def config(self, t_ns, text, files):
            raise OSError(28, "No space left on device")

    daemon.record_to(FullDisk())  # type: ignore[arg-type]
    before = _head_limit_m(daemon)
    doc["object"][0]["fixture"]["accuracy_limit_mm"] = 3.0
    path.write_text(dumps(doc))
    daemon.reload()
    assert daemon.reloads.last == "failed" and "No space left" in daemon.reloads.problems[0]
    assert _head_limit_m(daemon) == before  # not taken: the recording would not show it
    assert daemon.cfg.object[0].fixture.accuracy_limit_mm != 3.0
    # a refused file: its errors, not its warnings, are what the status shows
    path.write_text(dumps(doc).replace('name = "shopfloor"', 'name = "shop floor"'))
    daemon.reload()
    assert daemon.reloads.last == "refused"
    assert all("warning" not in p for p in daemon.reloads.problems) and daemon.reloads.problems


def test_objects_joining_and_leaving_the_tracker_leave_the_others_tracks_as_they_were():
    """worker2 added a third of the way through a crew's session, worker1 removed at two
    thirds: worker1's poses until then and worker2's from the end on are bit for bit those
    of a tracker that had both throughout (the objects share only the laser's cycles)."""
    from hybridd.evaluation.replay import objects_for_truth, specs_for_truth
    from hybridd.fusion.tracker import Tracker

    session = emulated_session(seconds=9.0, seed=2, workers=2)
    both = replay(session, tracker_for_truth(session.header))
    lasers, _ = specs_for_truth(session.header)
    w1, w2 = objects_for_truth(session.header)
    tracker = Tracker(lasers, [w1])
    t_add, t_rm = both[len(both) // 3].t_ns, both[2 * len(both) // 3].t_ns
    feed = tracker.on_record

    def on_record(port, record, maybe_lost=False):
        if record.t_rx_ns >= t_add and "worker2" not in tracker.estimators and t_rm > t_add:
            tracker.add_object(w2)
            t_added.append(record.t_rx_ns)
        if record.t_rx_ns >= t_rm and "worker1" in tracker.estimators:
            tracker.remove_object("worker1")
        return feed(port, record, maybe_lost)

    t_added: list[int] = []
    tracker.on_record = on_record  # type: ignore[method-assign]
    got = replay(session, tracker)
    assert tracker.stats.unknown_port > 100  # worker1's readings after they left
    assert list(tracker.estimators) == ["worker2"] and set(tracker.stats.per_object) == {"worker2"}

    def key(p):
        return (p.object, p.component, p.t_ns)

    ones = [p for p in got if p.object == "worker1"]
    full_ones = {key(p): p for p in both if p.object == "worker1"}
    assert len(ones) > 200 and all(p.t_ns < t_rm + 50_000_000 for p in ones)
    for p in ones:
        q = full_ones[key(p)]
        assert (p.p_world_m == q.p_world_m).all() and (p.cov == q.cov).all()
    # worker2 starts afresh, placed by the laser; once its filters have settled again (the
    # first seconds) it is tracked as well as in the run that had it throughout
    twos = [p for p in got if p.object == "worker2"]
    assert twos and min(p.t_ns for p in twos) >= t_added[0] - 50_000_000
    full_twos = {key(p): p for p in both if p.object == "worker2"}
    late = [p for p in twos if p.t_ns > t_rm and key(p) in full_twos]
    assert len(late) > 100
    gaps_mm = [np.linalg.norm(p.p_world_m - full_twos[key(p)].p_world_m) * 1e3 for p in late]
    assert np.median(gaps_mm) < 2.0, np.median(gaps_mm)


def test_a_change_of_objects_that_fails_half_way_takes_nothing(tmp_path):
    """worker1's tracker moved to another port and worker2 added, with the recording's disk
    full at the commit: worker1's stopped port runs again as it was, worker2's keys are
    undeclared, the flight recorder holds no `config` event (the file writer is asked
    first); a SIGHUP during a change is taken once it is done; a declare that outlasts its
    time-out leaves nothing declared when its thread ends."""
    import threading
    import time

    from e2e_helpers import until

    doc = emulated_config(PORTS)
    doc["laser"][0]["baud"] = 230400  # six PTs
    path = _config_on_loopback(tmp_path, doc)
    daemon = _daemon(path)

    class FullDisk:
        def __getattr__(self, name):
            return lambda *args: None

        def config(self, t_ns, text, files):
            raise OSError(28, "No space left on device")

    daemon.record_to(FullDisk())  # type: ignore[arg-type]

    async def body() -> None:
        first = daemon.tracker.estimators["worker1"]
        moved = copy.deepcopy(doc)
        moved["object"][0]["magnetic"]["port"] = "/dev/random"
        moved["object"].append(_worker(doc, "worker2", "/dev/full", [4, 5, 6]))
        path.write_text(dumps(moved))
        daemon.reload()
        await until(lambda: daemon.reloads.last != "applying", 10.0, "the reload")
        assert daemon.reloads.last == "failed" and "No space left" in daemon.reloads.problems[0]
        assert list(daemon.tracker.estimators) == ["worker1"]
        assert daemon.tracker.estimators["worker1"] is first
        assert set(daemon._port_tasks) == set(daemon.ports) == {"laser", "worker1/magnetic"}
        assert not daemon._port_tasks["worker1/magnetic"].done()  # running again
        assert "worker2" not in daemon.output._d.object_tokens
        assert daemon.flight is not None
        assert not any(kind == "config" for _, kind, _ in daemon.flight.window())
        # two SIGHUPs back to back: the second is read once the first is done
        daemon.pipeline.recorder = None  # the disk has room again
        path.write_text(dumps(doc))
        n = daemon.reloads.count
        doc2 = copy.deepcopy(doc)
        doc2["object"].append(_worker(doc, "worker2", "/dev/full", [4, 5, 6]))
        path.write_text(dumps(doc2))
        daemon.reload()
        daemon.reload()  # while the first still changes the objects
        await until(lambda: daemon.reloads.count == n + 2 and daemon.reloads.last != "applying",
                    10.0, "both reloads")  # fmt: skip
        assert daemon.reloads.last == "unchanged" and "worker2" in daemon.tracker.estimators
        # a declare that takes longer than its time-out: undeclared as its thread ends
        slow = daemon.output._declare_sync

        def slowly(d, components):
            time.sleep(0.3)  # a stand-in for a Zenoh that takes its time
            slow(d, components)

        daemon.output._declare_sync = slowly  # type: ignore[method-assign]
        with pytest.raises(TimeoutError):
            await daemon.output.declare([("worker9", "head")], timeout_s=0.05)

        def declaring() -> bool:
            return any(t.name == "hybridd-declare" for t in threading.enumerate())

        await until(lambda: not declaring(), 10.0, "the declare thread's end")
        assert "worker9" not in daemon.output._d.object_tokens
        assert ("worker9", "head") not in daemon.output._d.poses

    assert uvloop.run(_running(daemon, body)) == 0
