"""Configuration: layering (etc < xdg < --config < flags), every kind of one-line error, the generic
dataclass mechanism, and `vkeyboard check` exit codes."""
from __future__ import annotations

import importlib.util
import os
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pytest

from vkeyboard import cli
from vkeyboard import config as config_module
from vkeyboard.config import (ConfigError, SinkConfig, TrackerConfig, dataclass_from_mapping,
                              load_config, user_config_path)
from vkeyboard.commands.check import _check_calibration_file
from vkeyboard.errors import UserError


@dataclass(frozen=True)
class StandInPress:
    """A press-thresholds dataclass of the kind vkeyboard.press.PressConfig is."""

    down_mm: float = 8.0
    up_mm: float = 12.0
    debounce_frames: int = 2

    def __post_init__(self):
        if not self.down_mm < self.up_mm:
            raise ValueError(f"down_mm ({self.down_mm}) must be below up_mm ({self.up_mm})")


@dataclass(frozen=True)
class Typed:
    ratio: float
    count: int = 1
    name: str = "x"
    flag: bool = False
    mode: Literal["a", "b"] = "a"
    path: str | None = None


@pytest.fixture(autouse=True)
def press_class(monkeypatch):
    """The real PressConfig once vkeyboard.press exists; until then the stand-in."""
    try:
        from vkeyboard.press import PressConfig
    except ImportError:
        monkeypatch.setattr(config_module, "_press_config_class", lambda: StandInPress)
        return StandInPress
    return PressConfig


@pytest.fixture
def layers(tmp_path):
    """Paths of the three file layers and an env whose XDG_CONFIG_HOME is under tmp_path."""
    system = tmp_path / "etc" / "config.yaml"
    xdg = tmp_path / "xdg"
    user = xdg / "vkeyboard" / "config.yaml"
    explicit = tmp_path / "explicit.yaml"
    for path in (system, user):
        path.parent.mkdir(parents=True)
    env = {"XDG_CONFIG_HOME": str(xdg), "HOME": str(tmp_path / "home")}
    return system, user, explicit, env


def write(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text).lstrip("\n"))
    return path


def load(layers, explicit=None, overrides=None):
    system, _, _, env = layers
    return load_config(explicit, overrides, env, system_path=system)


def error_of(layers, text, which=0) -> str:
    path = layers[which]
    write(path, text)
    with pytest.raises(ConfigError) as info:
        load(layers, explicit=path if which == 2 else None)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


# -- layering ----------------------------------------------------------------------------------

def test_no_files_gives_the_defaults(layers):
    config = load(layers)
    assert config.sources == []
    assert config.sink == SinkConfig(spec="uinput", max_hold_s=10.0)
    assert config.source.spec == "auto" and config.layout.name == "us-qwerty"
    assert config.tracker == TrackerConfig(solver="lm", hands=2)
    assert config.calibration.path is None


def test_layers_override_key_by_key_in_order(layers):
    system, user, explicit, env = layers
    write(system, """
        version: 1
        sink: {spec: stdout, max_hold_s: 5}
        tracker: {hands: 1}
        daemon: {log_level: warning}
    """)
    write(user, """
        version: 1
        sink: {max_hold_s: 6}
        layout: {name: de-qwertz}
        daemon: {max_lag_frames: 7}
    """)
    write(explicit, """
        version: 1
        sink:
          max_hold_s: 7
        tracker:
          solver: pmf
    """)
    config = load(layers, explicit=explicit, overrides={"sink": {"max_hold_s": 8}, "source.spec": "replay:x.npz",
                                                         "source.fast": None})
    assert config.sources == [str(system), str(user), str(explicit)]
    assert config.sink == SinkConfig(spec="stdout", max_hold_s=8.0)   # spec from etc, hold from flags
    assert config.tracker == TrackerConfig(solver="pmf", hands=1)    # solver explicit, hands etc
    assert config.layout.name == "de-qwertz"
    assert config.daemon.log_level == "warning" and config.daemon.max_lag_frames == 7
    assert config.source.spec == "replay:x.npz" and config.source.fast is False  # None: flag not given
    # Without the flags the explicit file wins, without it the user file.
    assert load(layers, explicit=explicit).sink.max_hold_s == 7.0
    assert load(layers).sink.max_hold_s == 6.0


def test_user_file_defaults_to_home_config_without_xdg(tmp_path):
    env = {"HOME": str(tmp_path)}
    assert user_config_path(env) == tmp_path / ".config" / "vkeyboard" / "config.yaml"
    assert user_config_path({"HOME": str(tmp_path), "XDG_CONFIG_HOME": "relative/dir"}).is_relative_to(tmp_path)
    path = user_config_path(env)
    path.parent.mkdir(parents=True)
    write(path, "version: 1\nlayout: {name: fr-azerty}\n")
    config = load_config(None, None, env, system_path=tmp_path / "no-etc.yaml")
    assert config.layout.name == "fr-azerty" and config.sources == [str(path)]


def test_missing_explicit_config_is_an_error(layers):
    with pytest.raises(ConfigError, match=r"nope\.yaml: configuration file not found \(given with --config\)"):
        load(layers, explicit=layers[2].parent / "nope.yaml")


def test_empty_file_needs_no_version(layers):
    write(layers[0], "")
    write(layers[1], "# nothing configured yet\n")
    config = load(layers)
    assert config.sink.spec == "uinput" and len(config.sources) == 2


def test_int_is_accepted_where_a_float_is_wanted(layers):
    write(layers[0], "version: 1\nsink: {max_hold_s: 3}\n")
    value = load(layers).sink.max_hold_s
    assert value == 3.0 and type(value) is float


def test_relative_paths_are_relative_to_their_file(layers, tmp_path):
    write(layers[0], "version: 1\ncalibration: {path: calib.yaml}\ndaemon: {lock_file: ~/vk.lock}\n")
    config = load(layers)
    assert config.calibration.path == str(layers[0].parent / "calib.yaml")
    assert config.daemon.lock_file == os.path.expanduser("~/vk.lock") != "~/vk.lock"


# -- one-line errors ---------------------------------------------------------------------------

def test_non_empty_file_without_version_is_refused(layers):
    message = error_of(layers, "sink: {spec: stdout}\n")
    assert "version: required" in message and "version: 1" in message


def test_wrong_version_names_its_line_and_the_allowed_one(layers):
    message = error_of(layers, "# a comment\nversion: 2\n", which=1)
    assert "version (line 2)" in message and "2 is not supported (allowed: 1)" in message


def test_unknown_section_lists_the_sections(layers):
    message = error_of(layers, "version: 1\nsinks: {spec: stdout}\n")
    assert "sinks (line 2): unknown section" in message
    assert "allowed: version, source, sink, layout, calibration, tracker, daemon, press" in message


def test_unknown_key_names_the_dotted_key_line_and_allowed_keys(layers):
    message = error_of(layers, "version: 1\nsink:\n  spec: stdout\n  max_hold: 3\n", which=2)
    assert f"{layers[2]}: sink.max_hold (line 4): unknown key (allowed: spec, max_hold_s)" == message


def test_unknown_press_key(layers):
    message = error_of(layers, "version: 1\npress:\n  down_mmm: 3\n")
    assert "press.down_mmm (line 3): unknown key (allowed: " in message


def test_bad_type_names_the_type_and_the_value(layers):
    message = error_of(layers, "version: 1\ntracker:\n  hands: two\n")
    assert message == f"{layers[0]}: tracker.hands (line 3): expected an integer, got 'two'"
    assert "expected true or false, got 'yes please'" in error_of(layers, "version: 1\nsource: {fast: yes please}\n")
    assert "expected an integer, got True" in error_of(layers, "version: 1\ndaemon: {max_lag_frames: true}\n")
    assert "expected a finite number, got nan" in error_of(layers, "version: 1\nsink: {max_hold_s: .nan}\n")


def test_bad_literal_lists_the_allowed_values(layers):
    message = error_of(layers, "version: 1\ntracker: {solver: gauss-newton}\n")
    assert "tracker.solver (line 2): 'gauss-newton' is not allowed (allowed: 'lm', 'pmf')" in message
    message = error_of(layers, "version: 1\ndaemon: {log_level: DEBUG}\n")
    assert "allowed: 'debug', 'info', 'warning'" in message


def test_values_out_of_range_and_bad_sink_spec(layers):
    assert "sink.max_hold_s (line 2): must be > 0, got -1.0" in error_of(layers, "version: 1\nsink: {max_hold_s: -1}\n")
    assert "tracker.hands (line 2): must be between 1 and 2, got 3" in error_of(layers, "version: 1\ntracker: {hands: 3}\n")
    message = error_of(layers, "version: 1\nsink: {spec: speakers}\n")
    assert "sink.spec (line 2): unknown sink spec 'speakers' (allowed: uinput, stdout, record:FILE)" in message


def test_section_that_is_not_a_mapping(layers):
    message = error_of(layers, "version: 1\nlayout: us-qwerty\n")
    assert "layout (line 2): expected a mapping of keys (name)" in message


def test_broken_yaml_gives_file_and_line(layers):
    message = error_of(layers, "version: 1\nsink:\n  spec: stdout\n  max_hold_s: [1, 2\n", which=2)
    assert "broken YAML" in message and "(line 5, column 1)" in message
    message = error_of(layers, "version: 1\nsink: {spec: stdout\n")
    assert "broken YAML" in message and "line 3" in message
    message = error_of(layers, "version: 1\nsink:\n  spec: a\n    b: c\n")
    assert "broken YAML: mapping values are not allowed here" in message and "(line 4" in message


def test_duplicate_keys_and_non_mapping_top_level(layers):
    assert "sink.spec (line 4): duplicate key" in error_of(layers, "version: 1\nsink:\n  spec: stdout\n  spec: uinput\n")
    assert "(line 1): the top level must be a mapping" in error_of(layers, "- version: 1\n")


def test_bad_override_names_the_command_line(layers):
    with pytest.raises(ConfigError, match=r"^command line: sink\.max_hold_s: expected a number, got 'long'$"):
        load(layers, overrides={"sink.max_hold_s": "long"})
    with pytest.raises(ConfigError, match="command line: speed: expected section.key"):
        load(layers, overrides={"speed": 3})


def test_config_error_is_a_user_error_and_a_value_error():
    assert issubclass(ConfigError, UserError) and issubclass(ConfigError, ValueError)


# -- the generic mechanism ---------------------------------------------------------------------

def test_dataclass_from_mapping_converts_and_checks():
    value = dataclass_from_mapping(Typed, {"ratio": 2, "mode": "b", "path": None}, "f.yaml: typed")
    assert value == Typed(ratio=2.0, mode="b") and type(value.ratio) is float
    assert dataclass_from_mapping(Typed, {"ratio": 0.5, "path": "p"}, "w").path == "p"
    with pytest.raises(ConfigError, match=r"^f\.yaml: typed\.ratio: required \(a number\)$"):
        dataclass_from_mapping(Typed, {}, "f.yaml: typed")
    with pytest.raises(ConfigError, match=r"^f\.yaml: typed\.path: expected a string or null, got 3$"):
        dataclass_from_mapping(Typed, {"ratio": 1, "path": 3}, "f.yaml: typed")
    with pytest.raises(ConfigError, match=r"typed\.mode \(line 9\): 'c' is not allowed \(allowed: 'a', 'b'\)"):
        dataclass_from_mapping(Typed, {"ratio": 1, "mode": "c"}, "f.yaml: typed", lines={"mode": 9})
    with pytest.raises(ConfigError, match=r"typed\.count: expected an integer, got 1\.5"):
        dataclass_from_mapping(Typed, {"ratio": 1, "count": 1.5}, "f.yaml: typed")


def test_dataclass_from_mapping_passes_on_checks_across_fields():
    assert dataclass_from_mapping(StandInPress, {"down_mm": 5}, "c.yaml: press").down_mm == 5.0
    with pytest.raises(ConfigError, match=r"^c\.yaml: press: down_mm \(13\.0\) must be below up_mm \(12\.0\)$"):
        dataclass_from_mapping(StandInPress, {"down_mm": 13}, "c.yaml: press")
    with pytest.raises(ConfigError, match=r"press\.up: unknown key \(allowed: down_mm, up_mm, debounce_frames\)"):
        dataclass_from_mapping(StandInPress, {"up": 1}, "c.yaml: press")
    with pytest.raises(ValueError, match="cls must be a dataclass"):
        dataclass_from_mapping(dict, {}, "x")


def test_press_section_is_loaded_into_the_press_dataclass(layers, press_class):
    config = load(layers)
    assert isinstance(config.press, press_class) and config.press == press_class()
    if press_class is not StandInPress:
        pytest.skip("the press thresholds below are the stand-in's")
    write(layers[0], "version: 1\npress: {down_mm: 6}\n")
    write(layers[1], "version: 1\npress: {up_mm: 9}\n")
    assert load(layers).press == StandInPress(down_mm=6.0, up_mm=9.0)
    write(layers[1], "version: 1\npress: {up_mm: 5}\n")
    with pytest.raises(ConfigError) as info:
        load(layers)
    # Neither file alone is wrong; the message names both.
    assert str(info.value) == f"{layers[0]}, {layers[1]}: press: down_mm (6.0) must be below up_mm (5.0)"


# -- vkeyboard check ---------------------------------------------------------------------------

@pytest.fixture
def run_cli(layers, monkeypatch, capsys):
    """cli.main with the config layers isolated under tmp_path; returns (status, stdout, stderr)."""
    system, user, explicit, env = layers
    monkeypatch.setattr(config_module, "SYSTEM_CONFIG_PATH", system)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    # Only the subcommands whose modules exist yet (others are being written at the same time).
    present = [name for name in cli.COMMANDS if importlib.util.find_spec(f"vkeyboard.commands.{name}")]
    monkeypatch.setattr(cli, "COMMANDS", present)

    def run(*argv):
        status = cli.main(list(argv))
        out, err = capsys.readouterr()
        return status, out, err

    return run


def test_check_refuses_a_bad_config_with_exit_2(run_cli, layers):
    write(layers[2], "version: 1\ntracker: {solver: magic}\n")
    status, out, err = run_cli("check", "--config", str(layers[2]))
    assert status == 2 and out == ""
    assert err.count("\n") == 1 and "tracker.solver (line 2): 'magic' is not allowed" in err


def test_check_refuses_a_missing_config_with_exit_2(run_cli, layers):
    status, _, err = run_cli("check", "--config", str(layers[2].parent / "absent.yaml"))
    assert status == 2 and "absent.yaml: configuration file not found" in err


@pytest.mark.parametrize("calibration, problem", [
    ("cam2plane: 1\n", "version"),
    ("version: 1\ncam2plane: [[1, 0\n", "line 3"),
    ("- just a list\n", "mapping"),
])
def test_check_refuses_a_bad_calibration_with_exit_2(run_cli, layers, tmp_path, calibration, problem):
    write(tmp_path / "calib.yaml", calibration)
    write(layers[2], f"version: 1\ncalibration: {{path: {tmp_path / 'calib.yaml'}}}\n")
    status, out, err = run_cli("check", "--config", str(layers[2]))
    assert status == 2 and out == ""
    assert "calib.yaml" in err and problem in err and err.count("\n") == 1


@pytest.mark.parametrize("calibration, problem", [
    ("version: 1\ncam2plane: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]\n", "cam2plane: expected a 4x4 matrix"),
    ("version: 1\ncam2plane: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, .nan]]\n", "finite"),
    ("version: 1\ncam2plane: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n",
     "plane2layout: expected a 4x4 matrix"),
])
def test_minimal_calibration_check(tmp_path, calibration, problem):
    # The fallback `check` uses when vkeyboard.plane's loader is absent.
    path = write(tmp_path / "calib.yaml", calibration)
    with pytest.raises(UserError, match=problem) as info:
        _check_calibration_file(str(path))
    assert str(path) in str(info.value)


def _write_valid_calibration(path: Path) -> None:
    try:
        from vkeyboard import plane
    except ImportError:
        identity = "[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]"
        write(path, f"version: 1\ncam2plane: {identity}\nplane2layout: {identity}\n")
        return
    desk = plane.Plane(normal=[0.0, -0.6, -0.8], d=0.5)
    plane.save_calibration(path, plane.Calibration(
        plane=desk, cam2plane=plane.make_cam2plane(desk), plane2layout=plane.make_plane2layout((0.0, 0.0), 0.0),
        layout_name="us-qwerty"))


def test_check_ok_exits_0_and_says_what_it_checked(run_cli, layers, tmp_path):
    layout = pytest.importorskip("vkeyboard.layout", reason="vkeyboard.layout is not written yet")
    if "us-qwerty" not in layout.available_layouts():
        pytest.skip("the us-qwerty layout file is not written yet")
    _write_valid_calibration(layers[2].parent / "calib.yaml")
    write(layers[2], "version: 1\ncalibration: {path: calib.yaml}\nsink: {spec: stdout}\n")
    status, out, err = run_cli("check", "--config", str(layers[2]))
    assert status == 0, err
    assert out.startswith("ok: ") and str(layers[2]) in out and "us-qwerty" in out and "calib.yaml" in out
    assert out.count("\n") == 1


def test_check_refuses_an_unknown_layout_with_exit_2(run_cli, layers):
    pytest.importorskip("vkeyboard.layout", reason="vkeyboard.layout is not written yet")
    write(layers[2], "version: 1\nlayout: {name: no-such-layout-xyz}\n")
    status, out, err = run_cli("check", "--config", str(layers[2]))
    assert status == 2 and out == "" and "no-such-layout-xyz" in err
