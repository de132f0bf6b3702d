"""The camera id table and `vkeyboard devices` (listing through a stand-in for pyusb's find)."""
from __future__ import annotations

import re
import types

import pytest
import usb.core

from vkeyboard import devices
from vkeyboard.cli import main
from vkeyboard.devices import (DeviceTableError, UsbUnavailable, list_devices, load_camera_table,
                               udev_rules)


def fake_usb(*ids_bus_address):
    """usb.core.find stand-in: devices with idVendor, idProduct, bus, address."""
    found = [types.SimpleNamespace(idVendor=v, idProduct=p, bus=b, address=a) for v, p, b, a in ids_bus_address]

    def find(find_all=False):
        assert find_all
        return iter(found)

    return find


def test_packaged_table_parses_with_unique_hex_ids():
    table = load_camera_table()
    ids = [m.usb_id for m in table]
    assert len(ids) == len(set(ids))
    assert all(re.fullmatch(r"[0-9a-f]{4}:[0-9a-f]{4}", i) for i in ids)
    assert {m.backend for m in table} == {"openni2", "realsense"}
    by_id = {m.usb_id: m for m in table}
    # The cameras the issue names, with the backend that drives them.
    for usb_id, name, backend in [("8086:0aa5", "SR300", "realsense"), ("8086:0b48", "SR305", "realsense"),
                                  ("8086:0b07", "D435", "realsense"), ("1d27:0609", "Carmine 1.09", "openni2"),
                                  ("1d27:0601", "Xtion", "openni2"), ("045e:02ae", "Kinect", "openni2"),
                                  ("2bc5:0401", "Astra", "openni2")]:
        assert name in by_id[usb_id].name and by_id[usb_id].backend == backend


def test_every_table_entry_cites_a_source():
    text = (devices.resources.files("vkeyboard") / "data" / "depth_cameras.yaml").read_text()
    entries = [line for line in text.splitlines() if line.strip().startswith("- {")]
    assert entries and all(re.search(r"#\s*\[(rs|oni|fn|ob)\]", line) for line in entries)


@pytest.mark.parametrize("body, problem", [
    ('cameras:\n  - {vendor: "8086", product: "0b48", name: A, backend: realsense}\n'
     '  - {vendor: "8086", product: "0b48", name: B, backend: realsense}\n', r"cameras\[1\] repeats id 8086:0b48"),
    ("cameras:\n  - {vendor: 1d27, product: 0600, name: A, backend: openni2}\n", r"cameras\[0\]\.product .*in quotes"),
    ('cameras:\n  - {vendor: "8086", product: "0B48", name: A, backend: realsense}\n', r"cameras\[0\]\.product"),
    ('cameras:\n  - {vendor: "8086", product: "0b48", name: A, backend: v4l2}\n', r"cameras\[0\]\.backend"),
    ("cameras: [unclosed\n", "not valid YAML"),
    ("devices: []\n", "list under 'cameras'"),
])
def test_malformed_table_names_file_and_entry(tmp_path, body, problem):
    path = tmp_path / "cams.yaml"
    path.write_text(body)
    with pytest.raises(DeviceTableError, match=problem) as info:
        load_camera_table(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_listing_matches_known_ids_and_checks_access():
    find = fake_usb((0x8086, 0x0B48, 2, 7),            # SR305, may not be opened
                    (0x046D, 0xC52B, 1, 3),            # a mouse receiver: not a depth camera
                    (0x1D27, 0x0601, 1, 5))            # Xtion PRO LIVE, may be opened
    allowed = {"/dev/bus/usb/001/005"}
    found = list_devices(usb_find=find, access=lambda node, mode: node in allowed, exists=lambda node: True)
    assert [(d.name, d.backend, d.accessible) for d in found] == [
        ("Asus Xtion PRO LIVE", "openni2", True), ("Intel RealSense SR305", "realsense", False)]
    ready, denied = found
    assert ready.describe().endswith("ready (vkeyboard run --source openni2)")
    line = denied.describe()
    assert "8086:0b48" in line and "/dev/bus/usb/002/007" in line and "no permission" in line
    assert "udev" in line and "60-vkeyboard.rules" in line and "\n" not in line


def test_missing_device_node_is_explained():
    found = list_devices(usb_find=fake_usb((0x2BC5, 0x0401, 3, 2)), exists=lambda node: False)
    assert not found[0].accessible and "/dev/bus/usb/003/002 is missing" in found[0].describe()


def test_no_libusb_is_one_line():
    def find(find_all=False):
        raise usb.core.NoBackendError("No backend available")

    with pytest.raises(UsbUnavailable, match="no libusb backend") as info:
        list_devices(usb_find=find)
    assert "\n" not in str(info.value)


def test_permission_problem_for_a_source(monkeypatch):
    monkeypatch.setattr(devices, "_default_usb_find", lambda: fake_usb((0x8086, 0x0B48, 2, 7)))
    monkeypatch.setattr(devices.os, "access", lambda node, mode: False)
    monkeypatch.setattr(devices.os.path, "exists", lambda node: True)
    hint = devices.permission_problem("realsense")
    assert "Intel RealSense SR305" in hint and "no permission" in hint
    assert devices.permission_problem("openni2") is None


def test_devices_command_without_camera(monkeypatch, capsys):
    monkeypatch.setattr(devices, "_default_usb_find", lambda: fake_usb((0x046D, 0xC52B, 1, 3)))
    assert main(["devices"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    assert out[0].startswith("no depth camera connected (supported: Intel RealSense SR300")
    assert "Orbbec Astra" in out[0]


def test_devices_command_on_this_machine(capsys):
    """Real pyusb here: no camera in CI, so "no depth camera"; or one line per camera; or no libusb."""
    status = main(["devices"])
    captured = capsys.readouterr()
    if status == 2:
        assert "no libusb backend" in captured.err and len(captured.err.strip().splitlines()) == 1
    else:
        assert status == 0 and captured.out.strip()


def test_devices_command_lists_a_camera(monkeypatch, capsys):
    monkeypatch.setattr(devices, "_default_usb_find", lambda: fake_usb((0x8086, 0x0AA5, 1, 9)))
    assert main(["devices"]) == 0
    assert capsys.readouterr().out.startswith("Intel RealSense SR300 (8086:0aa5) on bus 001 device 009")


def test_udev_rules_cover_every_camera(capsys):
    rules = udev_rules()
    for m in load_camera_table():
        assert f'ATTR{{idVendor}}=="{m.vendor_id:04x}", ATTR{{idProduct}}=="{m.product_id:04x}"' in rules
    assert all(line.startswith(("#", "SUBSYSTEM==")) for line in rules.splitlines())
    assert main(["devices", "--udev-rules"]) == 0
    assert capsys.readouterr().out == rules


def test_the_shipped_udev_rules_cover_every_camera_in_the_table():
    """systemd/60-vkeyboard.rules and the device table must not drift apart."""
    from pathlib import Path

    from vkeyboard.devices import UDEV_GROUP, load_camera_table

    rules = (Path(__file__).resolve().parent.parent / "systemd" / "60-vkeyboard.rules").read_text()
    for m in load_camera_table():
        line = f'ATTR{{idVendor}}=="{m.vendor_id:04x}", ATTR{{idProduct}}=="{m.product_id:04x}"'
        assert line in rules, f"{m.name} ({m.vendor_id:04x}:{m.product_id:04x}) missing from the udev rules"
    assert f'GROUP="{UDEV_GROUP}"' in rules
