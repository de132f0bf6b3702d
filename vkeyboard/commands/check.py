"""`vkeyboard check [--config FILE]`: validate configuration, layout and calibration, start nothing.

Prints "ok: <what was checked>" and exits 0, or the one-line error and exits 2 (the CLI does that
for UserError/ValueError), like `keyd check`. Nothing here opens a camera or /dev/uinput.
"""
from __future__ import annotations

import math
from pathlib import Path

import yaml

from ..config import Config, load_config
from ..errors import UserError


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "check", help="validate the configuration, layout and calibration without starting anything")
    parser.add_argument("--config", metavar="FILE",
                        help="a configuration file on top of /etc and ~/.config (must exist)")
    parser.set_defaults(func=run)


def run(args) -> int:
    config = load_config(args.config)
    checked = [_describe_config(config), check_calibration(config), check_layout(config)]
    print("ok: " + "; ".join(part for part in checked if part))
    return 0


def _describe_config(config: Config) -> str:
    files = ", ".join(config.sources) if config.sources else "no files, defaults"
    return f"config ({files})"


def check_layout(config: Config) -> str:
    """Load the configured layout and check its codes are real evdev key names."""
    from ..layout import Layout, LayoutError  # lazily: the layout module is its own concern
    from ..sinks.uinput import key_code_numbers

    name = config.layout.name
    try:
        layout = Layout.load(name)
    except LayoutError as exc:
        if isinstance(exc, UserError):
            raise
        raise UserError(str(exc)) from None
    codes = list(getattr(layout, "codes", ()))
    key_code_numbers(codes, argument=f"layout {name}")
    return f"layout {name} ({len(codes)} keys)"


def check_calibration(config: Config) -> str:
    """Parse the configured calibration file, if any (vkeyboard.plane's loader when present)."""
    path = config.calibration.path
    if path is None:
        return "calibration: none configured"
    try:
        from ..plane import load_calibration
    except ImportError:
        load_calibration = _check_calibration_file
    load_calibration(path)
    return f"calibration {path}"


def _check_calibration_file(path: str) -> None:
    """The minimal check: YAML with `version`, `cam2plane` and `plane2layout` as finite 4x4."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise UserError(f"{path}: cannot read the calibration file: {exc.strerror or exc} "
                        f"(run the calibration, or fix calibration.path)") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark else ""
        raise UserError(f"{path}{where}: broken YAML in the calibration file") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: a calibration file is a mapping with version, cam2plane, plane2layout")
    if "version" not in data:
        raise UserError(f"{path}: version: required in a calibration file")
    for key in ("cam2plane", "plane2layout"):
        matrix = data.get(key)
        if not (isinstance(matrix, list) and len(matrix) == 4
                and all(isinstance(row, list) and len(row) == 4 for row in matrix)):
            raise UserError(f"{path}: {key}: expected a 4x4 matrix (4 rows of 4 numbers)")
        for row in matrix:
            for value in row:
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                    raise UserError(f"{path}: {key}: expected finite numbers, got {value!r}")
