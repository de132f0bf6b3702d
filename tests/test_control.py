"""Single instance lock and the control socket (pause / resume / status, peer credentials)."""
from __future__ import annotations

import argparse
import json
import logging
import os
import socket
import stat
import subprocess
import sys

import pytest

from vkeyboard import cli
from vkeyboard.commands import control as control_command
from vkeyboard.control import ControlServer, client_command, peer_credentials, socket_candidates
from vkeyboard.daemon import DaemonState
from vkeyboard.errors import UserError
from vkeyboard.lock import InstanceLock, runtime_dirs


# --- the lock ----------------------------------------------------------------------------


def test_second_lock_names_the_holder(tmp_path):
    path = tmp_path / "vkeyboard.lock"
    with InstanceLock(path) as first:
        assert first.held
        assert path.read_text().strip() == str(os.getpid())
        # A second open file description in the same process conflicts like another process.
        with pytest.raises(UserError) as err:
            InstanceLock(path).acquire()
    message = str(err.value)
    assert message == (f"another vkeyboard is running (pid {os.getpid()}, user "
                       f"{__import__('pwd').getpwuid(os.getuid()).pw_name}) holding {path}")
    assert "\n" not in message
    # Released: the next instance gets it.
    with InstanceLock(path):
        pass


def test_lock_held_by_another_process(tmp_path):
    path = tmp_path / "vkeyboard.lock"
    code = ("import sys, time; from vkeyboard.lock import InstanceLock\n"
            f"l = InstanceLock({str(path)!r}).acquire(); print('held', flush=True); sys.stdin.read()")
    child = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "held"
        with pytest.raises(UserError, match=rf"another vkeyboard is running \(pid {child.pid}, user "):
            InstanceLock(path).acquire()
    finally:
        child.stdin.close()
        child.wait(timeout=5)
    # The kernel dropped the lock with the process: no stale lock blocks a restart.
    with InstanceLock(path):
        pass


def test_runtime_dir_order():
    assert runtime_dirs({"RUNTIME_DIRECTORY": "/run/vkeyboard", "XDG_RUNTIME_DIR": "/run/user/1000"}) == [
        __import__("pathlib").Path("/run/vkeyboard"), __import__("pathlib").Path("/run/user/1000/vkeyboard")]
    assert [str(p) for p in socket_candidates({"XDG_RUNTIME_DIR": "/run/user/7"})] == [
        "/run/user/7/vkeyboard/control.sock", "/run/vkeyboard/control.sock"]


# --- the control socket -------------------------------------------------------------------


@pytest.fixture
def server(tmp_path):
    state = DaemonState()
    srv = ControlServer(state, tmp_path / "rt" / "control.sock", accept_poll_s=0.05)
    srv.start()
    yield srv
    srv.stop()


def test_socket_is_private(server):
    mode = os.stat(server.socket_path).st_mode
    assert stat.S_ISSOCK(mode) and stat.S_IMODE(mode) == 0o600
    assert stat.S_IMODE(os.stat(server.socket_path.parent).st_mode) == 0o700


def test_pause_resume_status_round_trip(server):
    reply = client_command("status", server.socket_path)
    assert reply["ok"] and reply["paused"] is False
    assert {"fps", "tracking", "frames", "dropped", "corrupt", "errors"} <= set(reply)
    assert client_command("pause", server.socket_path)["paused"] is True
    assert server.state.paused
    assert client_command("status", server.socket_path)["paused"] is True
    assert client_command("resume", server.socket_path)["paused"] is False


def test_unknown_command_is_answered_not_obeyed(server):
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as conn:
        conn.connect(str(server.socket_path))
        conn.sendall(b"type hello\n")
        reply = json.loads(conn.makefile().readline())
    assert reply["ok"] is False and "allowed: pause, resume, status" in reply["error"]
    assert not server.state.paused


def test_peer_credentials_are_the_kernels(server):
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as conn:
        conn.connect(str(server.socket_path))
        accepted = socket.fromfd(conn.fileno(), socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            pid, uid, _gid = peer_credentials(accepted)
        finally:
            accepted.close()
    assert uid == os.geteuid() and pid == os.getpid()


def test_another_user_is_refused_and_logged(tmp_path, caplog):
    # The server believes its owner is uid 4242: our real uid (a connecting "other user")
    # is not allowed, so the kernel-reported credentials must be refused.
    state = DaemonState()
    me = os.geteuid()
    with ControlServer(state, tmp_path / "control.sock", allowed_uids={4242}, accept_poll_s=0.05) as srv:
        with caplog.at_level(logging.WARNING, logger="vkeyboard.control"):
            with pytest.raises(UserError, match=rf"refused: uid {me} may not control vkeyboard"):
                client_command("pause", srv.socket_path)
    assert not state.pause_requested and not state.paused
    assert f"refused a connection from uid {me}" in caplog.text


def test_not_running_is_one_line(tmp_path):
    missing = tmp_path / "nothing" / "control.sock"
    with pytest.raises(UserError) as err:
        client_command("status", missing)
    assert str(err.value) == f"vkeyboard is not running (no control socket at {missing})"


def test_stale_socket_file(tmp_path):
    path = tmp_path / "control.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(path))
    dead.close()  # the file stays, nobody listens: a crashed daemon's leftover
    with pytest.raises(UserError, match="not running .stale control socket"):
        client_command("status", path)
    # A new server replaces the leftover.
    with ControlServer(DaemonState(), path, accept_poll_s=0.05) as srv:
        assert client_command("status", srv.socket_path)["ok"]
    assert not path.exists()


def test_second_server_does_not_steal_a_live_socket(server):
    with pytest.raises(UserError, match="another vkeyboard is serving"):
        ControlServer(DaemonState(), server.socket_path).start()
    assert client_command("status", server.socket_path)["ok"]


def test_client_rejects_unknown_command():
    with pytest.raises(ValueError, match="command must be one of"):
        client_command("type")


# --- the CLI --------------------------------------------------------------------------------


def test_cli_status_pause_and_not_running(server, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "COMMANDS", ["control"])  # only this module's commands
    assert cli.main(["status", "--socket", str(server.socket_path)]) == 0
    assert "vkeyboard: running, typing" in capsys.readouterr().out
    assert cli.main(["pause", "--socket", str(server.socket_path)]) == 0
    assert "paused" in capsys.readouterr().out
    assert cli.main(["status", "--json", "--socket", str(server.socket_path)]) == 0
    assert json.loads(capsys.readouterr().out)["paused"] is True
    assert cli.main(["resume", "--socket", str(server.socket_path)]) == 0
    assert cli.main(["status", "--socket", str(tmp_path / "none.sock")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"vkeyboard status: error: vkeyboard is not running (no control socket at {tmp_path / 'none.sock'})"


def test_register_adds_three_commands():
    parser = argparse.ArgumentParser()
    control_command.register(parser.add_subparsers(dest="command"))
    for name in ("pause", "resume", "status"):
        assert parser.parse_args([name]).control_command == name
