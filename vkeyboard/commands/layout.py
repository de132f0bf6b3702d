"""`vkeyboard layout`: list, check and import keyboard layouts.

    vkeyboard layout list
    vkeyboard layout check NAME_OR_FILE
    vkeyboard layout import FILE.json --out FILE.yaml [--name NAME] [--skip-unknown] [--force]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import yaml

from ..errors import UserError
from ..layout import Layout, available_layouts, format_layout_yaml, layout_search_path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "layout", help="list, check and import keyboard layouts",
        description="Keyboard layouts: YAML files of key rectangles, evdev codes and characters. "
                    "Searched in $VKEYBOARD_LAYOUTS, the checkout's layouts/ and /usr/share/vkeyboard/layouts.")
    actions = parser.add_subparsers(dest="layout_action", metavar="ACTION", required=True)

    actions.add_parser("list", help="the layouts on the search path")

    check = actions.add_parser("check", help="load and validate a layout, print its size")
    check.add_argument("layout", metavar="NAME_OR_FILE", help="a layout name (us-qwerty) or a .yaml file")

    imp = actions.add_parser(
        "import", help="convert a keyboard-layout-editor JSON file into a layout YAML file",
        description="Import a keyboard-layout-editor.com layout (Download JSON, or the Raw data text) "
                    "into vkeyboard's YAML format, mapping its legends to evdev codes of a US layout.")
    imp.add_argument("input", metavar="FILE.json", type=Path, help="the KLE JSON file")
    imp.add_argument("--out", required=True, type=Path, metavar="FILE.yaml", help="the layout file to write")
    imp.add_argument("--name", help="the layout's name (default: the KLE metadata's name, else the file name)")
    imp.add_argument("--skip-unknown", action="store_true",
                     help="drop keys whose legend has no evdev code, with a warning, instead of failing")
    imp.add_argument("--force", action="store_true", help="replace FILE.yaml if it exists")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.layout_action == "list":
        return _list()
    if args.layout_action == "check":
        return _check(args.layout)
    return _import(args)


def _describe(layout: Layout) -> str:
    width, height = layout.size_m
    return (f"{layout.name}: {len(layout.keys)} keys, {width / layout.unit_m:.2f}u x "
            f"{height / layout.unit_m:.2f}u ({width * 1000:.1f} x {height * 1000:.1f} mm)")


def _list() -> int:
    found = available_layouts()
    if not found:
        dirs = ", ".join(map(str, layout_search_path()))
        raise UserError(f"no layouts found in {dirs}; set $VKEYBOARD_LAYOUTS to a directory of .yaml files")
    for name, path in found.items():
        print(f"{name}\t{path}")
    return 0


def _check(name_or_path: str) -> int:
    layout = Layout.load(name_or_path)
    print(f"{_describe(layout)}, from {layout.source}")
    return 0


def _import(args: argparse.Namespace) -> int:
    from ..kle import import_kle_file

    source, out = args.input, args.out
    if out.exists() and out.resolve() == source.resolve():
        raise UserError(f"{out}: --out is the input file; choose another name (the input is never overwritten)")
    if out.exists() and not args.force:
        raise UserError(f"{out}: exists; pass --force to replace it, or choose another --out")
    result = import_kle_file(source, name=args.name, skip_unknown=args.skip_unknown)
    for warning in result.warnings:
        print(f"vkeyboard layout import: warning: {warning}", file=sys.stderr)
    text = format_layout_yaml(result.data, header=f"Imported from {source.name} by `vkeyboard layout import`; "
                                                  f"edit freely (format: vkeyboard/layout.py).")
    # Validate exactly what will be on disk before it gets there.
    layout = Layout.from_dict(yaml.safe_load(text), source=str(out))
    if not out.parent.is_dir():
        raise UserError(f"{out}: the directory {out.parent} does not exist; create it first")
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    print(f"wrote {out}: {_describe(layout)}; use it with --layout {out}")
    return 0
