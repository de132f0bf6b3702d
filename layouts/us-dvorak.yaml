# us-dvorak: US Dvorak on the ANSI main block, same geometry as us-qwerty.
# E.g. the key typing "a" is KEY_A but the key typing "o" is KEY_S, and "'" is typed on KEY_Q.
# The evdev code of each key is its physical position as the kernel names it for a US
# keymap, not what the key types: vkeyboard emits codes and the desktop's keymap makes the
# characters. plain/shifted say what this layout types there (null: nothing), so that the
# virtual typist knows which key to strike and the evaluator can read the text back.
# Units: key units (1u = unit_mm); x runs on from the previous key's right edge unless given;
# y is the row's unless given; w and h default to 1. See vkeyboard/layout.py for the format.
version: 1
name: us-dvorak
description: "US Dvorak on the ANSI main block (the same physical keys as us-qwerty)"
unit_mm: 19.05
rows:
  - y: 0
    keys:
      - {code: KEY_GRAVE, x: 0, plain: "`", shifted: "~"}
      - {code: KEY_1, plain: "1", shifted: "!"}
      - {code: KEY_2, plain: "2", shifted: "@"}
      - {code: KEY_3, plain: "3", shifted: "#"}
      - {code: KEY_4, plain: "4", shifted: "$"}
      - {code: KEY_5, plain: "5", shifted: "%"}
      - {code: KEY_6, plain: "6", shifted: "^"}
      - {code: KEY_7, plain: "7", shifted: "&"}
      - {code: KEY_8, plain: "8", shifted: "*"}
      - {code: KEY_9, plain: "9", shifted: "("}
      - {code: KEY_0, plain: "0", shifted: ")"}
      - {code: KEY_MINUS, plain: "[", shifted: "{"}
      - {code: KEY_EQUAL, plain: "]", shifted: "}"}
      - {code: KEY_BACKSPACE, w: 2, plain: "\b", shifted: "\b"}
  - y: 1
    keys:
      - {code: KEY_TAB, x: 0, w: 1.5, plain: "\t", shifted: "\t"}
      - {code: KEY_Q, plain: "'", shifted: "\""}
      - {code: KEY_W, plain: ",", shifted: "<"}
      - {code: KEY_E, plain: ".", shifted: ">"}
      - {code: KEY_R, plain: "p", shifted: "P"}
      - {code: KEY_T, plain: "y", shifted: "Y"}
      - {code: KEY_Y, plain: "f", shifted: "F"}
      - {code: KEY_U, plain: "g", shifted: "G"}
      - {code: KEY_I, plain: "c", shifted: "C"}
      - {code: KEY_O, plain: "r", shifted: "R"}
      - {code: KEY_P, plain: "l", shifted: "L"}
      - {code: KEY_LEFTBRACE, plain: "/", shifted: "?"}
      - {code: KEY_RIGHTBRACE, plain: "=", shifted: "+"}
      - {code: KEY_BACKSLASH, w: 1.5, plain: "\\", shifted: "|"}
  - y: 2
    keys:
      - {code: KEY_CAPSLOCK, x: 0, w: 1.75, plain: null, shifted: null}
      - {code: KEY_A, plain: "a", shifted: "A"}
      - {code: KEY_S, plain: "o", shifted: "O"}
      - {code: KEY_D, plain: "e", shifted: "E"}
      - {code: KEY_F, plain: "u", shifted: "U"}
      - {code: KEY_G, plain: "i", shifted: "I"}
      - {code: KEY_H, plain: "d", shifted: "D"}
      - {code: KEY_J, plain: "h", shifted: "H"}
      - {code: KEY_K, plain: "t", shifted: "T"}
      - {code: KEY_L, plain: "n", shifted: "N"}
      - {code: KEY_SEMICOLON, plain: "s", shifted: "S"}
      - {code: KEY_APOSTROPHE, plain: "-", shifted: "_"}
      - {code: KEY_ENTER, w: 2.25, plain: "\n", shifted: "\n"}
  - y: 3
    keys:
      - {code: KEY_LEFTSHIFT, x: 0, w: 2.25, plain: null, shifted: null}
      - {code: KEY_Z, plain: ";", shifted: ":"}
      - {code: KEY_X, plain: "q", shifted: "Q"}
      - {code: KEY_C, plain: "j", shifted: "J"}
      - {code: KEY_V, plain: "k", shifted: "K"}
      - {code: KEY_B, plain: "x", shifted: "X"}
      - {code: KEY_N, plain: "b", shifted: "B"}
      - {code: KEY_M, plain: "m", shifted: "M"}
      - {code: KEY_COMMA, plain: "w", shifted: "W"}
      - {code: KEY_DOT, plain: "v", shifted: "V"}
      - {code: KEY_SLASH, plain: "z", shifted: "Z"}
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
