"""`vkeyboard devices`: the supported USB depth cameras plugged in, and whether we may open them.

    vkeyboard devices                # one line per camera, or "no depth camera connected"
    vkeyboard devices --udev-rules   # print the udev rules file for all supported cameras
"""
from __future__ import annotations

import argparse

from ..devices import list_devices, supported_summary, udev_rules


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "devices", help="list connected depth cameras and whether they can be opened",
        description="List the USB depth cameras vkeyboard supports that are connected (matched by "
                    "vendor:product id), the backend that drives each, and whether the current user "
                    "may open it (and what to do if not).")
    parser.add_argument("--udev-rules", action="store_true",
                        help="print the udev rules that let the logged-in user open every supported "
                             "camera (for /etc/udev/rules.d/60-vkeyboard.rules)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.udev_rules:
        print(udev_rules(), end="")
        return 0
    devices = list_devices()
    if not devices:
        print(f"no depth camera connected (supported: {supported_summary()})")
        return 0
    for device in devices:
        print(device.describe())
    return 0
