"""sd_notify against real AF_UNIX datagram sockets, bound here as systemd would bind them."""

from __future__ import annotations

import os
import socket

import pytest

from hybridd.daemon.sd_notify import Notifier, watchdog_interval_s


def _bound(address: str | bytes) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(address)
    s.settimeout(2.0)
    return s


def test_ready_status_watchdog_stopping_to_a_path_socket(tmp_path):
    path = str(tmp_path / "notify")
    with _bound(path) as server:
        n = Notifier(env={"NOTIFY_SOCKET": path})
        assert n.enabled
        assert n.ready("ports streaming 2/2")
        assert server.recv(4096) == b"READY=1\nSTATUS=ports streaming 2/2"
        assert n.watchdog() and server.recv(4096) == b"WATCHDOG=1"
        assert n.status("x") and server.recv(4096) == b"STATUS=x"
        assert n.extend_timeout(90.5) and server.recv(4096) == b"EXTEND_TIMEOUT_USEC=90500000"
        assert n.stopping() and server.recv(4096) == b"STOPPING=1"
        assert n.sent == 5
        n.close()


def test_abstract_namespace_socket():
    name = f"hybridd-test-{os.getpid()}"
    with _bound(b"\0" + name.encode()) as server:
        n = Notifier(env={"NOTIFY_SOCKET": "@" + name})
        assert n.ready()
        assert server.recv(4096) == b"READY=1"


def test_without_systemd_nothing_is_sent_and_nothing_fails(tmp_path):
    assert not Notifier(env={}).ready()
    gone = Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    assert not gone.ready() and not gone.watchdog()  # logged once, never raised


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({}, None),
        ({"WATCHDOG_USEC": "4000000"}, 4.0),
        ({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid())}, 4.0),
        ({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": "1"}, None),  # meant for another process
        ({"WATCHDOG_USEC": "junk"}, None),
        ({"WATCHDOG_USEC": "0"}, None),
    ],
)
def test_watchdog_interval(env, expected):
    assert watchdog_interval_s(env) == expected
