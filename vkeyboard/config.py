"""The service configuration: layered YAML files and flags, validated into dataclasses.

Layers, each overriding the one before, key by key (a file that sets `press.down_mm` leaves the
other `press` keys as the layers below set them):

  1. /etc/vkeyboard/config.yaml                       (the system; missing is fine)
  2. $XDG_CONFIG_HOME/vkeyboard/config.yaml           (default ~/.config; missing is fine)
  3. an explicit `--config FILE`                      (missing is an error)
  4. command-line flags (`overrides`)

A file looks like:

    version: 1
    source:  {spec: auto, fast: false, loop: false}
    sink:    {spec: uinput, max_hold_s: 10}
    layout:  {name: us-qwerty}
    calibration: {path: calibration.yaml}
    tracker: {solver: lm, hands: 2}
    daemon:  {watchdog: true, log_level: info, control_socket: null, lock_file: null, max_lag_frames: 3}
    press:   {...}                                     (the fields of vkeyboard.press.PressConfig)

Rules (every violation is one line naming the file, the line, the dotted key and what is allowed):
- `version: 1` is required in every file that sets anything; an empty file (or one with only
  comments) is accepted and contributes nothing. Other versions are refused, so a file written for
  a future format is never half understood.
- Unknown sections and keys are errors (a typo must not silently fall back to a default).
- Values are checked against the field types: int, float (ints accepted), bool, str, Literal
  choices, Optional (null); floats must be finite.
- Path fields (calibration.path, daemon.control_socket, daemon.lock_file) expand `~`, and a
  relative path is taken relative to the file that sets it (a service's working directory is /).
"""
from __future__ import annotations

import dataclasses
import math
import os
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from .errors import UserError

SYSTEM_CONFIG_PATH = Path("/etc/vkeyboard/config.yaml")
CONFIG_VERSION = 1
COMMAND_LINE = "command line"


class ConfigError(UserError, ValueError):
    """A configuration problem: one line naming the file, line, dotted key and the fix."""


# -- constraints on single values (used through field metadata) --------------------------------

def _greater_than(low: float) -> Callable[[Any], None]:
    def check(value):
        if not value > low:
            raise ValueError(f"must be > {low}, got {value!r}")
    return check


def _at_least(low: float) -> Callable[[Any], None]:
    def check(value):
        if not value >= low:
            raise ValueError(f"must be >= {low}, got {value!r}")
    return check


def _between(low: int, high: int) -> Callable[[Any], None]:
    def check(value):
        if not low <= value <= high:
            raise ValueError(f"must be between {low} and {high}, got {value!r}")
    return check


def _sink_spec(value: str) -> None:
    from .sinks import parse_sink_spec  # lazily: the sinks import evdev

    parse_sink_spec(value)


def _check(fn: Callable[[Any], None], **extra) -> dict:
    return {"check": fn, **extra}


PATH = {"path": True}

# -- the sections ------------------------------------------------------------------------------


@dataclass(frozen=True)
class SourceConfig:
    """Where depth frames come from: "auto" (the first connected depth camera), "openni2",
    "realsense", "replay:FILE" or "synthetic" (the virtual typist). The default is "auto", never
    the virtual typist: a service must not type a simulated sentence into the desktop."""

    spec: str = "auto"
    fast: bool = False   # do not pace frames to the source's clock (replays, tests)
    loop: bool = False   # start a replay again at its end


@dataclass(frozen=True)
class SinkConfig:
    """Where key events go, and the longest plausible key hold (seconds)."""

    spec: str = field(default="uinput", metadata=_check(_sink_spec))
    max_hold_s: float = field(default=10.0, metadata=_check(_greater_than(0)))


@dataclass(frozen=True)
class LayoutConfig:
    """The key layout: a shipped layout name or a path to a layout file."""

    name: str = "us-qwerty"


@dataclass(frozen=True)
class CalibrationConfig:
    """The calibration file (cam2plane, plane2layout); None: not calibrated yet."""

    path: str | None = field(default=None, metadata=PATH)


@dataclass(frozen=True)
class TrackerConfig:
    """The hand tracker: solver "lm" (Levenberg-Marquardt) or "pmf"; how many hands to track."""

    solver: Literal["lm", "pmf"] = "lm"
    hands: int = field(default=2, metadata=_check(_between(1, 2)))


@dataclass(frozen=True)
class DaemonConfig:
    """The service: systemd watchdog, log level, control socket and lock file (None: defaults in
    the runtime directory), how many frames behind the loop may fall before dropping frames."""

    watchdog: bool = True
    log_level: Literal["debug", "info", "warning"] = "info"
    control_socket: str | None = field(default=None, metadata=PATH)
    lock_file: str | None = field(default=None, metadata=PATH)
    max_lag_frames: int = field(default=3, metadata=_check(_at_least(0)))


def _press_config_class() -> type:
    # Imported lazily: vkeyboard.press owns the press thresholds; configuration only loads them.
    from .press import PressConfig

    return PressConfig


def _default_press():
    return _press_config_class()()


@dataclass
class Config:
    """Everything the service is configured by; `sources` are the files it came from, in order."""

    source: SourceConfig = field(default_factory=SourceConfig)
    sink: SinkConfig = field(default_factory=SinkConfig)
    layout: LayoutConfig = field(default_factory=LayoutConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    press: Any = field(default_factory=_default_press)  # vkeyboard.press.PressConfig
    sources: list[str] = field(default_factory=list)


def section_classes() -> dict[str, type]:
    """Section name -> dataclass, in the order files list them."""
    return {
        "source": SourceConfig, "sink": SinkConfig, "layout": LayoutConfig,
        "calibration": CalibrationConfig, "tracker": TrackerConfig, "daemon": DaemonConfig,
        "press": _press_config_class(),
    }


# -- the generic mechanism: a mapping into a dataclass ----------------------------------------

class _BadValue(Exception):
    """A value that does not fit a type; the message says what was expected."""


def _located(where: str, key: str, line: int | None) -> str:
    dotted = f"{where}.{key}" if where and not where.endswith(": ") else f"{where}{key}"
    return f"{dotted} (line {line})" if line else dotted


def _short_repr(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if tp is bool:
        return "true or false"
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join("null" if a is type(None) else _describe(a) for a in typing.get_args(tp))
    raise TypeError(f"configuration fields cannot have type {tp!r}")


def _convert(value: Any, tp: Any) -> Any:
    """`value` as type `tp` (int -> float where a float is wanted), or _BadValue saying why."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        members = typing.get_args(tp)
        if value is None and type(None) in members:
            return None
        for member in members:
            if member is type(None):
                continue
            try:
                return _convert(value, member)
            except _BadValue:
                pass
        raise _BadValue(f"expected {_describe(tp)}, got {_short_repr(value)}")
    if origin is Literal:
        allowed = typing.get_args(tp)
        # type() too: YAML's `true` must not pass for 1, nor 1 for 1.0.
        if any(value == a and type(value) is type(a) for a in allowed):
            return value
        raise _BadValue(f"{_short_repr(value)} is not allowed (allowed: {', '.join(repr(a) for a in allowed)})")
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            try:
                number = float(value)
            except OverflowError:  # a YAML integer too big for a float
                number = math.inf
            if not math.isfinite(number):
                raise _BadValue(f"expected a finite number, got {_short_repr(value)}")
            return number
    elif tp is str:
        if isinstance(value, str):
            return value
    else:
        raise TypeError(f"configuration fields cannot have type {tp!r}")
    raise _BadValue(f"expected {_describe(tp)}, got {_short_repr(value)}")


def _fields_of(cls: type) -> dict[str, tuple[dataclasses.Field, Any]]:
    if not dataclasses.is_dataclass(cls):
        raise ValueError(f"cls must be a dataclass, got {cls!r}")
    hints = typing.get_type_hints(cls)
    return {f.name: (f, hints[f.name]) for f in dataclasses.fields(cls) if f.init}


def convert_fields(cls: type, mapping: Mapping, where: str, *, lines: Mapping[str, int] | None = None,
                   base_dir: Path | None = None) -> dict[str, Any]:
    """Validate `mapping` against the fields of dataclass `cls`; returns the converted values.

    Only the keys present are returned (defaults are the dataclass's business). Errors are
    ConfigError "<where>.<key> (line N): <problem>". lines: key -> 1-based line, for messages.
    base_dir: relative path fields (metadata path=True) are joined to it.
    """
    lines = lines or {}
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{where}: expected a mapping of keys ({', '.join(_fields_of(cls))}), "
                          f"got {_short_repr(mapping)}")
    fields = _fields_of(cls)
    values = {}
    for key, value in mapping.items():
        if key not in fields:
            raise ConfigError(f"{_located(where, str(key), lines.get(key))}: unknown key "
                              f"(allowed: {', '.join(fields)})")
        f, tp = fields[key]
        try:
            converted = _convert(value, tp)
            if converted is not None and "check" in f.metadata:
                f.metadata["check"](converted)
        except (_BadValue, ValueError) as exc:
            raise ConfigError(f"{_located(where, key, lines.get(key))}: {exc}") from None
        if converted is not None and f.metadata.get("path"):
            converted = os.path.expanduser(converted)
            if base_dir is not None and not os.path.isabs(converted):
                converted = str(base_dir / converted)
        values[key] = converted
    return values


def _construct(cls: type, values: Mapping[str, Any], where: str) -> Any:
    """cls(**values), with missing required fields and __post_init__ checks as ConfigError."""
    fields = _fields_of(cls)
    for name, (f, _) in fields.items():
        if name not in values and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{_located(where, name, None)}: required ({_describe(fields[name][1])})")
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:
        # Checks across fields live in the dataclass; name the section and pass its words on.
        message = str(exc).replace("\n", " ")
        raise ConfigError(f"{where}: {message}") from None


def dataclass_from_mapping(cls: type, mapping: Mapping, where: str, *,
                           lines: Mapping[str, int] | None = None) -> Any:
    """Build dataclass `cls` from `mapping`, validating names and types.

    where: the location for messages, file and dotted section, e.g. "/etc/vkeyboard/config.yaml: press";
        errors read "<where>.<key>: <problem> (allowed: ...)".
    Supported field types: int, float (ints converted), bool, str, Literal[...], Optional[...].
    """
    return _construct(cls, convert_fields(cls, mapping, where, lines=lines), where)


# -- files -------------------------------------------------------------------------------------

def _key_lines(node: yaml.Node | None, path: str) -> dict[tuple[str, ...], int]:
    """(section, key) -> 1-based line of each key in the document; duplicates are errors."""
    lines: dict[tuple[str, ...], int] = {}

    def walk(node, prefix):
        if not isinstance(node, yaml.MappingNode):
            return
        seen = set()
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else str(key_node)
            here = (*prefix, key)
            line = key_node.start_mark.line + 1
            if key in seen:
                raise ConfigError(f"{path}: {'.'.join(here)} (line {line}): duplicate key")
            seen.add(key)
            lines[here] = line
            if len(prefix) == 0:
                walk(value_node, here)

    walk(node, ())
    return lines


def read_config_file(path: Path) -> tuple[dict, dict[tuple[str, ...], int]]:
    """Parse one YAML file: (the mapping, key path -> line). Empty file -> ({}, {})."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or exc
        raise ConfigError(f"{path}: cannot read the configuration file: {reason}") from None
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        problem = (exc.problem or exc.context or "not valid YAML").replace("\n", " ")
        raise ConfigError(f"{path}{where}: broken YAML: {problem}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: broken YAML: {str(exc).splitlines()[0]}") from None
    finally:
        loader.dispose()
    if data is None:
        return {}, {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path} (line 1): the top level must be a mapping of sections "
                          f"(version, {', '.join(section_classes())}), got {_short_repr(data)}")
    return data, _key_lines(node, str(path))


def _file_layer(path: Path) -> dict[str, dict[str, Any]]:
    """One file's converted values by section (only the keys it sets)."""
    data, lines = read_config_file(path)
    if not data:
        return {}
    if "version" not in data:
        raise ConfigError(f"{path}: version: required, add `version: {CONFIG_VERSION}` at the top")
    version = data["version"]
    if not (type(version) is int and version == CONFIG_VERSION):
        raise ConfigError(f"{_located(f'{path}: ', 'version', lines.get(('version',)))}: "
                          f"{_short_repr(version)} is not supported (allowed: {CONFIG_VERSION})")
    classes = section_classes()
    layer = {}
    for section, mapping in data.items():
        if section == "version":
            continue
        if section not in classes:
            raise ConfigError(f"{_located(f'{path}: ', str(section), lines.get((section,)))}: unknown section "
                              f"(allowed: version, {', '.join(classes)})")
        if mapping is None:  # `press:` with nothing under it
            continue
        section_lines = {k[1]: v for k, v in lines.items() if len(k) == 2 and k[0] == section}
        where = _located(f"{path}: ", section, None)
        if not isinstance(mapping, Mapping):
            raise ConfigError(f"{_located(f'{path}: ', section, lines.get((section,)))}: expected a mapping "
                              f"of keys ({', '.join(_fields_of(classes[section]))}), got {_short_repr(mapping)}")
        layer[section] = convert_fields(classes[section], mapping, where, lines=section_lines,
                                        base_dir=path.parent)
    return layer


def _override_layer(overrides: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Flags as a layer: {"sink": {"spec": "stdout"}} or {"sink.spec": "stdout"}; None = not given."""
    nested: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        if isinstance(value, Mapping):
            for sub, sub_value in value.items():
                nested.setdefault(key, {})[sub] = sub_value
        else:
            section, dot, sub = str(key).partition(".")
            if not dot:
                raise ConfigError(f"{COMMAND_LINE}: {key}: expected section.key (e.g. sink.spec)")
            nested.setdefault(section, {})[sub] = value
    classes = section_classes()
    layer = {}
    for section, mapping in nested.items():
        if section not in classes:
            raise ConfigError(f"{COMMAND_LINE}: {section}: unknown section (allowed: {', '.join(classes)})")
        given = {k: v for k, v in mapping.items() if v is not None}
        layer[section] = convert_fields(classes[section], given, f"{COMMAND_LINE}: {section}")
    return layer


def user_config_path(env: Mapping[str, str] = os.environ) -> Path:
    """$XDG_CONFIG_HOME/vkeyboard/config.yaml; XDG_CONFIG_HOME unset or relative -> $HOME/.config."""
    base = env.get("XDG_CONFIG_HOME", "")
    if not base or not os.path.isabs(base):
        home = env.get("HOME") or str(Path.home())
        base = os.path.join(home, ".config")
    return Path(base) / "vkeyboard" / "config.yaml"


def load_config(explicit_path: str | os.PathLike | None = None, overrides: Mapping[str, Any] | None = None,
                env: Mapping[str, str] = os.environ, *,
                system_path: str | os.PathLike | None = None) -> Config:
    """The configuration from the layers (system < user < explicit < overrides), validated.

    explicit_path: `--config FILE`; must exist. overrides: flag values by section (nested dicts or
    "section.key" keys; None values mean "flag not given"). env: for XDG_CONFIG_HOME and HOME.
    system_path: None -> SYSTEM_CONFIG_PATH (/etc/vkeyboard/config.yaml).
    Raises ConfigError (one line: file, line, dotted key, what is allowed).
    """
    layers: list[tuple[str, dict]] = []
    sources: list[str] = []
    if system_path is None:
        system_path = SYSTEM_CONFIG_PATH
    candidates = [(Path(system_path), False), (user_config_path(env), False)]
    if explicit_path is not None:
        candidates.append((Path(explicit_path), True))
    for path, must_exist in candidates:
        try:
            layer = _file_layer(path)
        except FileNotFoundError:
            if must_exist:
                raise ConfigError(f"{path}: configuration file not found (given with --config)") from None
            continue
        layers.append((str(path), layer))
        sources.append(str(path))
    if overrides:
        layers.append((COMMAND_LINE, _override_layer(overrides)))

    # Merge key by key, remembering who set each section, for errors raised across fields.
    merged: dict[str, dict[str, Any]] = {}
    setters: dict[str, list[str]] = {}
    for origin, layer in layers:
        for section, values in layer.items():
            merged.setdefault(section, {}).update(values)
            if values:
                setters.setdefault(section, []).append(origin)
    sections = {}
    for section, cls in section_classes().items():
        origins = ", ".join(setters.get(section, [])) or "defaults"
        sections[section] = _construct(cls, merged.get(section, {}), f"{origins}: {section}")
    return Config(**sections, sources=sources)
