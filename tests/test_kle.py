"""KLE import on hand-made files shaped like real keyboard-layout-editor ones, and the command."""
from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from vkeyboard.commands import layout as layout_command
from vkeyboard.errors import UserError
from vkeyboard.kle import US_CHARS, KleError, import_kle, import_kle_file
from vkeyboard.layout import KEY_UNIT_M, Layout

U = KEY_UNIT_M
KLE = Path(__file__).parent / "data" / "kle"


def imported(name: str, **kwargs) -> Layout:
    result = import_kle_file(KLE / name, **kwargs)
    return Layout.from_dict(result.data, source=name)


def edges_u(key) -> tuple[float, ...]:
    return tuple(round(v / U, 6) for v in key.bounds)


def run_cli(*argv: str) -> int:
    """The `layout` command through its own argparse registration, as the CLI runs it."""
    parser = argparse.ArgumentParser(prog="vkeyboard")
    layout_command.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["layout", *argv])
    return args.func(args)


def test_ansi_60_imports_as_us_qwerty():
    ours, theirs = Layout.load("us-qwerty"), imported("ansi-60.json")
    assert theirs.name == "ansi-60"
    assert theirs.keys == ours.keys          # codes, rectangles, characters and rows, all of them


def test_raw_data_form_with_bare_keys_reads_the_same():
    assert imported("ansi-60-raw.json").keys == imported("ansi-60.json").keys


def test_us_characters_agree_with_the_shipped_us_layout():
    for key in Layout.load("us-qwerty").keys:
        assert US_CHARS.get(key.code, (None, None)) == (key.plain, key.shifted), key.code


def test_full_size_file_with_metadata_and_carried_over_properties():
    result = import_kle_file(KLE / "ansi-104.json")
    layout = Layout.from_dict(result.data, source="ansi-104.json")
    assert result.warnings == []
    assert layout.name == "ansi-104" and "ANSI 104 by vkeyboard tests" in layout.description
    assert len(layout.keys) == 104
    assert [round(v / U, 6) for v in layout.size_m] == [22.5, 6.5]
    # x offsets accumulate (Esc, gap of 1u, F1..F4, gap of 0.5u, F5...).
    assert edges_u(layout.key("KEY_F1"))[0] == 2 and edges_u(layout.key("KEY_F5"))[0] == 6.5
    assert edges_u(layout.key("KEY_SYSRQ"))[0] == 15.25                    # "PrtSc"
    # y: 0.5 carries into every later row; w/h reset after each key.
    assert edges_u(layout.key("KEY_GRAVE")) == (0, 1.5, 1, 2.5)
    assert edges_u(layout.key("KEY_BACKSPACE")) == (13, 1.5, 15, 2.5)
    assert edges_u(layout.key("KEY_INSERT")) == (15.25, 1.5, 16.25, 2.5)
    assert edges_u(layout.key("KEY_SPACE")) == (3.75, 5.5, 10, 6.5)      # a: 7 and an empty legend
    assert edges_u(layout.key("KEY_RIGHTALT"))[0] == 10
    # A legend alone takes the main-block code unless that is taken: then the keypad's.
    assert edges_u(layout.key("KEY_SLASH"))[0] == 11.25
    assert edges_u(layout.key("KEY_KPSLASH")) == (19.5, 1.5, 20.5, 2.5)
    assert edges_u(layout.key("KEY_KPPLUS")) == (21.5, 2.5, 22.5, 4.5)
    assert edges_u(layout.key("KEY_KPENTER")) == (21.5, 4.5, 22.5, 6.5)
    assert edges_u(layout.key("KEY_ENTER")) == (12.75, 3.5, 15, 4.5)
    assert edges_u(layout.key("KEY_KP5"))[0] == 19.5 and layout.key("KEY_KP5").plain == "5"
    assert edges_u(layout.key("KEY_KP0")) == (18.5, 5.5, 20.5, 6.5)
    # HTML entities in legends ("&lt;\n,") and the first/second Shift, Ctrl, Win, Alt.
    assert layout.key("KEY_COMMA").shifted == "<"
    assert edges_u(layout.key("KEY_LEFTSHIFT"))[0] == 0 and edges_u(layout.key("KEY_RIGHTSHIFT"))[0] == 12.25
    assert edges_u(layout.key("KEY_RIGHTMETA"))[0] == 11.25 and layout.key("KEY_COMPOSE")
    assert edges_u(layout.key("KEY_UP")) == (16.25, 4.5, 17.25, 5.5)
    # Keys off the touch-typing table get the finger of the nearest column.
    assert layout.finger_for("KEY_F1") == ("left", "ring")
    assert layout.text_for_events([("KEY_KP4", True), ("KEY_KPPLUS", True), ("KEY_2", True)]) == "4+2"


def test_iso_enter_keeps_its_main_rectangle_with_a_warning():
    result = import_kle_file(KLE / "iso-enter.json")
    layout = Layout.from_dict(result.data, source="iso-enter.json")
    assert edges_u(layout.key("KEY_ENTER")) == (13.75, 1, 15, 3)
    assert edges_u(layout.key("KEY_102ND")) == (1.25, 3, 2.25, 4)
    assert layout.key("KEY_102ND").plain == "<"
    assert layout.key("KEY_RIGHTALT")                                        # "AltGr"
    assert len(result.warnings) == 1
    assert "row 2, key 14 (legend 'Enter')" in result.warnings[0] and "approximated" in result.warnings[0]


def test_unknown_legend_is_named_or_skipped():
    with pytest.raises(KleError) as info:
        import_kle_file(KLE / "unknown-legend.json")
    message = str(info.value)
    assert "\n" not in message
    assert "unknown-legend.json: row 5, key 7 (legend 'RGB\\nMode'): no evdev key code" in message
    assert "--skip-unknown" in message
    result = import_kle_file(KLE / "unknown-legend.json", skip_unknown=True)
    layout = Layout.from_dict(result.data, source="x")
    assert len(layout.keys) == 60
    assert len(result.warnings) == 1 and "'RGB\\nMode'" in result.warnings[0] and "dropped" in result.warnings[0]
    # Icon legends: the backspace glyph and the Windows logo; Fn has an evdev code.
    assert edges_u(layout.key("KEY_BACKSPACE")) == (13, 0, 15, 1)
    assert edges_u(layout.key("KEY_LEFTMETA"))[0] == 1.25
    assert layout.key("KEY_FN")
    assert layout.name == "compact-60-with-layer-keys"


def test_rotated_keys_are_refused_clearly():
    with pytest.raises(KleError, match=r"rotated-thumbs\.json: row 4, key 1 \(legend 'Space'\): rotated keys "
                                       r"\(r = 15 degrees\) are not supported"):
        import_kle_file(KLE / "rotated-thumbs.json")


def test_rotation_origin_without_angle_moves_the_cluster():
    layout = Layout.from_dict(import_kle('[[{"rx":1,"ry":2},"A","B"],["C"],[{"r":0,"rx":5,"ry":0},"D"]]',
                                         "inline.json").data, "x")
    # A at (1, 2), C one row down at the cluster's left edge, D at the new origin (5, 0).
    assert edges_u(layout.key("KEY_A"))[:2] == (0, 2) and edges_u(layout.key("KEY_B"))[:2] == (1, 2)
    assert edges_u(layout.key("KEY_C"))[:2] == (0, 3) and edges_u(layout.key("KEY_D"))[:2] == (4, 0)


@pytest.mark.parametrize("text, message", [
    ('[["A",{"w":2}"B"]]', r"t\.json: line 1: not valid KLE JSON"),
    ('[["A"],\n["B",{"w":2}\n"C"]]', r"t\.json: line 3: not valid KLE JSON"),
    ('{"name":"x"}', r"t\.json: expected KLE's array of rows"),
    ('[["A"],{"name":"late"}]', r"t\.json: element 2 .*only the first element may be the keyboard's metadata"),
    ('[["A",{"w":"2"},"B"]]', r"t\.json: row 1, before key 2: property 'w' must be a number, got '2'"),
    ('[["A",{"a":9},"B"]]', r"row 1, before key 2: property 'a' \(legend alignment\) must be 0\.\.7"),
    ('[["?\\n/","A","?\\n/"]]', r"row 1, key 3 \(legend '\?\\n/'\): its code KEY_SLASH is already taken by "
                                r"row 1, key 1"),
    ('[["Shift","Shift","Shift"]]', r"row 1, key 3 \(legend 'Shift'\): all its codes \(KEY_LEFTSHIFT, "
                                    r"KEY_RIGHTSHIFT\) are already taken"),
    ('[["A",{"x":-0.5},"B"]]', r"row 1, key 2 \(legend 'B'\) overlaps row 1, key 1 \(legend 'A'\) by 0\.50u"),
])
def test_malformed_files_name_the_place(text, message):
    with pytest.raises(KleError, match=message):
        import_kle(text, "t.json")


def test_decals_are_not_keys_and_legend_alignment_is_read():
    data = import_kle('[[{"d":true},"Logo","Q",{"a":0},"&\\n7"],[{"a":5},"*\\n8",{"a":7},"W\\nHidden"]]',
                      "t.json").data
    layout = Layout.from_dict(data, "t")
    # The decal takes its place in the row but is no key; with a = 7 KLE shows only the
    # first line of a legend, so "W\nHidden" is the W key.
    assert layout.codes == ("KEY_Q", "KEY_7", "KEY_8", "KEY_W")
    assert edges_u(layout.key("KEY_Q"))[:2] == (1, 0) and edges_u(layout.key("KEY_W"))[:2] == (1, 1)


def test_import_command_writes_a_loadable_layout(tmp_path, capsys):
    out = tmp_path / "mine.yaml"
    assert run_cli("import", str(KLE / "ansi-60.json"), "--out", str(out), "--name", "mine") == 0
    assert "wrote" in capsys.readouterr().out
    layout = Layout.load(out)
    assert layout.name == "mine" and layout.keys == Layout.load("us-qwerty").keys
    assert out.read_text().startswith("# Imported from ansi-60.json")
    # Existing output only with --force.
    with pytest.raises(UserError, match=r"mine\.yaml: exists; pass --force"):
        run_cli("import", str(KLE / "ansi-60.json"), "--out", str(out))
    assert run_cli("import", str(KLE / "ansi-104.json"), "--out", str(out), "--force") == 0
    assert len(Layout.load(out).keys) == 104


def test_import_command_never_overwrites_its_input_or_writes_invalid_output(tmp_path, capsys):
    source = tmp_path / "board.json"
    source.write_bytes((KLE / "unknown-legend.json").read_bytes())
    before = source.read_bytes()
    with pytest.raises(UserError, match=r"--out is the input file"):
        run_cli("import", str(source), "--out", str(source), "--force")
    out = tmp_path / "board.yaml"
    with pytest.raises(KleError, match=r"row 5, key 7"):
        run_cli("import", str(source), "--out", str(out))
    assert not out.exists() and source.read_bytes() == before
    assert run_cli("import", str(source), "--out", str(out), "--skip-unknown") == 0
    assert "warning:" in capsys.readouterr().err and len(Layout.load(out).keys) == 60
    assert sorted(p.name for p in tmp_path.iterdir()) == ["board.json", "board.yaml"]   # no temp files left


def test_list_and_check_commands(capsys):
    assert run_cli("list") == 0
    assert "us-qwerty\t" in capsys.readouterr().out
    assert run_cli("check", "de-qwertz") == 0
    assert "de-qwertz: 62 keys, 15.00u x 5.00u (285.8 x 95.2 mm)" in capsys.readouterr().out
