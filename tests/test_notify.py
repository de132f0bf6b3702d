"""systemd notify protocol: datagrams on a real socket, the way systemd receives them."""
from __future__ import annotations

import os
import socket

import pytest

from vkeyboard.notify import Notifier


@pytest.fixture
def notify_socket(tmp_path):
    path = tmp_path / "notify.sock"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(str(path))
    server.settimeout(1.0)
    yield str(path), server
    server.close()


def received(server: socket.socket) -> list[str]:
    messages = []
    server.settimeout(0.05)
    while True:
        try:
            messages.append(server.recv(4096).decode())
        except TimeoutError:
            return messages


def test_messages_arrive_as_systemd_expects(notify_socket):
    path, server = notify_socket
    notifier = Notifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "10000000"})
    assert notifier.enabled and notifier.watchdog_interval_s == 10.0
    assert notifier.ready()
    assert notifier.watchdog()
    assert notifier.status("29.9 fps, tracking ok")
    assert notifier.reloading()
    assert notifier.stopping()
    assert received(server) == ["READY=1\n", "WATCHDOG=1\n", "STATUS=29.9 fps, tracking ok\n",
                                "RELOADING=1\n", "STOPPING=1\n"]


def test_status_is_one_line_even_with_newlines(notify_socket):
    path, server = notify_socket
    Notifier(path).ready("line one\nline two")
    assert received(server) == ["READY=1\nSTATUS=line one line two\n"]


def test_abstract_namespace_socket():
    name = f"vkeyboard-test-{os.getpid()}"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind("\0" + name)
    try:
        assert Notifier.from_env({"NOTIFY_SOCKET": "@" + name}).ready()
        assert received(server) == ["READY=1\n"]
    finally:
        server.close()


def test_no_watchdog_without_watchdog_usec_or_for_another_pid(notify_socket):
    path, server = notify_socket
    assert Notifier.from_env({"NOTIFY_SOCKET": path}).watchdog_interval_s is None
    assert not Notifier.from_env({"NOTIFY_SOCKET": path}).watchdog()
    other = Notifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "5000000",
                               "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_interval_s is None and not other.watchdog()
    assert received(server) == []


def test_not_under_systemd_is_a_no_op():
    notifier = Notifier.from_env({})
    assert not notifier.enabled
    assert not notifier.ready() and not notifier.watchdog() and not notifier.stopping()


def test_a_missing_socket_never_raises(tmp_path, caplog):
    notifier = Notifier(str(tmp_path / "gone.sock"), 1_000_000)
    assert not notifier.ready()
    assert not notifier.watchdog()
    assert "cannot notify systemd" in caplog.text
    # Warned once, not at every frame.
    assert caplog.text.count("cannot notify systemd") == 1


def test_bad_arguments_name_themselves():
    with pytest.raises(ValueError, match="watchdog_usec"):
        Notifier("/run/x", watchdog_usec=0)
    with pytest.raises(ValueError, match="address"):
        Notifier("")
