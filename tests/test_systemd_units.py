"""The systemd unit, udev rules, modules-load and sysusers files: hardened, consistent, valid.

With systemd installed (Debian's `systemd` package; `apt-get install -y systemd`) the unit
also goes through `systemd-analyze verify` and `systemd-analyze security --offline=yes`.
"""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

SYSTEMD = Path(__file__).resolve().parent.parent / "systemd"
UNIT = SYSTEMD / "vkeyboard.service"
RULES = SYSTEMD / "60-vkeyboard.rules"
# Measured with systemd 252 (Debian 12): 0.6 "SAFE". A little headroom for other versions'
# weights; anything above means a hardening line went missing.
MAX_EXPOSURE = 1.0


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """{section: {key: [values in order]}}; repeated keys (DeviceAllow=) keep every value."""
    sections: dict[str, dict[str, list[str]]] = {}
    current = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        assert current is not None, f"directive outside a section: {line}"
        key, sep, value = line.partition("=")
        assert sep, f"not a directive: {line}"
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


@pytest.fixture(scope="module")
def service() -> dict[str, list[str]]:
    return parse_unit(UNIT.read_text())["Service"]


def test_service_basics(service):
    assert service["Type"] == ["notify"] and service["NotifyAccess"] == ["main"]
    assert service["WatchdogSec"] == ["10"] and service["Restart"] == ["on-failure"]
    assert service["ExecStart"] == ["/usr/local/bin/vkeyboard run --sink uinput"]
    assert service["ExecReload"] == ["/bin/kill -HUP $MAINPID"]
    assert service["User"] == ["vkeyboard"]
    assert set(service["SupplementaryGroups"][0].split()) == {"input", "video"}
    assert service["RuntimeDirectory"] == ["vkeyboard"] and service["RuntimeDirectoryMode"] == ["0700"]


@pytest.mark.parametrize("key, value", [
    ("NoNewPrivileges", "yes"), ("ProtectSystem", "strict"), ("ProtectHome", "yes"),
    ("PrivateNetwork", "yes"), ("PrivateTmp", "yes"), ("DevicePolicy", "closed"),
    ("CapabilityBoundingSet", ""), ("SystemCallFilter", "@system-service"),
    ("LockPersonality", "yes"), ("UMask", "0077"),
    ("ProtectKernelTunables", "yes"), ("ProtectKernelModules", "yes"),
    ("ProtectControlGroups", "yes"), ("RestrictNamespaces", "yes"), ("RestrictRealtime", "yes"),
    ("ProtectClock", "yes"), ("ProtectHostname", "yes"), ("SystemCallArchitectures", "native"),
    ("PrivateUsers", "no"),  # on purpose: see the unit's comment
])
def test_hardening_directive(service, key, value):
    assert value in service.get(key, []), f"{key}={value} missing from {UNIT.name}"


def test_the_compiled_fitter_can_run_and_keep_its_cache(service):
    """numba compiles the fitter's loops at run time: it needs executable memory it has written
    (or it refuses to import), and a writable cache, which ProtectSystem=strict leaves only
    under the service's own directories."""
    assert service["MemoryDenyWriteExecute"] == ["no"]
    cache = [v.partition("=")[2] for v in service["Environment"] if v.startswith("NUMBA_CACHE_DIR=")]
    assert cache and cache[0].startswith(f"/var/cache/{service['CacheDirectory'][0]}/")
    assert service["CacheDirectoryMode"] == ["0700"]


def test_devices_and_sockets_are_the_minimum(service):
    assert service["DeviceAllow"] == ["/dev/uinput rw", "char-usb_device rw", "char-video4linux rw"]
    # AF_UNIX for the control socket and sd_notify, AF_NETLINK for libusb's hotplug monitor.
    assert service["RestrictAddressFamilies"] == ["AF_UNIX AF_NETLINK"]
    assert "PrivateDevices" not in service or service["PrivateDevices"] == ["no"]


def parse_rules(text: str) -> list[dict[str, str]]:
    """udev rules as [{"KEY" or "ATTR{x}": "op value"}], checking each token's syntax."""
    token = re.compile(r'^([A-Z_]+(?:\{[A-Za-z_]+\})?)(==|!=|\+=|:=|=)"([^"]*)"$')
    rules = []
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        rule = {}
        for part in line.split(", "):
            match = token.match(part.strip())
            assert match, f"bad udev token {part!r} in: {line}"
            key, op, value = match.groups()
            rule[key] = f"{op}{value}"
        rules.append(rule)
    return rules


def test_udev_rules():
    rules = parse_rules(RULES.read_text())
    uinput = [r for r in rules if r.get("KERNEL") == "==uinput"]
    assert uinput == [{"KERNEL": "==uinput", "SUBSYSTEM": "==misc", "GROUP": "=input",
                       "MODE": "=0660", "OPTIONS": "+=static_node=uinput"}]
    cameras = {(r["ATTR{idVendor}"][2:], r["ATTR{idProduct}"][2:]) for r in rules if "ATTR{idVendor}" in r}
    assert cameras == {
        ("8086", "0aa5"), ("8086", "0b48"), ("8086", "0ad3"), ("8086", "0b07"), ("8086", "0b3a"),
        ("8086", "0b5b"), ("8086", "0b5c"), ("1d27", "0600"), ("1d27", "0601"), ("1d27", "0609"),
        ("045e", "02ae"), ("045e", "02b0"), ("045e", "02bf"),
        ("2bc5", "0401"), ("2bc5", "0402"), ("2bc5", "0403"), ("2bc5", "0404"), ("2bc5", "0407")}
    for r in rules:
        if "ATTR{idVendor}" in r:
            assert (r["GROUP"], r["MODE"], r["TAG"]) == ("=video", "=0660", "+=uaccess")
    assert all(r["MODE"] == "=0660" for r in rules if "MODE" in r)  # nothing world-writable


def test_groups_agree_across_files(service):
    groups_of_rules = {r["GROUP"][1:] for r in parse_rules(RULES.read_text()) if "GROUP" in r}
    assert groups_of_rules <= set(service["SupplementaryGroups"][0].split())
    sysusers = (SYSTEMD / "vkeyboard.sysusers.conf").read_text()
    for group in groups_of_rules:
        assert re.search(rf"^m vkeyboard {group}$", sysusers, re.M)


def test_modules_load():
    lines = [l.strip() for l in (SYSTEMD / "vkeyboard-uinput.conf").read_text().splitlines()]
    assert [l for l in lines if l and not l.startswith("#")] == ["uinput"]


# --- with systemd's own tools ---------------------------------------------------------------

needs_analyze = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None,
    reason="systemd-analyze is not installed (Debian: apt-get install -y systemd)")


def unit_with_fake_binary(tmp_path: Path, extra: str = "") -> Path:
    """The unit with ExecStart pointing at an executable that exists (verify checks it)."""
    binary = tmp_path / "vkeyboard"
    binary.write_text("#!/bin/sh\n")
    binary.chmod(0o755)
    text = UNIT.read_text().replace("/usr/local/bin/vkeyboard", str(binary))
    text = text.replace("[Install]", extra + "\n[Install]") if extra else text
    unit = tmp_path / "vkeyboard.service"
    unit.write_text(text)
    return unit


@needs_analyze
def test_systemd_analyze_verify_is_clean(tmp_path):
    unit = unit_with_fake_binary(tmp_path)
    result = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and result.stderr.strip() == "", result.stderr


@needs_analyze
def test_systemd_analyze_verify_catches_a_bad_directive(tmp_path):
    """The check above can fail: a typo in the sandbox is reported."""
    (tmp_path / "bad").mkdir()
    unit = unit_with_fake_binary(tmp_path / "bad", extra="ProtectSystem=very")
    result = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert "Failed to parse protect system value, ignoring: very" in result.stderr


@needs_analyze
def test_systemd_analyze_security_exposure(tmp_path):
    unit = unit_with_fake_binary(tmp_path)
    result = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(unit)],
                            capture_output=True, text=True, timeout=60)
    match = re.search(r"Overall exposure level for vkeyboard\.service: (\d+\.\d+)", result.stdout)
    assert match, result.stdout + result.stderr
    exposure = float(match.group(1))
    assert exposure <= MAX_EXPOSURE, f"exposure {exposure} > {MAX_EXPOSURE}:\n{result.stdout}"


@pytest.mark.skipif(shutil.which("systemd-sysusers") is None, reason="systemd-sysusers is not installed")
def test_sysusers_file_is_valid(tmp_path):
    (tmp_path / "etc").mkdir()
    conf = SYSTEMD / "vkeyboard.sysusers.conf"
    result = subprocess.run(["systemd-sysusers", f"--root={tmp_path}", "--dry-run", str(conf)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "Creating user 'vkeyboard'" in result.stdout + result.stderr


def test_without_executable_memory_the_cli_says_so_in_one_line():
    """Under a W^X policy (prctl PR_SET_MDWE, what MemoryDenyWriteExecute=yes sets) numba cannot
    run: the command fails with one line that says what to allow, not a traceback."""
    import sys

    code = ("import ctypes, sys\n"
            "if ctypes.CDLL(None, use_errno=True).prctl(65, 1, 0, 0, 0) != 0:\n"
            "    sys.exit(77)\n"
            "from vkeyboard.cli import main\n"
            "sys.exit(main(['demo']))\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    if result.returncode == 77:
        pytest.skip("this kernel has no PR_SET_MDWE (Linux < 6.3)")
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert lines[0].startswith("vkeyboard demo: error: ") and "MemoryDenyWriteExecute=no" in lines[0]
