# numpad: the 17-key numeric pad (4u x 5u): Num Lock / * -; 7 8 9 and + (2u tall);
# 4 5 6; 1 2 3 and Enter (2u tall); 0 (2u wide) and the decimal point.
# Characters are those with Num Lock on; with shift (or Num Lock off) the digit keys move the
# cursor instead, so their shifted characters are null. Fingers: the right hand, index on
# the 7/4/1 column, middle on 8/5/2, ring on 9/6/3 and ., little on - + Enter, thumb on 0.
# The evdev code of each key is its physical position as the kernel names it for a US
# keymap, not what the key types: vkeyboard emits codes and the desktop's keymap makes the
# characters. plain/shifted say what this layout types there (null: nothing), so that the
# virtual typist knows which key to strike and the evaluator can read the text back.
# Units: key units (1u = unit_mm); x runs on from the previous key's right edge unless given;
# y is the row's unless given; w and h default to 1. See vkeyboard/layout.py for the format.
version: 1
name: numpad
description: "The 17-key numeric pad, Num Lock on"
unit_mm: 19.05
rows:
  - y: 0
    keys:
      - {code: KEY_NUMLOCK, x: 0, plain: null, shifted: null}
      - {code: KEY_KPSLASH, plain: "/", shifted: "/"}
      - {code: KEY_KPASTERISK, plain: "*", shifted: "*"}
      - {code: KEY_KPMINUS, plain: "-", shifted: "-"}
  - y: 1
    keys:
      - {code: KEY_KP7, x: 0, plain: "7", shifted: null}
      - {code: KEY_KP8, plain: "8", shifted: null}
      - {code: KEY_KP9, plain: "9", shifted: null}
      - {code: KEY_KPPLUS, h: 2, plain: "+", shifted: "+"}
  - y: 2
    keys:
      - {code: KEY_KP4, x: 0, plain: "4", shifted: null}
      - {code: KEY_KP5, plain: "5", shifted: null}
      - {code: KEY_KP6, plain: "6", shifted: null}
  - y: 3
    keys:
      - {code: KEY_KP1, x: 0, plain: "1", shifted: null}
      - {code: KEY_KP2, plain: "2", shifted: null}
      - {code: KEY_KP3, plain: "3", shifted: null}
      - {code: KEY_KPENTER, h: 2, plain: "\n", shifted: "\n"}
  - y: 4
    keys:
      - {code: KEY_KP0, x: 0, w: 2, plain: "0", shifted: null}
      - {code: KEY_KPDOT, plain: ".", shifted: null}
