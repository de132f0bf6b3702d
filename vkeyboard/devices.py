"""Which supported depth cameras are plugged in (USB vendor:product ids), and may we open them?

The table of ids is package data (`vkeyboard/data/depth_cameras.yaml`, each id with its
source). Listing uses pyusb; whether the current user may open a camera is whether they may
read and write its device node /dev/bus/usb/BBB/DDD, which is what libusb opens.
"""
from __future__ import annotations

import grp
import os
import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Callable, Iterable

import yaml

from .errors import UserError

BACKENDS = ("openni2", "realsense")
UDEV_RULES_NAME = "60-vkeyboard.rules"
UDEV_GROUP = "video"   # as systemd/60-vkeyboard.rules and the service unit (SupplementaryGroups)
_HEX_ID = re.compile(r"^[0-9a-f]{4}$")
_TABLE_RESOURCE = ("vkeyboard", "data/depth_cameras.yaml")

INSTALL_RULE_ADVICE = (f"install the udev rule (`vkeyboard devices --udev-rules | sudo tee "
                       f"/etc/udev/rules.d/{UDEV_RULES_NAME}`, the same as systemd/{UDEV_RULES_NAME}), "
                       f"run `sudo udevadm control --reload`, then unplug and replug the camera")


class DeviceTableError(UserError, ValueError):
    """The camera table is malformed: names the file, the entry and the field."""


class UsbUnavailable(UserError):
    """USB devices cannot be listed (pyusb has no libusb backend)."""


@dataclass(frozen=True)
class CameraModel:
    """One supported camera: USB ids, a human name and the backend that drives it."""

    vendor_id: int
    product_id: int
    name: str
    backend: str

    @property
    def usb_id(self) -> str:
        """"vvvv:pppp", as lsusb prints it."""
        return f"{self.vendor_id:04x}:{self.product_id:04x}"


@dataclass(frozen=True)
class DetectedDevice:
    """A connected supported camera.

    node: its /dev/bus/usb/BBB/DDD device node. accessible: the current user may read and
    write it. problem, advice: why not and what to do (None when accessible).
    """

    model: CameraModel
    bus: int
    address: int
    node: str
    accessible: bool
    problem: str | None = None
    advice: str | None = None

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def backend(self) -> str:
        return self.model.backend

    def describe(self) -> str:
        """One line for `vkeyboard devices`."""
        head = (f"{self.name} ({self.model.usb_id}) on bus {self.bus:03d} device {self.address:03d}: "
                f"backend {self.backend}")
        if self.accessible:
            return f"{head}, ready (vkeyboard run --source {self.backend})"
        return f"{head}, {self.problem}: {self.advice}"


def load_camera_table(path: str | os.PathLike | None = None) -> tuple[CameraModel, ...]:
    """The supported cameras, validated. path: a YAML table; default the packaged one.

    Raises DeviceTableError naming the file, entry and field that is wrong, including a
    vendor:product id listed twice.
    """
    if path is None:
        return _packaged_table()
    path = Path(path)
    return _parse_table(path.read_text(encoding="utf-8"), str(path))


@lru_cache(maxsize=1)
def _packaged_table() -> tuple[CameraModel, ...]:
    package, name = _TABLE_RESOURCE
    resource = resources.files(package).joinpath(name)
    return _parse_table(resource.read_text(encoding="utf-8"), str(resource))


def _parse_table(text: str, where: str) -> tuple[CameraModel, ...]:
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise DeviceTableError(f"{where}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("cameras"), list):
        raise DeviceTableError(f"{where}: expected a mapping with a list under 'cameras'")
    models: list[CameraModel] = []
    seen: dict[tuple[int, int], int] = {}
    for n, entry in enumerate(doc["cameras"]):
        if not isinstance(entry, dict):
            raise DeviceTableError(f"{where}: cameras[{n}] must be a mapping")
        ids = []
        for field in ("vendor", "product"):
            value = entry.get(field)
            if not isinstance(value, str) or not _HEX_ID.match(value):
                raise DeviceTableError(f"{where}: cameras[{n}].{field} must be 4 lowercase hex digits "
                                       f"in quotes, got {value!r}")
            ids.append(int(value, 16))
        name = entry.get("name")
        if not isinstance(name, str) or not name.strip():
            raise DeviceTableError(f"{where}: cameras[{n}].name must be a non-empty string")
        backend = entry.get("backend")
        if backend not in BACKENDS:
            raise DeviceTableError(f"{where}: cameras[{n}].backend must be one of {BACKENDS}, got {backend!r}")
        key = (ids[0], ids[1])
        if key in seen:
            raise DeviceTableError(f"{where}: cameras[{n}] repeats id {ids[0]:04x}:{ids[1]:04x} "
                                   f"of cameras[{seen[key]}]")
        seen[key] = n
        models.append(CameraModel(vendor_id=ids[0], product_id=ids[1], name=name.strip(), backend=backend))
    return tuple(models)


def supported_summary(table: Iterable[CameraModel] | None = None) -> str:
    """The supported camera names, comma-separated, for "no camera" messages."""
    names = [m.name for m in (load_camera_table() if table is None else table)]
    return ", ".join(dict.fromkeys(names))


def _default_usb_find():
    try:
        import usb.core
    except ImportError as exc:                      # pyusb is a dependency; be clear if it is gone
        raise UsbUnavailable("cannot list USB devices: pyusb is not installed (pip install pyusb)") from exc
    return usb.core.find


def _no_backend_error() -> type[Exception]:
    try:
        import usb.core
        return usb.core.NoBackendError
    except ImportError:
        return RuntimeError


def list_devices(usb_find: Callable | None = None, table: Iterable[CameraModel] | None = None,
                 access: Callable[[str, int], bool] | None = None,
                 exists: Callable[[str], bool] | None = None) -> list[DetectedDevice]:
    """The connected supported cameras, in bus/address order.

    usb_find: pyusb's `usb.core.find` (called as usb_find(find_all=True); each device has
    idVendor, idProduct, bus, address); table: the supported models (default: packaged).
    access/exists: default os.access/os.path.exists (looked up at call time).
    Raises UsbUnavailable (one line) when pyusb has no libusb backend.
    """
    find = _default_usb_find() if usb_find is None else usb_find
    access = os.access if access is None else access
    exists = os.path.exists if exists is None else exists
    by_id = {(m.vendor_id, m.product_id): m for m in (load_camera_table() if table is None else table)}
    try:
        usb_devices = list(find(find_all=True))
    except _no_backend_error() as exc:
        raise UsbUnavailable("cannot list USB devices: pyusb found no libusb backend "
                             "(install libusb: sudo apt install libusb-1.0-0)") from exc
    found = []
    for dev in usb_devices:
        model = by_id.get((int(dev.idVendor), int(dev.idProduct)))
        if model is None:
            continue
        bus, address = int(dev.bus), int(dev.address)
        node = f"/dev/bus/usb/{bus:03d}/{address:03d}"
        found.append(_check_access(model, bus, address, node, access, exists))
    return sorted(found, key=lambda d: (d.bus, d.address))


def _check_access(model: CameraModel, bus: int, address: int, node: str,
                  access: Callable[[str, int], bool], exists: Callable[[str], bool]) -> DetectedDevice:
    if not exists(node):
        return DetectedDevice(model, bus, address, node, False,
                              problem=f"its device node {node} is missing",
                              advice="mount /dev/bus/usb (in a container, pass the USB device through)")
    if access(node, os.R_OK | os.W_OK):
        return DetectedDevice(model, bus, address, node, True)
    advice = INSTALL_RULE_ADVICE
    group = _writable_group(node)
    if group:
        advice += f"; or join group {group} (sudo usermod -aG {group} $USER, then log in again)"
    return DetectedDevice(model, bus, address, node, False,
                          problem=f"no permission to open {node}", advice=advice)


def _writable_group(node: str) -> str | None:
    """The group that may read and write `node`, if any (joining it grants access)."""
    try:
        st = os.stat(node)
        if st.st_mode & 0o060 == 0o060 and st.st_gid != 0:
            return grp.getgrgid(st.st_gid).gr_name
    except (OSError, KeyError):
        pass
    return None


def permission_problem(backend: str, usb_find: Callable | None = None) -> str | None:
    """For a source that failed to open: "camera X: no permission ...: what to do", or None.

    Finds a connected camera of `backend` that the current user may not open. Never raises:
    it only refines another error message.
    """
    try:
        devices = list_devices(usb_find=usb_find)
    except Exception:                               # no libusb, no /dev: nothing to add
        return None
    for dev in devices:
        if dev.backend == backend and not dev.accessible:
            return f"{dev.name} ({dev.model.usb_id}): {dev.problem}; {dev.advice}"
    return None


def udev_rules(table: Iterable[CameraModel] | None = None) -> str:
    """The udev rules file granting access to every camera in the table.

    MODE 0660 + GROUP video for the service and scripts; TAG uaccess gives the logged-in desktop
    user access through systemd-logind (hence the 60- prefix: before 73-seat-late.rules).
    """
    lines = [
        "# vkeyboard: let the logged-in user (uaccess) and group video open supported depth cameras.",
        "# Generated by `vkeyboard devices --udev-rules` from vkeyboard/data/depth_cameras.yaml.",
        f"# Install: sudo cp {UDEV_RULES_NAME} /etc/udev/rules.d/ && sudo udevadm control --reload,",
        "# then unplug and replug the camera.",
    ]
    for m in (load_camera_table() if table is None else table):
        ids = f'ATTRS{{idVendor}}=="{m.vendor_id:04x}", ATTRS{{idProduct}}=="{m.product_id:04x}"'
        lines.append(f"# {m.name} ({m.backend})")
        lines.append(f'SUBSYSTEM=="usb", {ids.replace("ATTRS", "ATTR")}, MODE="0660", '
                     f'GROUP="{UDEV_GROUP}", TAG+="uaccess"')
        if m.backend == "realsense":   # librealsense may also stream through the V4L2 nodes
            lines.append(f'SUBSYSTEM=="video4linux", {ids}, MODE="0660", GROUP="{UDEV_GROUP}", '
                         f'TAG+="uaccess"')
    return "\n".join(lines) + "\n"
