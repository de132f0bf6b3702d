"""Press detection: golden event sequences for the per-finger state machine, and its edges.

The golden files in tests/golden/press/ hold the input frames (t, heights in mm, the key under each
fingertip, hand confidence) and the expected events. The expected events are written by hand in the
scenarios below (what a typist meant), not recorded from the detector. The files are the reference:
the tests compare the detector with them, and check that the scenarios still produce them.

    python tests/test_press.py                 # report files that are missing or differ
    python tests/test_press.py --write-missing # write absent files only
    python tests/test_press.py --overwrite NAME [NAME ...]  # replace these files, on purpose

Frames run at 30 fps (t = k / 30 s). Hands: 0 = left, 1 = right; fingers thumb..little.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from vkeyboard.events import KeyEvent
from vkeyboard.press import Phase, PressConfig, PressDetector

GOLDEN = Path(__file__).resolve().parent / "golden" / "press"
FPS = 30.0
HOVER_MM = 15.0
# The goldens are written for hands hovering 10-20 mm, with thresholds to match; they carry this
# configuration in their file so that tuning the defaults to the virtual typist leaves them be.
# They are written for key-downs in the touch-down frame (aim_s = 0, the default); test_golden_with_aim
# runs them with a frame's aim as well, and the aim_* goldens test the aim itself.
WIDE = {"down_height_m": 0.004, "up_height_m": 0.008, "rest_near_height_m": 0.012, "aim_s": 0.0}
# The aim of one frame at 30 fps (PressConfig.aim_s), for the tests of the aim.
AIM = {"aim_s": 0.03}
HOME_KEYS = [["KEY_SPACE", "KEY_F", "KEY_D", "KEY_S", "KEY_A"],
             ["KEY_SPACE", "KEY_J", "KEY_K", "KEY_L", "KEY_SEMICOLON"]]
LEFT, RIGHT = 0, 1
THUMB, INDEX, MIDDLE, RING, LITTLE = range(5)


@dataclass(frozen=True)
class _Key:
    code: str


class KeysOnly:
    """The part of a layout the detector reads: `keys`, each with an evdev `code`."""

    CODES = ("KEY_A", "KEY_S", "KEY_D", "KEY_F", "KEY_J", "KEY_K", "KEY_L", "KEY_SEMICOLON",
             "KEY_SPACE", "KEY_LEFTSHIFT", "KEY_RIGHTSHIFT", "KEY_X", "KEY_CAPSLOCK")

    def __init__(self):
        self.keys = tuple(_Key(c) for c in self.CODES)


LAYOUT = KeysOnly()


def frame_time(k: int) -> float:
    return k / FPS


# -- scenarios ------------------------------------------------------------------------------------

class Scene:
    """Frames of two hands hovering over the home row; scenarios then move single fingers."""

    def __init__(self, n_frames: int, seed: int = 0):
        self.n = n_frames
        self.rng = np.random.default_rng(seed)
        self.heights_mm = np.full((n_frames, 2, 5), HOVER_MM)
        self.keys = np.array([HOME_KEYS] * n_frames, dtype=object)
        self.confidence = np.ones((n_frames, 2))
        self.observed = np.ones((n_frames, 2, 5))

    def move(self, hand: int, finger: int, start: int, heights_mm) -> "Scene":
        """Set the finger's heights from frame `start` on (a list; NaN = not tracked)."""
        values = np.asarray(heights_mm, dtype=float)
        self.heights_mm[start:start + len(values), hand, finger] = values
        return self

    def noisy(self, centre_mm: float, spread_mm: float, n: int) -> list[float]:
        return list(centre_mm + self.rng.uniform(-spread_mm, spread_mm, n))

    def document(self, name: str, description: str, expected, config=None) -> dict:
        """expected: [(frame, code, "down" | "up"), ...]"""
        frames = []
        for k in range(self.n):
            frames.append({
                "t": frame_time(k),
                "heights_mm": [[None if math.isnan(h) else round(float(h), 2) for h in hand]
                               for hand in self.heights_mm[k]],
                "keys": [list(hand) for hand in self.keys[k]],
                "confidence": [float(c) for c in self.confidence[k]],
            })
            if not np.all(self.observed[k] == 1):
                frames[-1]["observed"] = [[float(o) for o in hand] for hand in self.observed[k]]
        events = [{"frame": k, "t": frame_time(k), "code": code, "down": kind == "down"}
                  for k, code, kind in expected]
        return {"name": name, "description": description, "fps": FPS, "config": dict(WIDE if config is None else config),
                "frames": frames, "expected": events}


def single_touch():
    s = Scene(12).move(RIGHT, INDEX, 4, [0.3, 0.2, 12.0])
    return s.document("single_touch", "Right index strikes J; already on the desk in the first frame seen "
                      "below the threshold (15 mm -> 0.3 mm in one frame), 2 frames of contact.",
                      [(4, "KEY_J", "down"), (6, "KEY_J", "up")])


def hold():
    s = Scene(42, seed=1)
    s.move(LEFT, INDEX, 3, [9.0, 1.0] + s.noisy(1.0, 0.4, 30) + [10.0])
    return s.document("hold", "Left index holds F for about 1 s (auto-repeat is the system's job): "
                      "one key-down, one key-up.", [(4, "KEY_F", "down"), (35, "KEY_F", "up")])


def double_tap():
    s = Scene(14).move(RIGHT, INDEX, 3, [6.0, 0.5, 0.4, 10.0, 0.6, 0.5, 0.7, 11.0])
    return s.document("double_tap", "Fast double tap of J: 2 frames of contact, one frame lifted to 10 mm, "
                      "3 frames of contact (100 ms between the presses).",
                      [(4, "KEY_J", "down"), (6, "KEY_J", "up"), (7, "KEY_J", "down"), (10, "KEY_J", "up")])


def bounce():
    s = Scene(12).move(RIGHT, INDEX, 3, [8.0, 0.5, 9.0, 0.6, 12.0])
    return s.document("bounce", "A strike that bounces: down, up to 9 mm, down again 67 ms after the press "
                      "(less than debounce_s) -> one press.", [(4, "KEY_J", "down"), (5, "KEY_J", "up")])


def resting_hand_together():
    s = Scene(46, seed=2)
    for hand in (LEFT, RIGHT):
        for finger in range(5) if hand == LEFT else (INDEX, MIDDLE, RING, LITTLE):
            s.move(hand, finger, 4, [8.0, 1.5] + s.noisy(1.0, 0.3, 25) + [6.0, 12.0])
    s.move(LEFT, INDEX, 38, [0.5, 0.4, 12.0])
    return s.document("resting_hand_together", "Both hands put down together, fast (the left hand's five "
                      "and the right hand's four fingertips, its thumb hovering, reach the desk in the "
                      "same frame), rest for 0.8 s, lift -> no presses; then a strike of F shows the "
                      "fingers are armed again.",
                      [(38, "KEY_F", "down"), (40, "KEY_F", "up")])


def resting_hand_slow():
    s = Scene(50, seed=3)
    for hand in (LEFT, RIGHT):
        for finger in range(5):
            start = 2 + finger + 2 * hand
            descent = list(np.arange(HOVER_MM, 1.0, -1.5))        # 45 mm/s, staggered landings
            settle = s.noisy(1.0, 0.3, 40 - start - len(descent))
            s.move(hand, finger, start, descent + settle + [9.0])
    return s.document("resting_hand_slow", "Both hands settle slowly onto the desk, one finger after the "
                      "other (the first to land is alone on the desk), rest, lift -> no presses.", [])


def rest_after_press():
    s = Scene(30).move(LEFT, INDEX, 4, [0.5] * 17 + [12.0])
    for finger in (THUMB, MIDDLE, RING, LITTLE):
        s.move(LEFT, finger, 5, [8.0] + [1.0] * 15 + [12.0])
    return s.document("rest_after_press", "Left index strikes F, then the rest of the hand comes down "
                      "onto the desk 67 ms later: F (not a modifier) is released when the hand comes to "
                      "rest instead of auto-repeating under it; the resting fingers press nothing.",
                      [(4, "KEY_F", "down"), (6, "KEY_F", "up")])


def hand_down_staggered():
    s = Scene(40, seed=8)
    # The left hand is lowered at 0.15 m/s; its fingertips are 0-10 mm apart in height, so the
    # index lands a frame before the others.
    base = np.array([25.0, 20.0, 15.0, 10.0, 5.0, 0.0, -5.0, -10.0])
    offsets = {INDEX: 0.0, MIDDLE: 4.5, RING: 6.0, LITTLE: 8.0, THUMB: 10.0}
    for finger, offset in offsets.items():
        landing = list(np.maximum(0.5, base + offset))
        s.move(LEFT, finger, 2, landing + s.noisy(0.8, 0.3, 20) + [9.0])
    return s.document("hand_down_staggered", "The left hand is lowered onto the desk at 0.15 m/s; the index "
                      "reaches it one frame before the others (which are 4-10 mm above it then). The "
                      "touch-down waits, the hand comes to rest, and nothing is pressed.", [])


def typing_neighbours_near():
    s = Scene(30)
    # Strike 1: the other fingers dip to 10-11 mm with the strike, then go back up.
    s.move(RIGHT, INDEX, 3, [8.0, 0.5, 0.4, 0.5, 12.0])
    for finger in (THUMB, MIDDLE, RING, LITTLE):
        s.move(RIGHT, finger, 3, [11.0, 10.0, 15.0])
    # Strike 2: they stay near the desk (9-11 mm) throughout.
    s.move(RIGHT, INDEX, 15, [8.0, 0.5, 0.4, 0.5, 0.5, 0.5, 12.0])
    for finger in (THUMB, MIDDLE, RING, LITTLE):
        s.move(RIGHT, finger, 14, [11.0, 10.0, 9.0, 9.0, 9.0, 9.0, 10.0, 11.0, 15.0])
    return s.document("typing_neighbours_near", "J struck while the hand's other fingers hover within 12 mm "
                      "of the desk: the key-down waits until they move away (one frame later), or "
                      "rest_window_s (three frames) when they stay; the hand never rests, so J is pressed.",
                      [(5, "KEY_J", "down"), (7, "KEY_J", "up"), (19, "KEY_J", "down"), (21, "KEY_J", "up")])


def settle_vs_gentle_strike():
    s = Scene(40)
    # Right index settles onto the desk at 0.05 m/s (5 mm in the last 0.1 s before touch-down).
    s.move(RIGHT, INDEX, 2, list(np.round(np.arange(15.0, 0.9, -5.0 / 3.0), 2)) + [1.0] * 8 + [12.0])
    # Left index: a gentle strike, 13 mm in 0.1 s (0.13 m/s) from 14 mm.
    s.move(LEFT, INDEX, 25, [14.0, 9.5, 5.0, 1.0, 1.0, 9.0])
    return s.document("settle_vs_gentle_strike", "A fingertip settling onto the desk at 0.05 m/s presses "
                      "nothing; a gentle strike at 0.13 m/s presses.",
                      [(28, "KEY_F", "down"), (30, "KEY_F", "up")])


def typist_like():
    s = Scene(34, seed=9)
    # Hands as the virtual typist holds them: pads hovering 10-16 mm above the keys.
    s.heights_mm[:] = s.rng.uniform(10.0, 16.0, (2, 5))
    # The right index, as the fitter reports it (a pad on the desk reads 2-6 mm): a lift to
    # 21 mm, strike, hold, a double letter's 12 mm lift, strike again, hold, back to hover.
    s.move(RIGHT, INDEX, 0, [13.0, 13.0, 16.0, 21.0, 12.0, 5.0, 4.0, 4.5, 7.5, 12.0, 10.0, 5.5, 3.8, 4.2, 6.0,
                             12.0, 16.0, 14.0, 13.0])
    return s.document("typist_like", "The default thresholds on hands hovering as the virtual typist's "
                      "(10-16 mm), with the tracker's few millimetres of height error: a strike, and a "
                      "double letter whose lift between the presses is 12 mm, give two presses (each "
                      "at its touch-down); the hovering fingers give none.",
                      [(5, "KEY_J", "down"), (9, "KEY_J", "up"), (11, "KEY_J", "down"), (15, "KEY_J", "up")],
                      config={})


def hover():
    s = Scene(90, seed=4)
    t = np.arange(90) / FPS
    for hand in (LEFT, RIGHT):
        for finger in range(5):
            base = s.rng.uniform(12.0, 18.0) + 1.5 * np.sin(2 * math.pi * 0.7 * t + s.rng.uniform(0, 6.3))
            s.move(hand, finger, 0, base + s.rng.uniform(-1.5, 1.5, 90))
    return s.document("hover", "Ten fingers hovering 10-20 mm above the keys for 3 s with +-1.5 mm of "
                      "noise -> nothing.", [])


def shift_held():
    s = Scene(20, seed=5)
    s.keys[:, LEFT, LITTLE] = "KEY_LEFTSHIFT"
    s.move(LEFT, LITTLE, 3, [7.0, 0.8] + s.noisy(0.8, 0.3, 10) + [10.0])
    s.move(RIGHT, INDEX, 7, [9.0, 0.5, 0.6, 12.0])
    s.keys[:, RIGHT, INDEX] = "KEY_X"        # a key of the right hand (KEY_X as in the issue)
    return s.document("shift_held", "Left little finger holds shift while the right hand strikes a key: "
                      "shift down, key down, key up, shift up.",
                      [(4, "KEY_LEFTSHIFT", "down"), (8, "KEY_X", "down"), (10, "KEY_X", "up"),
                       (15, "KEY_LEFTSHIFT", "up")])


def caps_lock_struck_by_mistake():
    s = Scene(16)
    # The left little finger strikes A, tracked a few millimetres to its left: on caps lock.
    s.keys[:, LEFT, LITTLE] = "KEY_CAPSLOCK"
    s.move(LEFT, LITTLE, 3, [12.0, 0.6, 0.5, 0.6, 12.0])
    s.move(RIGHT, INDEX, 9, [9.0, 0.5, 0.6, 12.0])
    return s.document("caps_lock_struck_by_mistake", "A strike of three frames (100 ms) on caps lock types "
                      "nothing (a lock key goes down only once held lock_hold_s); the next key is typed "
                      "as usual.", [(10, "KEY_J", "down"), (12, "KEY_J", "up")])


def caps_lock_held():
    s = Scene(24)
    s.keys[:, LEFT, LITTLE] = "KEY_CAPSLOCK"
    s.move(LEFT, LITTLE, 3, [12.0, 0.6] + s.noisy(0.6, 0.2, 12) + [12.0])
    return s.document("caps_lock_held", "Caps lock held for 0.43 s: its key-down goes out once it has been "
                      "held 0.25 s (8 frames after touch-down), its key-up when the finger lifts.",
                      [(12, "KEY_CAPSLOCK", "down"), (17, "KEY_CAPSLOCK", "up")])


def shift_same_frame():
    s = Scene(14)
    s.keys[:, RIGHT, LITTLE] = "KEY_RIGHTSHIFT"
    s.move(RIGHT, LITTLE, 3, [8.0, 0.5, 0.5, 12.0])
    s.move(LEFT, INDEX, 3, [8.0, 0.5, 0.5, 12.0])
    return s.document("shift_same_frame", "Right shift and left F go down in the same frame and up in the "
                      "same frame: the modifier goes down first and comes up last.",
                      [(4, "KEY_RIGHTSHIFT", "down"), (4, "KEY_F", "down"), (6, "KEY_F", "up"),
                       (6, "KEY_RIGHTSHIFT", "up")])


def low_confidence():
    s = Scene(30)
    s.confidence[:10, RIGHT] = 0.2
    s.move(RIGHT, INDEX, 4, [0.4, 0.3, 12.0])
    s.move(RIGHT, INDEX, 13, [0.5, 0.4, 12.0])
    s.move(RIGHT, INDEX, 22, [0.5, 0.4, 12.0])
    return s.document("low_confidence", "A strike while the right hand is tracked with confidence 0.2 -> "
                      "nothing; one 0.1 s after confidence is back (within regain_s: the fit is still "
                      "catching up with the hand) -> nothing; the same strike 0.4 s after -> a press.",
                      [(22, "KEY_J", "down"), (24, "KEY_J", "up")])


def confidence_drop():
    s = Scene(28, seed=6)
    s.confidence[8:10, RIGHT] = 0.1
    s.move(RIGHT, INDEX, 3, [8.0, 0.5] + s.noisy(0.5, 0.2, 8) + [12.0])
    s.move(RIGHT, INDEX, 21, [0.5, 0.4, 12.0])
    return s.document("confidence_drop", "J held; the hand's confidence drops to 0.1 -> key-up at once; "
                      "confidence comes back while the finger is still down -> no new press; it must "
                      "lift first, then strikes again once confidence has been back for regain_s.",
                      [(4, "KEY_J", "down"), (8, "KEY_J", "up"), (21, "KEY_J", "down"), (23, "KEY_J", "up")])


def hysteresis():
    s = Scene(75, seed=7)
    around_down = list(s.rng.uniform(2.5, 6.5, 30))      # below up_height_m, across down_height_m
    around_up = list(s.rng.uniform(6.5, 9.5, 19))        # across up_height_m
    ramp = list(np.linspace(8.0, 4.5, 6))                # settling slowly towards the down threshold
    hover_at_down = s.noisy(4.0, 1.0, 14)
    s.move(RIGHT, INDEX, 3, [8.0, 0.5] + around_down + [15.0] + around_up + ramp + hover_at_down)
    return s.document("hysteresis", "J struck, then the fingertip wanders 2.5-6.5 mm (around the down "
                      "threshold) -> stays down; up at 15 mm; then 6.5-9.5 mm (around the up threshold) "
                      "and a slow settle to 4 +- 1 mm -> no chatter, no further press.",
                      [(4, "KEY_J", "down"), (35, "KEY_J", "up")])


def glitch():
    s = Scene(24)
    s.move(RIGHT, INDEX, 0, [45.0] * 5 + [0.5] + [45.0] * 4 + [35.0, 25.0, 15.0])
    s.move(RIGHT, INDEX, 15, [0.5, 0.5, 40.0, 0.5, 0.6, 12.0])
    return s.document("glitch", "One-frame height jumps (a finger at 45 mm seen at the desk for a frame; a "
                      "held finger seen at 40 mm for a frame) are tracking glitches: no press, no release.",
                      [(15, "KEY_J", "down"), (20, "KEY_J", "up")])


def tracking_lost():
    nan = float("nan")
    s = Scene(22)
    s.move(RIGHT, INDEX, 4, [0.5] * 4 + [nan] + [0.5] * 3 + [nan, nan, 0.5, 12.0])
    s.move(RIGHT, INDEX, 18, [0.5, 12.0])
    return s.document("tracking_lost", "J held; one untracked frame is bridged; two untracked frames "
                      "release J; the finger reappears on the desk -> no new press until it lifts.",
                      [(4, "KEY_J", "down"), (13, "KEY_J", "up"), (18, "KEY_J", "down"), (19, "KEY_J", "up")])


def no_key():
    s = Scene(12)
    s.keys[:, RIGHT, INDEX] = None
    s.move(RIGHT, INDEX, 4, [0.4, 0.3, 12.0])
    s.move(LEFT, INDEX, 4, [0.4, 0.3, 12.0])
    return s.document("no_key", "The right index strikes beside the keys -> nothing; the left index "
                      "strikes F in the same frames -> F.", [(4, "KEY_F", "down"), (6, "KEY_F", "up")])


def two_thumbs_space():
    s = Scene(14)
    s.move(LEFT, THUMB, 3, [8.0, 0.5, 0.5, 0.5, 0.5, 12.0])
    s.move(RIGHT, THUMB, 5, [8.0, 0.5, 0.5, 0.5, 0.5, 12.0])
    return s.document("two_thumbs_space", "Both thumbs on the space bar, overlapping: one key-down when "
                      "the first lands, one key-up when the last lifts.",
                      [(4, "KEY_SPACE", "down"), (10, "KEY_SPACE", "up")])


def unseen_thumb():
    s = Scene(20)
    s.observed[:, RIGHT, THUMB] = 0.0              # hidden behind the hand all along
    s.move(RIGHT, THUMB, 3, [0.5, 14.0])           # its guessed height dips for one frame
    s.move(RIGHT, THUMB, 10, [7.0, 0.5, 0.4, 0.5, 12.0])
    s.move(LEFT, INDEX, 6, [0.5, 14.0])            # a seen fingertip's one frame is a press
    return s.document("unseen_thumb", "The right thumb is hidden from the camera: a one-frame dip of its "
                      "guessed height is nothing; a strike that stays down is a press, one frame after "
                      "touch-down. The seen left index presses in its first frame down.",
                      [(6, "KEY_F", "down"), (7, "KEY_F", "up"), (12, "KEY_SPACE", "down"), (14, "KEY_SPACE", "up")])


def struck_order_kept():
    s = Scene(14)
    # J touches down while the right hand's other fingers are near the desk: it waits (PENDING)
    # until they leave, two frames later. F is struck in between.
    s.move(RIGHT, INDEX, 3, [8.0, 0.5, 0.4, 0.5, 0.5, 12.0])
    for finger in (THUMB, MIDDLE, RING, LITTLE):
        s.move(RIGHT, finger, 3, [11.0, 10.0, 10.0, 15.0])
    s.move(LEFT, INDEX, 4, [8.0, 0.5, 0.5, 12.0])
    return s.document("struck_order_kept", "J is struck (frame 4) and waits while the right hand's other "
                      "fingers are near the desk; F is struck a frame later. When J is decided both go "
                      "out, J first: keys leave in the order they were struck.",
                      [(6, "KEY_J", "down"), (6, "KEY_F", "down"), (7, "KEY_F", "up"), (8, "KEY_J", "up")])


def neighbour_dragged_down():
    s = Scene(30)
    # 1. J struck; the right middle is dragged to 3 mm in the same frame, more slowly.
    s.move(RIGHT, INDEX, 3, [15.0, 0.5, 0.4, 0.5, 12.0])
    s.move(RIGHT, MIDDLE, 3, [15.0, 3.0, 3.0, 3.5, 15.0])
    # 2. J struck again; the right ring follows it to the desk one frame later.
    s.move(RIGHT, INDEX, 11, [15.0, 0.5, 0.4, 0.5, 12.0])
    s.move(RIGHT, RING, 12, [15.0, 2.0, 2.0, 15.0])
    # 3. J, and F with the other hand in the same frame; K four frames (133 ms) after J.
    s.move(RIGHT, INDEX, 19, [15.0, 0.5, 0.5, 0.5, 12.0])
    s.move(LEFT, INDEX, 19, [15.0, 0.5, 0.5, 0.5, 12.0])
    s.move(RIGHT, MIDDLE, 23, [15.0, 0.5, 0.5, 12.0])
    return s.document("neighbour_dragged_down", "A neighbour of a striking finger reaches the desk in the "
                      "same frame (more slowly) or one frame later: only the strike presses. The other "
                      "hand in the same frame, and the same hand 133 ms later, press.",
                      [(4, "KEY_J", "down"), (7, "KEY_J", "up"), (12, "KEY_J", "down"), (15, "KEY_J", "up"),
                       (20, "KEY_F", "down"), (20, "KEY_J", "down"), (23, "KEY_F", "up"), (23, "KEY_J", "up"),
                       (24, "KEY_K", "down"), (26, "KEY_K", "up")])


def aim_slides_onto_its_key():
    s = Scene(10)
    # Right index strikes K from over J: in its touch-down frame the fingertip is still over J.
    s.move(RIGHT, INDEX, 3, [15.0, 0.5, 0.4, 0.5, 12.0])
    for k in range(5, 8):
        s.keys[k][RIGHT][INDEX] = "KEY_K"
    return s.document("aim_slides_onto_its_key", "A strike lands on the edge of J and settles on K in the "
                      "next frame: with an aim of a frame (aim_s) the key-down waits that frame and K "
                      "is typed.",
                      [(5, "KEY_K", "down"), (7, "KEY_K", "up")], config=AIM)


def aim_quick_tap():
    s = Scene(10).move(RIGHT, INDEX, 3, [15.0, 0.5, 12.0])
    return s.document("aim_quick_tap", "A tap of one frame, lifted before the aim's frame is over: J is "
                      "pressed when it lifts and released once the minimum dwell has passed.",
                      [(5, "KEY_J", "down"), (6, "KEY_J", "up")], config=AIM)


def biased_finger_learns_its_floor():
    s = Scene(60)
    # The fitter reads the right index 9 mm above the desk when it is on it (a longer finger
    # than the model's): above down_height_m. Five strikes, each from a lift to 24 mm.
    for k in range(5):
        s.move(RIGHT, INDEX, 3 + 10 * k, [15.0, 24.0, 16.0, 9.0, 9.5, 9.0, 15.0])
    return s.document("biased_finger_learns_its_floor", "A finger that reads 9 mm on the desk: its first "
                      "two strikes teach the detector its floor and type nothing, the third types in its "
                      "last frame on the desk (when its floor is learnt), the fourth and fifth at "
                      "touch-down.",
                      [(28, "KEY_J", "down"), (29, "KEY_J", "up"), (36, "KEY_J", "down"), (39, "KEY_J", "up"),
                       (46, "KEY_J", "down"), (49, "KEY_J", "up")], config={})


def hand_floor_borrowed():
    s = Scene(60)
    # The fitter reads every finger of the right hand 9 mm above the desk when on it (a hand
    # larger than the model). The middle finger strikes twice and the ring once: three samples
    # of the hand's floor. The index's first strike then types; the thumb keeps its own floor.
    strike = [15.0, 24.0, 16.0, 9.0, 9.5, 9.0, 15.0]
    s.move(RIGHT, MIDDLE, 3, strike).move(RIGHT, MIDDLE, 13, strike).move(RIGHT, RING, 23, strike)
    s.move(RIGHT, INDEX, 33, strike).move(RIGHT, THUMB, 43, strike)
    return s.document("hand_floor_borrowed", "A hand that reads 9 mm on the desk: after three strikes "
                      "of its fingers (the third types in its last frame on the desk) the index's first "
                      "strike types at touch-down; the thumb, whose floor is its own, types nothing yet.",
                      [(28, "KEY_L", "down"), (29, "KEY_L", "up"), (36, "KEY_J", "down"), (39, "KEY_J", "up")],
                      config={})


def lowered_hand_teaches_no_floor():
    s = Scene(60)
    # The right hand is lowered three times, briskly, from 24 mm to hover at 9 mm: every finger
    # falls together and stops. Then the index strikes and stops at 9 mm: still above the desk.
    lowered = [15.0, 24.0, 16.0, 9.0, 9.5, 9.0, 15.0]
    for k in range(3):
        for finger in (INDEX, MIDDLE, RING, LITTLE):
            s.move(RIGHT, finger, 3 + 10 * k, lowered)
    s.move(RIGHT, INDEX, 43, [15.0, 24.0, 16.0, 9.0, 9.5, 9.0, 15.0])
    return s.document("lowered_hand_teaches_no_floor", "A hand lowered to hover three times: its fingers "
                      "fall together, which is no strike, and teaches no contact floor; the index's "
                      "strike to 9 mm afterwards types nothing.", [], config={})


def strike_stops_just_above():
    s = Scene(18)
    # The fitter holds the striking fingertip 1.3 mm above the down threshold (a strike's
    # shape: two frames of fast fall, then a frame that stays put); the middle finger's stop
    # lies above stop_band_m.
    s.move(RIGHT, INDEX, 3, [24.0, 16.0, 7.8, 7.9, 7.8, 15.0])
    s.move(RIGHT, MIDDLE, 10, [24.0, 16.0, 9.5, 9.6, 9.5, 15.0])
    return s.document("strike_stops_just_above", "A strike tracked stopping at 7.8 mm, above "
                      "down_height_m (6.5 mm) by less than stop_band_m (2 mm): J goes down in the frame "
                      "that shows the stop, up at the lift; the middle finger's strike-shaped stop at "
                      "9.5 mm types nothing.", [(6, "KEY_J", "down"), (8, "KEY_J", "up")], config={})


def neighbour_stops_after_a_strike():
    s = Scene(14)
    # The ring strikes L; the little finger, dragged down with it, stops at 7.8 mm two frames
    # later with a strike's shape: within stop_band_m, but the hand pressed a key 67 ms before.
    s.move(RIGHT, RING, 3, [24.0, 10.0, 0.5, 0.5, 15.0])
    s.move(RIGHT, LITTLE, 4, [24.0, 16.0, 7.8, 7.9, 7.8, 15.0])
    return s.document("neighbour_stops_after_a_strike", "The ring strikes L; the little finger, dragged "
                      "down, stops 1.3 mm above down_height_m two frames later: no ';' (the hand pressed "
                      "within stop_quiet_s).", [(5, "KEY_L", "down"), (7, "KEY_L", "up")], config={})


def borrowed_floor_is_no_motion():
    s = Scene(34)
    # The middle finger reads 9 mm on the desk (two strikes, no key); the ring's strike (L) stops
    # at 9 mm too: the hand's third floor sample, and the fingers without floors of their own
    # borrow the hand's, 4 mm up, in frame 28. The little finger hovers still at 10 mm (9.8 from
    # frame 28): read against its new floor it is at 5.8 mm, which is no fall onto the desk.
    strike = [15.0, 24.0, 16.0, 9.0, 9.5, 9.0, 15.0]
    s.move(RIGHT, MIDDLE, 3, strike).move(RIGHT, MIDDLE, 13, strike)
    s.move(RIGHT, RING, 23, [15.0, 24.0, 5.0, 9.0, 9.2, 15.0])
    s.move(RIGHT, LITTLE, 0, [10.0] * 28 + [9.8] * 6)
    return s.document("borrowed_floor_is_no_motion", "A finger hovering still while its borrowed contact "
                      "floor rises 4 mm (another finger's strike completed the hand's samples) does not "
                      "press: only the ring's L.", [(25, "KEY_L", "down"), (26, "KEY_L", "up")], config={})


def splayed_fit_types_nothing():
    s = Scene(16)
    # A broken fit: the right little finger 60 mm up while the index strikes (a spread of
    # 59.5 mm, over max_spread_m); then the little finger back at hover, and the index again.
    s.move(RIGHT, LITTLE, 0, [60.0] * 7)
    s.move(RIGHT, INDEX, 3, [24.0, 0.5, 0.5, 15.0])
    s.move(RIGHT, INDEX, 10, [24.0, 0.5, 0.5, 15.0])
    return s.document("splayed_fit_types_nothing", "The index strikes while the little finger is tracked "
                      "60 mm up: no key (a fit that splayed); with the little finger back at hover, the "
                      "same strike types J.", [(11, "KEY_J", "down"), (13, "KEY_J", "up")], config={})


def sunk_fit_types_nothing():
    s = Scene(16)
    # A broken fit: the right ring fingertip tracked 16 mm under the desk (over max_sink_m; the
    # spread, 40 mm, is within max_spread_m) while the index strikes; then the ring back at
    # hover, and the index again.
    s.move(RIGHT, RING, 0, [-16.0] * 7)
    s.move(RIGHT, INDEX, 3, [24.0, 0.5, 0.5, 15.0])
    s.move(RIGHT, INDEX, 10, [24.0, 0.5, 0.5, 15.0])
    return s.document("sunk_fit_types_nothing", "The index strikes while the ring fingertip is tracked "
                      "16 mm under the desk: no key (a broken fit); with the ring back at hover, the "
                      "same strike types J.", [(11, "KEY_J", "down"), (13, "KEY_J", "up")], config={})


SCENARIOS = [single_touch, hold, double_tap, bounce, resting_hand_together, resting_hand_slow,
             rest_after_press, hand_down_staggered, typing_neighbours_near, settle_vs_gentle_strike, typist_like,
             hover, shift_held, caps_lock_struck_by_mistake, caps_lock_held, shift_same_frame, low_confidence, confidence_drop,
             hysteresis, glitch, tracking_lost, no_key, two_thumbs_space, unseen_thumb,
             struck_order_kept, neighbour_dragged_down, aim_slides_onto_its_key, aim_quick_tap,
             biased_finger_learns_its_floor, hand_floor_borrowed, lowered_hand_teaches_no_floor,
             strike_stops_just_above, neighbour_stops_after_a_strike, borrowed_floor_is_no_motion,
             splayed_fit_types_nothing, sunk_fit_types_nothing]


# -- golden files ----------------------------------------------------------------------------------

def golden_text(doc: dict) -> str:
    """A golden document as JSON text with one frame or event per line."""
    head = {k: v for k, v in doc.items() if k not in ("frames", "expected")}
    lines = ["{"] + [f" {json.dumps(k)}: {json.dumps(v)}," for k, v in head.items()]
    for key in ("frames", "expected"):
        items = [f"  {json.dumps(item)}" for item in doc[key]]
        lines.append(f' "{key}": [' + ("" if items else "]" + ("," if key == "frames" else "")))
        if items:
            lines.append(",\n".join(items))
            lines.append(" ]" + ("," if key == "frames" else ""))
    lines.append("}")
    return "\n".join(lines) + "\n"


def load_golden(name: str) -> dict:
    path = GOLDEN / f"{name}.json"
    if not path.exists():
        pytest.fail(f"{path} is missing: run `python tests/test_press.py --write-missing`")
    return json.loads(path.read_text())


def run_golden(doc: dict, cfg: PressConfig | None = None) -> list[KeyEvent]:
    """Feed a golden document's frames to a detector; returns all events."""
    codes = {c: i for i, c in enumerate(LAYOUT.CODES)}
    detector = PressDetector(LAYOUT, cfg or PressConfig(**doc["config"]))
    events = []
    for frame in doc["frames"]:
        heights = np.array([[math.nan if h is None else h / 1000.0 for h in hand]
                            for hand in frame["heights_mm"]])
        keys = np.array([[-1 if c is None else codes[c] for c in hand] for hand in frame["keys"]])
        observed = np.array(frame["observed"]) if "observed" in frame else None
        events += detector.update(frame["t"], heights, keys, np.array(frame["confidence"]), observed=observed)
    return events


def _as_tuples(events):
    return [(round(e.timestamp * FPS), e.code, e.down) for e in events]


@pytest.mark.parametrize("scenario", SCENARIOS, ids=[s.__name__ for s in SCENARIOS])
def test_golden_sequence(scenario):
    doc = load_golden(scenario.__name__)
    events = run_golden(doc)
    expected = [(e["frame"], e["code"], e["down"]) for e in doc["expected"]]
    assert _as_tuples(events) == expected, doc["description"]
    for event, want in zip(events, doc["expected"]):
        assert event.timestamp == pytest.approx(want["t"], abs=1e-9)


@pytest.mark.parametrize("scenario", SCENARIOS, ids=[s.__name__ for s in SCENARIOS])
def test_golden_with_aim(scenario):
    """With an aim of one frame the same keys go down and up in the same order, each key-down at
    most one frame after the golden's (the wait for the fingertip to settle on its key)."""
    doc = load_golden(scenario.__name__)
    events = _as_tuples(run_golden(doc, PressConfig(**dict(doc["config"], **AIM))))
    expected = [(e["frame"], e["code"], e["down"]) for e in doc["expected"]]
    assert [e[1:] for e in events] == [e[1:] for e in expected], doc["description"]
    for (frame, code, down), (want, _, _) in zip(events, expected):
        assert want <= frame <= want + 1, (code, down)


@pytest.mark.parametrize("scenario", SCENARIOS, ids=[s.__name__ for s in SCENARIOS])
def test_golden_file_matches_its_scenario(scenario):
    """The files are not edited by hand nor left behind when a scenario changes."""
    path = GOLDEN / f"{scenario.__name__}.json"
    assert path.exists(), f"{path} is missing: run `python tests/test_press.py --write-missing`"
    assert path.read_text() == golden_text(scenario()), (
        f"{path} differs from its scenario: check the change, then "
        f"`python tests/test_press.py --overwrite {scenario.__name__}`")


def test_hold_timing_figures_are_covered():
    """The goldens include the short contacts of real typing at 30 fps (holds of 65-100 ms)."""
    doc = load_golden("double_tap")
    downs = [e["t"] for e in doc["expected"] if e["down"]]
    ups = [e["t"] for e in doc["expected"] if not e["down"]]
    holds_ms = [1000 * (u - d) for d, u in zip(downs, ups)]
    assert holds_ms == pytest.approx([66.7, 100.0], abs=0.1)


# -- behaviour beyond the goldens ----------------------------------------------------------------

def _frame(heights_mm=None, keys=None):
    heights = np.full((2, 5), HOVER_MM / 1000.0) if heights_mm is None else np.asarray(heights_mm) / 1000.0
    codes = {c: i for i, c in enumerate(LAYOUT.CODES)}
    key_index = np.array([[codes[c] for c in hand] for hand in HOME_KEYS]) if keys is None else keys
    return heights, key_index


def _with(finger_mm: float, hand=RIGHT, finger=INDEX):
    heights, keys = _frame()
    heights[hand, finger] = finger_mm / 1000.0
    return heights, keys


def test_release_all_lets_go_and_a_finger_still_down_does_not_press_again():
    detector = PressDetector(LAYOUT, PressConfig(**AIM))
    ones = np.ones(2)
    assert detector.update(frame_time(0), *_with(15.0), ones) == []
    assert detector.update(frame_time(1), *_with(0.5), ones) == []        # struck: aims a frame
    assert detector.update(frame_time(2), *_with(0.5), ones) == [KeyEvent("KEY_J", True, frame_time(2))]
    assert detector.held_codes == ("KEY_J",)
    assert detector.release_all(frame_time(3)) == [KeyEvent("KEY_J", False, frame_time(3))]
    assert detector.release_all(frame_time(3)) == []                      # twice is harmless
    assert detector.update(frame_time(4), *_with(0.4), ones) == []        # still on the desk
    assert detector.update(frame_time(5), *_with(12.0), ones) == []
    assert detector.update(frame_time(6), *_with(0.4), ones) == []
    # Stopped while a seen strike aims: it was struck, so it is typed, and released.
    assert detector.release_all(frame_time(7)) == [KeyEvent("KEY_J", True, frame_time(7)),
                                                   KeyEvent("KEY_J", False, frame_time(7))]
    assert detector.held_codes == ()


def test_a_lock_key_stopped_or_dropped_before_it_went_down_sends_nothing():
    """Caps lock on the desk for less than lock_hold_s has sent nothing, so stopping the service
    then, or losing the hand's confidence, sends nothing either (no key-up for a key never down);
    held longer, it went down and comes up."""
    codes = {c: i for i, c in enumerate(LAYOUT.CODES)}
    heights, keys = _frame()
    keys[LEFT, LITTLE] = codes["KEY_CAPSLOCK"]
    ones = np.ones(2)
    for stop in ("release_all", "confidence"):
        detector = PressDetector(LAYOUT)
        detector.update(frame_time(0), heights, keys, ones)
        heights[LEFT, LITTLE] = 0.0005
        for k in range(1, 5):
            assert detector.update(frame_time(k), heights, keys, ones) == []
        if stop == "release_all":
            assert detector.release_all(frame_time(5)) == []
        else:
            assert detector.update(frame_time(5), heights, keys, np.array([0.1, 1.0])) == []
        assert detector.held_codes == ()
        heights[LEFT, LITTLE] = HOVER_MM / 1000.0
    detector = PressDetector(LAYOUT)
    detector.update(frame_time(0), heights, keys, ones)
    heights[LEFT, LITTLE] = 0.0005
    events = []
    for k in range(1, 12):
        events += detector.update(frame_time(k), heights, keys, ones)
    assert _as_tuples(events) == [(9, "KEY_CAPSLOCK", True)]              # held 8 frames: 0.267 s
    assert _as_tuples(detector.release_all(frame_time(12))) == [(12, "KEY_CAPSLOCK", False)]


def test_release_all_while_a_touch_down_waits_delivers_what_waited_then_releases_everything():
    """(With an aim of a frame: a seen strike waits as well.)"""
    detector = PressDetector(LAYOUT, PressConfig(**AIM))
    ones = np.ones(2)
    hidden = np.ones((2, 5))
    hidden[RIGHT, THUMB] = 0.0
    heights, keys = _frame()
    detector.update(frame_time(0), heights, keys, ones, observed=hidden)
    heights[RIGHT, THUMB] = 0.0005                    # the hidden thumb touches down: it waits
    assert detector.update(frame_time(1), heights, keys, ones, observed=hidden) == []
    assert detector.phase(RIGHT, THUMB) is Phase.CONFIRM
    heights[RIGHT, THUMB] = 0.015                     # ...and leaves; meanwhile F is struck
    heights[LEFT, INDEX] = 0.0005
    assert detector.update(frame_time(2), heights, keys, ones, observed=hidden) == []   # F aims
    assert detector.update(frame_time(3), heights, keys, ones, observed=hidden) == [
        KeyEvent("KEY_F", True, frame_time(3))]
    heights[RIGHT, THUMB] = 0.0005                    # the thumb again, while F is held
    assert detector.update(frame_time(4), heights, keys, ones, observed=hidden) == []
    # The service stops now: F's key-down is out already, F goes up, nothing stays held.
    assert detector.release_all(frame_time(4)) == [KeyEvent("KEY_F", False, frame_time(4))]
    assert detector.held_codes == ()
    # The thumb's touch-down is decided in the next frame; F, struck then, goes out after it.
    detector = PressDetector(LAYOUT, PressConfig(**AIM))
    heights, keys = _frame()
    detector.update(frame_time(0), heights, keys, ones, observed=hidden)
    heights[RIGHT, THUMB] = 0.0005
    detector.update(frame_time(1), heights, keys, ones, observed=hidden)
    heights[LEFT, INDEX] = 0.0005
    assert detector.update(frame_time(2), heights, keys, ones, observed=hidden) == []   # F aims
    assert detector.update(frame_time(3), heights, keys, ones, observed=hidden) == [
        KeyEvent("KEY_SPACE", True, frame_time(3)), KeyEvent("KEY_F", True, frame_time(3))]
    # Stopped while F aims and the thumb is undecided: F was struck and seen, so it is typed,
    # then everything is released; the undecided thumb types nothing.
    detector = PressDetector(LAYOUT, PressConfig(**AIM))
    heights, keys = _frame()
    detector.update(frame_time(0), heights, keys, ones, observed=hidden)
    heights[RIGHT, THUMB] = heights[LEFT, INDEX] = 0.0005
    assert detector.update(frame_time(1), heights, keys, ones, observed=hidden) == []
    assert detector.release_all(frame_time(1)) == [KeyEvent("KEY_F", True, frame_time(1)),
                                                   KeyEvent("KEY_F", False, frame_time(1))]
    assert detector.held_codes == ()


def test_a_wait_keeps_the_frame_order_of_what_waited_behind_it():
    """Shift lifted and J struck in one frame: shift goes up first, J comes down unshifted,
    whether or not a hidden thumb's touch-down was being decided meanwhile."""
    def run(thumb_dips: bool):
        detector = PressDetector(LAYOUT)
        ones = np.ones(2)
        hidden = np.ones((2, 5))
        hidden[RIGHT, THUMB] = 0.0
        codes = {c: i for i, c in enumerate(LAYOUT.CODES)}
        heights, keys = _frame()
        keys[LEFT, LITTLE] = codes["KEY_LEFTSHIFT"]
        events = detector.update(frame_time(0), heights, keys, ones, observed=hidden)
        heights[LEFT, LITTLE] = 0.0005                       # shift down
        events += detector.update(frame_time(1), heights, keys, ones, observed=hidden)
        events += detector.update(frame_time(2), heights, keys, ones, observed=hidden)
        heights[LEFT, LITTLE] = 0.015                        # shift up and J down, one frame...
        heights[RIGHT, INDEX] = 0.0005
        heights[RIGHT, THUMB] = 0.0005 if thumb_dips else 0.015   # ...while the thumb may touch
        events += detector.update(frame_time(3), heights, keys, ones, observed=hidden)
        heights[RIGHT, INDEX] = 0.015
        events += detector.update(frame_time(4), heights, keys, ones, observed=hidden)
        events += detector.update(frame_time(5), heights, keys, ones, observed=hidden)
        return [(e.code, e.down) for e in events if e.code != "KEY_SPACE"]

    assert run(thumb_dips=True) == run(thumb_dips=False) == [
        ("KEY_LEFTSHIFT", True), ("KEY_LEFTSHIFT", False), ("KEY_J", True), ("KEY_J", False)]


def test_of_one_hands_strikes_in_a_frame_the_fastest_presses_seen_or_not():
    """Overhead, a striking finger is often hidden under the hand while the neighbour it drags
    down is seen: the faster fall is the strike, K (after its confirming frame), not J."""
    detector = PressDetector(LAYOUT)
    ones = np.ones(2)
    hidden = np.ones((2, 5))
    hidden[RIGHT, MIDDLE] = 0.0
    heights, keys = _frame()
    heights[RIGHT, INDEX] = 0.012
    events = detector.update(frame_time(0), heights, keys, ones, observed=hidden)
    heights[RIGHT, MIDDLE], heights[RIGHT, INDEX] = 0.0005, 0.005     # 0.44 and 0.21 m/s
    for k in (1, 2):
        events += detector.update(frame_time(k), heights, keys, ones, observed=hidden)
    assert _as_tuples(events) == [(2, "KEY_K", True)]


def test_a_forgotten_floor_must_be_learnt_again():
    """After forget_floor (the pipeline calls it when a hand's track restarts) a finger that
    reads 9 mm on the desk types nothing until it has struck a few times again."""
    def strikes(detector, first_frame, n):
        codes = []
        for k in range(n):
            for j, h in enumerate([15.0, 24.0, 16.0, 9.0, 9.5, 9.0, 15.0, 15.0, 15.0, 15.0]):
                codes += [e.code for e in detector.update(frame_time(first_frame + 10 * k + j), *_with(h),
                                                          np.ones(2)) if e.down]
        return codes
    detector = PressDetector(LAYOUT)
    assert strikes(detector, 0, 4) == ["KEY_J", "KEY_J"]           # learnt on the first strikes
    detector.forget_floor(RIGHT)
    assert strikes(detector, 40, 2) == []
    with pytest.raises(ValueError, match="hand"):
        detector.forget_floor(2)
    with pytest.raises(ValueError, match="floor_samples"):
        PressConfig(floor_samples=8, floor_window=7)


def test_reset_forgets_held_keys_without_events():
    detector = PressDetector(LAYOUT)
    detector.update(0.0, *_with(15.0), np.ones(2))
    detector.update(0.04, *_with(0.5), np.ones(2))
    detector.reset()
    assert detector.held_codes == () and detector.phase(RIGHT, INDEX) is Phase.IDLE
    assert detector.update(0.01, *_with(15.0), np.ones(2)) == []          # the clock may restart


def test_given_velocities_decide_the_strike_speed():
    ones = np.ones(2)
    slow = np.zeros((2, 5))
    slow[RIGHT, INDEX] = -0.02                                            # settling, 2 cm/s
    detector = PressDetector(LAYOUT)
    detector.update(0.0, *_with(15.0), ones, slow)
    assert detector.update(1 / 30, *_with(0.5), ones, slow) == []        # the heights alone look fast
    # 8.5 mm -> 3.5 mm in 0.1 s is 0.05 m/s by the heights: no press from them alone ...
    descent = [8.5, 7.0, 5.0, 3.5]
    fast = np.full((2, 5), np.nan)
    fast[RIGHT, INDEX] = -0.3
    by_heights, by_velocity = PressDetector(LAYOUT, PressConfig(**WIDE)), PressDetector(LAYOUT, PressConfig(**WIDE))
    for k, h in enumerate(descent):
        from_heights = by_heights.update(k / 30, *_with(h), ones)
        from_velocity = by_velocity.update(k / 30, *_with(h), ones, fast)
    assert from_heights == []
    # ... but the tracker says it moved at 0.3 m/s.
    assert from_velocity == [KeyEvent("KEY_J", True, 3 / 30)]


def test_a_finger_first_seen_on_the_desk_does_not_press():
    detector = PressDetector(LAYOUT)
    assert detector.update(0.0, *_with(0.5), np.ones(2)) == []
    assert detector.phase(RIGHT, INDEX) is Phase.BLOCKED


def test_a_short_contact_is_held_for_the_minimum_dwell():
    cfg = PressConfig(min_dwell_s=0.05, debounce_s=0.08, aim_s=0.0)
    detector = PressDetector(LAYOUT, cfg)
    ones = np.ones(2)
    detector.update(0.00, *_with(15.0), ones)
    assert detector.update(0.02, *_with(0.5), ones) == [KeyEvent("KEY_J", True, 0.02)]
    assert detector.update(0.04, *_with(12.0), ones) == []                # lifted after 20 ms
    assert detector.update(0.06, *_with(15.0), ones) == []
    assert detector.update(0.08, *_with(15.0), ones) == [KeyEvent("KEY_J", False, 0.08)]


def test_a_quick_tap_while_the_hand_hovers_low_is_typed():
    """A touch-down that waits (the other fingers hover at 10 mm) and lifts before the wait is
    over is still a press: down when it lifts, up once the minimum dwell has passed."""
    detector = PressDetector(LAYOUT, PressConfig(**WIDE))
    ones = np.ones(2)
    low = np.full((2, 5), HOVER_MM)
    low[RIGHT] = 10.0
    events = []
    for k, index_mm in enumerate([15.0, 0.5, 12.0, 15.0]):
        heights = low.copy()
        heights[RIGHT, INDEX] = index_mm
        events += detector.update(frame_time(k), *_frame(heights), ones)
        if k == 1:
            assert detector.phase(RIGHT, INDEX) is Phase.PENDING
    assert _as_tuples(events) == [(2, "KEY_J", True), (3, "KEY_J", False)]


def _right_index_hidden_and_restarted():
    """(observed (2, 5) with the right index hidden, refit (2, 5) with it restarted, no refit)."""
    hidden = np.ones((2, 5))
    hidden[RIGHT, INDEX] = 0.0
    refit = np.zeros((2, 5), bool)
    refit[RIGHT, INDEX] = True
    return hidden, refit, np.zeros((2, 5), bool)


def test_a_hidden_fingertip_restarted_onto_the_desk_does_not_press():
    """The tracker restarts a finger's fit now and then (a finger curled out of its data). Seen
    from above, a hidden fingertip can drop from 30 mm to the desk in that frame without having
    moved: no key. The same drop of a fingertip the camera sees is measured, and types."""
    ones = np.ones(2)
    hidden, refit, none = _right_index_hidden_and_restarted()
    frames = [(30.0, none), (0.5, refit), (0.5, none), (0.5, none), (0.5, none)]
    detectors = {}
    for name, observed, expected in (("hidden", hidden, []), ("seen", np.ones((2, 5)), [(1, "KEY_J", True)])):
        detector = detectors[name] = PressDetector(LAYOUT)
        events = []
        for k, (index_mm, restarted) in enumerate(frames):
            events += detector.update(frame_time(k), *_with(index_mm), ones, observed=observed, refit=restarted)
        assert _as_tuples(events) == expected
    # Lifted and struck again, the hidden one types (after its confirming frame).
    events = []
    for k, index_mm in enumerate([20.0, 0.5, 0.5], start=len(frames)):
        events += detectors["hidden"].update(frame_time(k), *_with(index_mm), ones, observed=hidden)
    assert _as_tuples(events) == [(7, "KEY_J", True)]


def test_a_seen_fingertip_restarted_onto_the_desk_after_sitting_still_does_not_press():
    """A fit stuck 11 mm above a finger resting on the desk, then restarted onto it, is a
    correction, not a strike, though the camera sees the fingertip. The same restart of a
    finger that was moving before it (a strike the fit lagged behind) types."""
    ones = np.ones(2)
    _, refit, none = _right_index_hidden_and_restarted()
    for before_mm, expected in (([11.0, 11.3, 10.9, 11.1], []), ([14.0, 11.0, 13.0, 11.0], [(4, "KEY_J", True)])):
        detector = PressDetector(LAYOUT)
        events = []
        frames = [(h, none) for h in before_mm] + [(0.5, refit), (0.5, none), (0.5, none)]
        for k, (index_mm, restarted) in enumerate(frames):
            events += detector.update(frame_time(k), *_with(index_mm), ones, refit=restarted)
        assert _as_tuples(events) == expected, before_mm
    with pytest.raises(ValueError, match="refit_still_m"):
        PressConfig(refit_still_m=-0.001)


def test_a_hidden_fingertip_restarted_while_lifted_and_then_tracked_down_presses():
    """A restart that finds a hidden finger lifted (the fit had lagged behind it) is where the
    finger is: tracked down from there in the next frames, it strikes and types."""
    ones = np.ones(2)
    hidden, refit, none = _right_index_hidden_and_restarted()
    frames = [(12.0, none), (16.0, refit), (6.7, none), (-2.8, none), (-2.5, none), (12.0, none)]
    detector = PressDetector(LAYOUT)
    events = []
    for k, (index_mm, restarted) in enumerate(frames):
        events += detector.update(frame_time(k), *_with(index_mm), ones, observed=hidden, refit=restarted)
    assert _as_tuples(events)[:1] == [(4, "KEY_J", True)]


def test_hidden_fingertips_read_near_the_desk_do_not_make_a_strike_wait_for_the_hand_to_rest():
    """From overhead the fingertips the knuckles hide are the model's guess, and it puts them a
    few millimetres low: hovering at 8 mm, they read 4-7 mm. Only seen fingertips near the desk
    say that the hand is coming down to rest; a seen strike among hidden ones types."""
    ones = np.ones(2)
    observed = np.ones((2, 5))
    observed[RIGHT, [MIDDLE, RING, LITTLE]] = 0.0
    events = []
    detector = PressDetector(LAYOUT)
    for k, (index_mm, ring_mm) in enumerate([(20.0, 12.0), (0.5, 7.5), (0.5, 5.0), (0.5, 5.0), (15.0, 12.0)]):
        heights, keys = _with(index_mm)
        heights[RIGHT, [MIDDLE, LITTLE]] = 0.004
        heights[RIGHT, RING] = ring_mm / 1000.0
        events += detector.update(frame_time(k), heights, keys, ones, observed=observed)
    assert [(c, d) for _, c, d in _as_tuples(events)] == [("KEY_J", True), ("KEY_J", False)]


def test_a_hand_hovering_low_still_types_and_a_resting_hand_does_not():
    """The tracker reads a typist's fingers hovering 8 mm above the keys a few millimetres low:
    four of them at 5 mm are under down_height_m but not on the desk (rest_height_m), so the
    hand is not resting and the index's strike types J. The same strike with the four fingers
    on the desk (1 mm) is a resting hand's: nothing."""
    def typed(others_mm: float) -> list[str]:
        detector = PressDetector(LAYOUT)
        assert PressConfig().rest_height_m < 5e-3 < PressConfig().down_height_m
        ones = np.ones(2)
        out = []
        for k, index_mm in enumerate([15.0, 15.0, 0.5, 0.5, 0.5, 0.5, 0.5, 15.0, 15.0]):
            heights, keys = _frame()
            heights[RIGHT] = others_mm / 1000.0
            heights[RIGHT, INDEX] = index_mm / 1000.0
            out += [e.code for e in detector.update(frame_time(k), heights, keys, ones) if e.down]
        return out

    assert typed(5.0) == ["KEY_J"]
    assert typed(1.0) == []


def test_works_with_a_key_plane_like_object():
    class KeyPlaneLike:
        layout = LAYOUT
    assert PressDetector(KeyPlaneLike()).codes == LAYOUT.CODES


@pytest.mark.parametrize("call, message", [
    (lambda d: d.update(0.0, np.zeros((2, 4)), np.zeros((2, 5), int), np.ones(2)), "heights must have shape"),
    (lambda d: d.update(0.0, np.zeros((2, 5)), np.zeros((2, 5)), np.ones(2)), "key_index must be integers"),
    (lambda d: d.update(0.0, np.zeros((2, 5)), np.full((2, 5), 99), np.ones(2)), "key_index must be -1 or an index"),
    (lambda d: d.update(0.0, np.zeros((2, 5)), np.zeros((2, 5), int), np.ones(3)), "confidence must have shape"),
    (lambda d: d.update(0.0, np.zeros((2, 5)), np.zeros((2, 5), int), np.ones(2), np.ones(5)),
     "velocities must have shape"),
    (lambda d: d.update(float("nan"), np.zeros((2, 5)), np.zeros((2, 5), int), np.ones(2)), "t must be a finite"),
    (lambda d: d.update(0.0, np.zeros((2, 5)), np.zeros((2, 5), int), np.ones(2), refit=np.zeros(5, bool)),
     "refit must have shape"),
])
def test_update_checks_its_inputs(call, message):
    with pytest.raises(ValueError, match=message):
        call(PressDetector(LAYOUT))


def test_time_must_increase():
    detector = PressDetector(LAYOUT)
    detector.update(1.0, *_frame(), np.ones(2))
    with pytest.raises(ValueError, match="t must increase from one update to the next: got 1.0 after 1.0"):
        detector.update(1.0, *_frame(), np.ones(2))


def test_detector_needs_a_layout():
    with pytest.raises(ValueError, match="layout_or_keyplane must be a layout"):
        PressDetector(object())


@pytest.mark.parametrize("kwargs, message", [
    ({"up_height_m": 0.001}, r"up_height_m \(0.001\) must exceed down_height_m"),
    ({"rest_fingers": 6}, "rest_fingers must be an integer from 2 to 5"),
    ({"min_dwell_s": 0.1}, r"min_dwell_s \(0.1\) must not exceed debounce_s"),
    ({"down_height_m": -0.001}, "down_height_m must be > 0"),
    ({"min_confidence": 1.5}, "min_confidence must be between 0 and 1"),
    ({"debounce_s": math.inf}, "debounce_s must be a finite number"),
    ({"max_height_jump_m": 0.002}, r"max_height_jump_m \(0.002\) must exceed up_height_m"),
])
def test_press_config_errors_name_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PressConfig(**kwargs)


def test_rest_height_above_the_near_height_is_refused():
    with pytest.raises(ValueError, match=r"rest_height_m \(0.01\) must not exceed rest_near_height_m \(0.008\)"):
        PressConfig(rest_height_m=0.01)


def test_press_config_loads_through_the_config_file_machinery():
    config = pytest.importorskip("vkeyboard.config")
    cfg = config.dataclass_from_mapping(PressConfig, {"down_height_m": 0.001, "rest_fingers": 5}, "f.yaml: press")
    assert cfg == PressConfig(down_height_m=0.001, rest_fingers=5)
    with pytest.raises(config.ConfigError, match="f.yaml: press: up_height_m"):
        config.dataclass_from_mapping(PressConfig, {"up_height_m": 0.001}, "f.yaml: press")


def test_from_fingertips_through_the_key_plane():
    """Fingertips in the camera frame -> KeyPlane -> PressDetector: J typed once."""
    from test_plane import DESK, LAYOUT as KEY_LAYOUT, _layout_points_to_cam, _true_placement
    from vkeyboard.plane import KeyPlane, make_cam2plane

    cam2plane, plane2layout = make_cam2plane(DESK), _true_placement()
    key_plane = KeyPlane(cam2plane, plane2layout, KEY_LAYOUT)
    detector = PressDetector(key_plane)
    j = KEY_LAYOUT.centre("KEY_J") + [0.004, -0.003]
    events = []
    for k, height_mm in enumerate([15.0, 15.0, 9.0, 1.0, 0.5, 9.0, 15.0]):
        tips = np.full((2, 5, 3), np.nan)
        tips[1, 1] = _layout_points_to_cam(cam2plane, plane2layout, j, height_mm / 1000.0)[0]
        touch = key_plane.touches(tips)
        events += detector.update(frame_time(k), touch.height, touch.key_index, np.ones(2))
    assert _as_tuples(events) == [(3, "KEY_J", True), (5, "KEY_J", False)]


# -- the regeneration helper (never overwrites silently) ------------------------------------------

def _main(argv: list[str]) -> int:
    write_missing = "--write-missing" in argv
    overwrite = set(argv[argv.index("--overwrite") + 1:]) if "--overwrite" in argv else set()
    GOLDEN.mkdir(parents=True, exist_ok=True)
    status = 0
    for scenario in SCENARIOS:
        name, path = scenario.__name__, GOLDEN / f"{scenario.__name__}.json"
        text = golden_text(scenario())
        if not path.exists():
            if write_missing or name in overwrite:
                path.write_text(text)
                print(f"wrote {path}")
            else:
                print(f"missing {path} (--write-missing writes it)")
                status = 1
        elif path.read_text() != text:
            if name in overwrite:
                path.write_text(text)
                print(f"REPLACED {path}")
            else:
                print(f"differs {path} (left as it is; --overwrite {name} replaces it)")
                status = 1
    return status


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
