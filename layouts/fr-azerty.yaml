# fr-azerty: French AZERTY (the X11 "fr" basic layout) on the ISO main block (62 keys).
# E.g. the key typing "a" is KEY_Q, "q" is KEY_A, "z" is KEY_W, "w" is KEY_Z, "m" is KEY_SEMICOLON;
# the digits are the shifted characters of the number row.
# ISO shape: Tab 1.5u, then 12 keys; the tall Enter is approximated by its lower part,
# a 1.25u x 2u rectangle from x = 13.75 spanning rows 1 and 2 (the 0.25u ledge at the top left
# of a real ISO Enter, right of KEY_RIGHTBRACE, is left as a gap); KEY_BACKSLASH is the key
# left of Enter on the home row; KEY_102ND is the extra key between the 1.25u left Shift and
# the key typing "w" (< and >).
# Dead keys: KEY_LEFTBRACE (^ and ¨) is a dead key on a real French keymap (it combines with
# the next key); this file lists the accent it makes when followed by a space. AltGr characters
# (@ # { } [ ] \ | ` €) are a third level vkeyboard does not model.
# The evdev code of each key is its physical position as the kernel names it for a US
# keymap, not what the key types: vkeyboard emits codes and the desktop's keymap makes the
# characters. plain/shifted say what this layout types there (null: nothing), so that the
# virtual typist knows which key to strike and the evaluator can read the text back.
# Units: key units (1u = unit_mm); x runs on from the previous key's right edge unless given;
# y is the row's unless given; w and h default to 1. See vkeyboard/layout.py for the format.
version: 1
name: fr-azerty
description: "French AZERTY on the ISO main block"
unit_mm: 19.05
rows:
  - y: 0
    keys:
      - {code: KEY_GRAVE, x: 0, plain: "²", shifted: "~"}
      - {code: KEY_1, plain: "&", shifted: "1"}
      - {code: KEY_2, plain: "é", shifted: "2"}
      - {code: KEY_3, plain: "\"", shifted: "3"}
      - {code: KEY_4, plain: "'", shifted: "4"}
      - {code: KEY_5, plain: "(", shifted: "5"}
      - {code: KEY_6, plain: "-", shifted: "6"}
      - {code: KEY_7, plain: "è", shifted: "7"}
      - {code: KEY_8, plain: "_", shifted: "8"}
      - {code: KEY_9, plain: "ç", shifted: "9"}
      - {code: KEY_0, plain: "à", shifted: "0"}
      - {code: KEY_MINUS, plain: ")", shifted: "°"}
      - {code: KEY_EQUAL, plain: "=", shifted: "+"}
      - {code: KEY_BACKSPACE, w: 2, plain: "\b", shifted: "\b"}
  - y: 1
    keys:
      - {code: KEY_TAB, x: 0, w: 1.5, plain: "\t", shifted: "\t"}
      - {code: KEY_Q, plain: "a", shifted: "A"}
      - {code: KEY_W, plain: "z", shifted: "Z"}
      - {code: KEY_E, plain: "e", shifted: "E"}
      - {code: KEY_R, plain: "r", shifted: "R"}
      - {code: KEY_T, plain: "t", shifted: "T"}
      - {code: KEY_Y, plain: "y", shifted: "Y"}
      - {code: KEY_U, plain: "u", shifted: "U"}
      - {code: KEY_I, plain: "i", shifted: "I"}
      - {code: KEY_O, plain: "o", shifted: "O"}
      - {code: KEY_P, plain: "p", shifted: "P"}
      - {code: KEY_LEFTBRACE, plain: "^", shifted: "¨"}
      - {code: KEY_RIGHTBRACE, plain: "$", shifted: "£"}
      - {code: KEY_ENTER, x: 13.75, w: 1.25, h: 2, plain: "\n", shifted: "\n"}
  - y: 2
    keys:
      - {code: KEY_CAPSLOCK, x: 0, w: 1.75, plain: null, shifted: null}
      - {code: KEY_A, plain: "q", shifted: "Q"}
      - {code: KEY_S, plain: "s", shifted: "S"}
      - {code: KEY_D, plain: "d", shifted: "D"}
      - {code: KEY_F, plain: "f", shifted: "F"}
      - {code: KEY_G, plain: "g", shifted: "G"}
      - {code: KEY_H, plain: "h", shifted: "H"}
      - {code: KEY_J, plain: "j", shifted: "J"}
      - {code: KEY_K, plain: "k", shifted: "K"}
      - {code: KEY_L, plain: "l", shifted: "L"}
      - {code: KEY_SEMICOLON, plain: "m", shifted: "M"}
      - {code: KEY_APOSTROPHE, plain: "ù", shifted: "%"}
      - {code: KEY_BACKSLASH, plain: "*", shifted: "µ"}
  - y: 3
    keys:
      - {code: KEY_LEFTSHIFT, x: 0, w: 1.25, plain: null, shifted: null}
      - {code: KEY_102ND, plain: "<", shifted: ">"}
      - {code: KEY_Z, plain: "w", shifted: "W"}
      - {code: KEY_X, plain: "x", shifted: "X"}
      - {code: KEY_C, plain: "c", shifted: "C"}
      - {code: KEY_V, plain: "v", shifted: "V"}
      - {code: KEY_B, plain: "b", shifted: "B"}
      - {code: KEY_N, plain: "n", shifted: "N"}
      - {code: KEY_M, plain: ",", shifted: "?"}
      - {code: KEY_COMMA, plain: ";", shifted: "."}
      - {code: KEY_DOT, plain: ":", shifted: "/"}
      - {code: KEY_SLASH, plain: "!", shifted: "§"}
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
