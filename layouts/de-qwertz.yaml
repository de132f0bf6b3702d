# de-qwertz: German QWERTZ (the X11 "de" basic layout) on the ISO main block (62 keys).
# E.g. the key typing "z" is KEY_Y and the one typing "y" is KEY_Z.
# ISO shape: Tab 1.5u, then 12 keys; the tall Enter is approximated by its lower part,
# a 1.25u x 2u rectangle from x = 13.75 spanning rows 1 and 2 (the 0.25u ledge at the top left
# of a real ISO Enter, right of KEY_RIGHTBRACE, is left as a gap); KEY_BACKSLASH is the key
# left of Enter on the home row; KEY_102ND is the extra key between the 1.25u left Shift and
# the key typing "y" (< and >).
# Dead keys: KEY_GRAVE (^) and KEY_EQUAL (´ and `) are dead keys on a real German keymap (they
# combine with the next key); this file lists the accent they make when followed by a space.
# AltGr characters (@ € ~ [ ] { } \ |) are a third level vkeyboard does not model.
# The evdev code of each key is its physical position as the kernel names it for a US
# keymap, not what the key types: vkeyboard emits codes and the desktop's keymap makes the
# characters. plain/shifted say what this layout types there (null: nothing), so that the
# virtual typist knows which key to strike and the evaluator can read the text back.
# Units: key units (1u = unit_mm); x runs on from the previous key's right edge unless given;
# y is the row's unless given; w and h default to 1. See vkeyboard/layout.py for the format.
version: 1
name: de-qwertz
description: "German QWERTZ (T1) on the ISO main block"
unit_mm: 19.05
rows:
  - y: 0
    keys:
      - {code: KEY_GRAVE, x: 0, plain: "^", shifted: "°"}
      - {code: KEY_1, plain: "1", shifted: "!"}
      - {code: KEY_2, plain: "2", shifted: "\""}
      - {code: KEY_3, plain: "3", shifted: "§"}
      - {code: KEY_4, plain: "4", shifted: "$"}
      - {code: KEY_5, plain: "5", shifted: "%"}
      - {code: KEY_6, plain: "6", shifted: "&"}
      - {code: KEY_7, plain: "7", shifted: "/"}
      - {code: KEY_8, plain: "8", shifted: "("}
      - {code: KEY_9, plain: "9", shifted: ")"}
      - {code: KEY_0, plain: "0", shifted: "="}
      - {code: KEY_MINUS, plain: "ß", shifted: "?"}
      - {code: KEY_EQUAL, plain: "´", shifted: "`"}
      - {code: KEY_BACKSPACE, w: 2, plain: "\b", shifted: "\b"}
  - y: 1
    keys:
      - {code: KEY_TAB, x: 0, w: 1.5, plain: "\t", shifted: "\t"}
      - {code: KEY_Q, plain: "q", shifted: "Q"}
      - {code: KEY_W, plain: "w", shifted: "W"}
      - {code: KEY_E, plain: "e", shifted: "E"}
      - {code: KEY_R, plain: "r", shifted: "R"}
      - {code: KEY_T, plain: "t", shifted: "T"}
      - {code: KEY_Y, plain: "z", shifted: "Z"}
      - {code: KEY_U, plain: "u", shifted: "U"}
      - {code: KEY_I, plain: "i", shifted: "I"}
      - {code: KEY_O, plain: "o", shifted: "O"}
      - {code: KEY_P, plain: "p", shifted: "P"}
      - {code: KEY_LEFTBRACE, plain: "ü", shifted: "Ü"}
      - {code: KEY_RIGHTBRACE, plain: "+", shifted: "*"}
      - {code: KEY_ENTER, x: 13.75, w: 1.25, h: 2, plain: "\n", shifted: "\n"}
  - y: 2
    keys:
      - {code: KEY_CAPSLOCK, x: 0, w: 1.75, plain: null, shifted: null}
      - {code: KEY_A, plain: "a", shifted: "A"}
      - {code: KEY_S, plain: "s", shifted: "S"}
      - {code: KEY_D, plain: "d", shifted: "D"}
      - {code: KEY_F, plain: "f", shifted: "F"}
      - {code: KEY_G, plain: "g", shifted: "G"}
      - {code: KEY_H, plain: "h", shifted: "H"}
      - {code: KEY_J, plain: "j", shifted: "J"}
      - {code: KEY_K, plain: "k", shifted: "K"}
      - {code: KEY_L, plain: "l", shifted: "L"}
      - {code: KEY_SEMICOLON, plain: "ö", shifted: "Ö"}
      - {code: KEY_APOSTROPHE, plain: "ä", shifted: "Ä"}
      - {code: KEY_BACKSLASH, plain: "#", shifted: "'"}
  - y: 3
    keys:
      - {code: KEY_LEFTSHIFT, x: 0, w: 1.25, plain: null, shifted: null}
      - {code: KEY_102ND, plain: "<", shifted: ">"}
      - {code: KEY_Z, plain: "y", shifted: "Y"}
      - {code: KEY_X, plain: "x", shifted: "X"}
      - {code: KEY_C, plain: "c", shifted: "C"}
      - {code: KEY_V, plain: "v", shifted: "V"}
      - {code: KEY_B, plain: "b", shifted: "B"}
      - {code: KEY_N, plain: "n", shifted: "N"}
      - {code: KEY_M, plain: "m", shifted: "M"}
      - {code: KEY_COMMA, plain: ",", shifted: ";"}
      - {code: KEY_DOT, plain: ".", shifted: ":"}
      - {code: KEY_SLASH, plain: "-", shifted: "_"}
      - {code: KEY_RIGHTSHIFT, w: 2.75, plain: null, shifted: null}
  - y: 4
    keys:
      - {code: KEY_LEFTCTRL, x: 0, w: 1.25, plain: null, shifted: null}
      - {code: KEY_LEFTMETA, w: 1.25, plain: null, shifted: null}
      - {code: KEY_LEFTALT, w: 1.25, plain: null, shifted: null}
      - {code: KEY_SPACE, w: 6.25, plain: " ", shifted: " "}
      - {code: KEY_RIGHTALT, w: 1.25, plain: null, shifted: null}
      - {code: KEY_RIGHTMETA, w: 1.25, plain: null, shifted: null}
      - {code: KEY_COMPOSE, w: 1.25, plain: null, shifted: null}
      - {code: KEY_RIGHTCTRL, w: 1.25, plain: null, shifted: null}
