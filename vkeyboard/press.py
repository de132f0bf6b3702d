"""Press detection: each fingertip's height above the desk -> key-down and key-up events.

One small state machine per finger (hand 0 = left, 1 = right; fingers 0..4 = thumb..little):

    IDLE ──(below down_height_m, a strike, hand confident, hand not resting, not within
            debounce_s of this finger's last press, over a key, the first of its hand within
            sympathy_window_s)──▶ DOWN                                              [key-down]
         └─(the same, with aim_s > 0)──▶ AIM
         └─(the same, while rest_fingers fingers of the hand are near the desk)──▶ PENDING
    AIM ──(aim_s later, on the key it rests on then | lifted sooner)──▶ DOWN          [key-down]
    PENDING ──(the others leave | rest_window_s passes | it lifts)──▶ DOWN           [key-down]
            └─(the hand comes to rest | tracking lost | confidence low)──▶ BLOCKED    [nothing]
    IDLE ──(a strike by a fingertip the camera does not see)──▶ CONFIRM
    CONFIRM ──(still below down_height_m in the next frame)──▶ DOWN                   [key-down]
            └─(anything else)──▶ IDLE (lifted) / BLOCKED                             [nothing]
    IDLE ──(below down_height_m, but not a press)──▶ BLOCKED                           [nothing]
    DOWN ──(above up_height_m | untracked > lost_grace_s | confidence low |
            the whole hand comes to rest, for a key that is not a modifier)──▶ IDLE/BLOCKED [key-up]
    BLOCKED ──(seen above up_height_m)──▶ IDLE
    (A lock key's key-down waits until it has been held lock_hold_s; lifted sooner, nothing.)

- Hysteresis: a finger goes down below `down_height_m` and comes up only above `up_height_m`, so
  noise around either threshold cannot chatter. A BLOCKED finger (one that arrived slowly, rested,
  or was down while tracking was doubtful) must be seen lifted above `up_height_m` before it can
  press: a finger resting on the desk never presses, however its height jitters.
- A strike comes from a lift: within `velocity_window_s` before touch-down the fingertip was above
  `up_height_m`, and it came down from there at `min_down_velocity_mps` or faster (the given
  velocities, when the tracker supplies them, replace the speed from heights). A finger creeping
  down, or hovering in the hysteresis band with noise, fails one of the two.
- A touch-down is seen in the first frame the fingertip is below `down_height_m`, even if it is
  already at the desk then (at 30 fps a strike is often above the threshold in one frame and on
  the desk in the next). Its key-down goes out then, on the key under the fingertip. With
  `aim_s` > 0 it waits that long and takes the key under the fingertip then (AIM), for a fitter
  whose fingertip lags a finger sliding onto its key; a tap lifted sooner goes out with its
  touch-down's key.
- A strike that stops a little above `down_height_m` (less than `stop_band_m`) has touched down
  too, seen in the frame that shows it stopped: the fitter holds a striking fingertip a few
  millimetres up now and then. Its stop has the shape the contact floor learns from (a fast fall
  over two frames, then a frame that stays put; the hand's lowest such fall, not the whole hand
  lowered), and the hand has pressed nothing for `stop_quiet_s` (a neighbour dragged down by a
  strike stops just after it).
- One strike per hand at a time: a neighbour dragged down with a striking finger reaches the
  desk in the same frame or the next; of one hand's strikes within `sympathy_window_s` only the
  first presses (of one frame's, the fastest; if they tie, the one the camera sees).
- Whole-hand rest: when `rest_fingers` or more fingers of one hand are on the desk (below
  `rest_height_m`) at once, the hand is resting (the home position). Its fingers press nothing,
  fingers already on the desk are BLOCKED, and keys it holds are released at that moment, except
  modifiers (a shift held while the other fingers settle is deliberate; a letter held under a
  resting hand would only auto-repeat). A hand lowered onto the desk lands one fingertip a frame
  or two before the others: so a touch-down made while `rest_fingers` seen fingers of the hand
  (itself included) are below `rest_near_height_m` is PENDING (a hidden fingertip's height is the
  model's guess, a few millimetres low from overhead: it says nothing about the hand coming
  down). It becomes a press as soon as the others are no longer near, or after `rest_window_s`,
  and nothing if the hand comes to rest first: a finger that was already down when the hand came
  to rest produces nothing. Only such touch-downs wait.
- A key stays down while its finger stays down, so modifiers can be held and the system's
  auto-repeat works. `min_dwell_s` is the least time a key stays down: a lift sooner holds the
  key-up back to the first frame after it.
- Confidence: no presses from a hand whose tracking confidence is below `min_confidence`, and
  its held keys are released when it drops there. Nor for `regain_s` after it is back: a fit
  that was doubtful is still catching up with the hand. Nor strikes from a hand whose fingertips
  lie more than `max_spread_m` apart in height, or one of whose fingertips is tracked more than
  `max_sink_m` below the key plane: no typing hand does that, a broken fit does.
- Tracking glitches: a height that jumps by more than `max_height_jump_m` between two frames is
  ignored for that frame (the fitter snapping to a wrong finger for a frame is not a press).
  So is the jump of a fit the tracker restarted (`refit`), where the fingertip is hidden or sat
  still before it (`refit_still_m`): the restart moved the model, not the finger.
- Unseen fingertips: where the tracker reports a fingertip hidden (its `observed` below
  `min_observed`: the thumb behind the hand in a camera facing the typist), its height is the
  model's guess and jumps for a frame now and then. Such a touch-down is a press only if the
  fingertip is still down in the next frame (CONFIRM), on the key it is on then (a hidden
  fingertip's fit catches up with a strike over a frame or two); a CONFIRM that has lifted
  types nothing.
- Lock keys (caps, num and scroll lock) change everything typed after them, so one struck by
  mistake (a fingertip tracked a few millimetres beside A) costs more than any other wrong key:
  their key-down waits until the finger has held them `lock_hold_s`, and a strike lifted sooner
  types nothing.
- Contact floor: the fitter reads a fingertip on the desk a few millimetres too high or too low,
  by an amount that differs from finger to finger but stays put (the user's finger is longer or
  shorter than the model's). Each finger learns its own: the height it stops at after a fall
  with a strike's shape (fast, then still) is a sample, and once it has a few, the finger's
  heights are read relative to their median, within a few millimetres (`floor_*`). A finger
  that reads 9 mm on the desk types after its first strikes; one that reads 0 needs a deeper
  touch than a neighbour dragged to 4 mm. Until a finger has samples enough of its own, it
  borrows its hand's: most of the bias is the hand's (a hand larger than the model reads every
  fingertip high), and a finger's first strikes should not be lost to it; when the borrowed
  floor moves (another finger's strike), the finger's recent heights move with it, so that the
  change reads as no motion. The thumb, shaped and biased differently, keeps to its own. The
  pipeline forgets a hand's floors when its track restarts.
- Order: while a touch-down waits (AIM, CONFIRM, PENDING), the events of later frames wait behind it
  and go out after it, so that keys leave in the order they were struck.
- Key codes are counted per key: two fingers on one key (both thumbs on the space bar) give one
  key-down and one key-up.
- Within one frame, releases come before presses (a key released and struck again in the same
  frame is typed twice); modifiers go down before other keys and come up after them. Every event
  carries the time of the frame that emits it.

Privacy: this module does not log key identities.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields
from enum import Enum

import numpy as np

from .events import KeyEvent

N_HANDS, N_FINGERS = 2, 5
HAND_NAMES = ("left", "right")
FINGER_NAMES = ("thumb", "index", "middle", "ring", "little")

# Keys that are held while other keys are struck; they go down first and up last in a frame,
# and a resting hand keeps holding them.
MODIFIER_CODES = frozenset({
    "KEY_LEFTSHIFT", "KEY_RIGHTSHIFT", "KEY_LEFTCTRL", "KEY_RIGHTCTRL",
    "KEY_LEFTALT", "KEY_RIGHTALT", "KEY_LEFTMETA", "KEY_RIGHTMETA",
})
# Keys that toggle a state for everything typed after them: they go down only once held
# (PressConfig.lock_hold_s), since one struck by mistake changes the rest of the text.
LOCK_CODES = frozenset({"KEY_CAPSLOCK", "KEY_NUMLOCK", "KEY_SCROLLLOCK"})

# Frame clocks are k / fps in floating point; times closer than this are the same instant.
_TIME_EPS_S = 1e-6


@dataclass(frozen=True)
class PressConfig:
    """Every threshold of press detection (the config file's `press:` section).

    down_height_m: touch-down when the fingertip is below this height above the desk.
    up_height_m: lift-off above this height (the gap to down_height_m is the hysteresis).
        Both are set by how low fingers hover and by the tracker's height error. The virtual
        typist hovers its pads 10-16 mm above the keys and lifts 16-26 mm to strike (at least
        12 mm between two strikes of one finger). The fitter cannot see the last few millimetres
        above the desk (background subtraction cuts them away), and a pad on the desk is tracked
        2-6 mm high. So 6.5 mm / 8.5 mm: a pad on the desk is down, a hovering one stays up, a
        double letter's lift releases the key.
    min_down_velocity_mps: a strike comes down from above up_height_m at least this fast on
        average (m/s, from a frame within velocity_window_s before touch-down to the touch-down
        frame). Strikes arrive at 0.2-0.5 m/s and cross the hysteresis band within a frame or two
        (the virtual typist's true fingertips: 0.2 m/s median, 0.12 m/s at the 1st percentile,
        over the last 0.1 s before contact); 0.12 m/s still accepts a gentle strike (12 mm in
        0.1 s) and the typist's double letters (a re-lift of at least 12 mm, struck down within a
        frame or two). Slower falls are not strikes: fingers that follow a striking neighbour
        down to their hover height (tendon coupling), and the first fingertip of a hand settling
        onto the desk to rest, which lands at about 0.1 m/s. Measured with the fitter's height
        errors near the desk: 0.06 -> 0.1 m/s took the front camera's three bench sentences from
        CER 0.34 to 0.28 (0.32 at 0.15 m/s, where gentle strikes were lost, with the fitter of
        then). 0.1 -> 0.12, replayed on recorded runs at 60 wpm (3 sentences tuned on, 6 not,
        per camera, and four 60 s idle runs): front CER 0.017 -> 0.008 and 0.047 -> 0.030,
        overhead 0.26 -> 0.24 and 0.22 -> 0.22, idle false presses 2 -> 1; at 0.14 m/s the
        front camera begins to lose gentle strikes again. No change from the true fingertips.
    velocity_window_s: how far back the lift is looked for (0.1 s = 3 frames at 30 fps).
    min_dwell_s: least time a key stays down (0.03 s: a one-frame contact at 30 fps is kept).
    debounce_s: least time between two presses of the same finger. 0.08 s lies between a bounce
        (down, up, down in 2 frames = 67 ms) and the fastest double letters (about 100 ms and up).
    min_confidence: no presses from a hand tracked with lower confidence (0..1), and keys held by
        it are released. 0.7: a hand found again after it left the view is often fitted badly
        at first (a resting hand's little finger 50-60 mm up), its confidence crawling up from 0
        over a second while the fit improves, and a finger that then snaps down reads as a
        strike. Replayed on recorded runs at 60 wpm (15 sentences per camera) and 13 idle
        minutes: 0.5 -> 0.7 left every typed key as it was and removed 2 of the 7 idle false
        presses (both overhead); 0.8 began to lose overhead strikes (CER 0.154 -> 0.170).
    rest_fingers: this many fingers of one hand on the desk at once are the hand resting (4: typing
        puts at most a striking finger, a held shift and a rollover neighbour down at once).
    rest_height_m: "on the desk" for the rest count: below this height (relative to each finger's
        contact floor). Lower than down_height_m: a typist hovering low (8 mm) is tracked a few
        millimetres lower still, and four such fingers under down_height_m made a typing hand
        "rest" and swallow its strikes, while a resting fingertip reads 0-3 mm. 4 mm, measured on
        the typist's 60 wpm sentences (3 tuned on, 3 not, both cameras): the front camera's CER
        0.036 -> 0.017 on the first, the overhead's 0.30 -> 0.26 and 0.205 -> 0.19; on three
        60 s idle sequences no more false presses than with down_height_m.
    rest_near_height_m: a touch-down while at least rest_fingers seen fingers of the hand (itself
        included) are below this height may be the hand coming down to rest: it waits. It must
        stay below the hover height of typing fingers, or every press waits (8 mm, under the
        typist's 10 mm hover).
    rest_window_s: the longest such a touch-down waits: it becomes a press as soon as the other
        fingers are no longer near, or after this time, and nothing if the hand comes to rest
        first (0.1 s: three frames at 30 fps, time for a hand lowered at 5 cm/s to land
        fingertips 5 mm apart in height; 0 turns the wait off).
    max_height_jump_m: a height change larger than this between two consecutive tracked frames is
        a tracking glitch, ignored (30 mm in one frame is 0.9 m/s, faster than fingers move
        vertically while typing).
    sympathy_window_s: one hand strikes one key within this time; a second touch-down of the
        same hand within it is a neighbour dragged down with the striking finger, not a press
        (0.04 s: the same frame or the next at 30 fps; a typist's fastest successions of two
        keys of one hand take 0.1 s and more). 0 turns it off.
    stop_band_m: a strike whose fall stops less than this above down_height_m is a touch-down,
        in the frame after its bottom (the stop's shape is a floor sample's, see floor_*; of one
        hand's stops the lowest, and none where the whole hand was lowered). The fitter holds a
        striking fingertip a few millimetres above the desk now and then, and a contact floor
        learnt from the finger's deeper strikes then leaves it just above the threshold (from the
        front: a middle finger tracked 4.4 mm up, its floor -1.4 mm, read 7.7 mm). Fingers that
        stop without striking (a dragged neighbour, a return to hover) mostly stop higher: the
        typist's hover is 8 mm and up. 2 mm, replayed on recorded runs at 60 wpm (the typist's
        hands): front CER 0.018 -> 0.010 and 0.013 -> 0.010 (15 runs, two tracker seeds), and
        0.019 -> 0.013 on six sentences and hands recorded afterwards and not tuned on; overhead
        0.128 -> 0.123, 0.133 -> 0.129 and 0.086 -> 0.084; not one press more in 33 recorded idle
        minutes (3 mm: the same typing figures; 4 mm: one idle false press more). 0 turns it off.
    stop_quiet_s: such a stop is a touch-down only if the hand pressed nothing within this time
        before it: a neighbour dragged down by a strike stops a frame or three after it, at its
        hover height, and is tracked a little lower now and then (the demo's sentence typed a
        ";" so). 0.1 s removed that one and changed no other run (0.15 s lost a strike).
    aim_s: a seen fingertip's key-down waits this long after its touch-down and takes the key
        the fingertip then rests on (AIM); a tap that lifts sooner is pressed with the key of its
        touch-down. 0 (the default): the key-down goes out at touch-down, on the key under it.
        The aim was made for a fitter whose fingertip lagged a strike sliding onto its key; with
        today's, a seen fingertip's key at touch-down is as often right as a frame later from
        overhead and more often right from the front, and the aim costs a frame of latency.
        Replayed on recorded runs at 60 wpm (the typist's hands and sentences; 15 runs per
        camera): from the front 9 keys of 676 right at touch-down and wrong a frame later, 1 the
        other way round; overhead 5 and 5 of 373. Front CER 0.035 -> 0.019, 0.027 -> 0.022 and
        0.038 -> 0.021 (three sets of sentences), overhead 0.129 -> 0.154, 0.121 -> 0.111 and
        0.159 -> 0.156. An unseen fingertip still takes the key of the frame after (CONFIRM):
        overhead that was right 239 times of 263, its touch-down's key 226 times.
    warmup_s: a hand that has just come into view (or been found again) types nothing for this
        long, its confidence ramping up (applied by the pipeline, which sees the tracks start):
        the fitter's fingers settle over a new track's first frames, and its shape (size, width,
        finger lengths) over its first second (TrackerConfig.scale_frames): a fingertip moved by
        a length still settling is no motion. (At 0.5 s, one held-out idle minute typed J: a
        hand found again as it was lowered to the desk, its index finger's length settling.)
    regain_s: a hand whose confidence has come back to min_confidence or above types nothing for
        this long (its fingers must be seen lifted after it, as after low confidence): the fit was
        doubtful and is catching up with the hand, typically one being lowered from high above
        the desk, and its fingertips overshoot the desk one by one (0.3 s: nine frames at 30 fps;
        on 60 s of the typist's idle hands this was every false press). 0 turns it off.
    lock_hold_s: a lock key (`LOCK_CODES`: caps, num and scroll lock) goes down only once its
        finger has held it this long; struck and lifted sooner it types nothing. A strike's
        contact lasts 2-4 frames (the typist's holds: 65-100 ms), and a fingertip tracked a few
        millimetres beside A lands on caps lock: overhead, one such strike in 15 sentences turned
        the rest of one into capitals (CER 0.84). 0.25 s, a deliberate hold (as some keyboards
        delay caps lock). 0 turns it off.
    refit_still_m: a seen fingertip whose fit the tracker restarted after it had sat still (its
        heights of the last velocity_window_s within this range) was not moving: the restart
        corrected a fit stuck off the finger, and its jump is read like a glitch, as an unseen
        fingertip's restart always is. A strike the fit lagged behind moves in the frames
        before its restart. Overhead, a thumb resting on the desk was fitted 11 mm up for a
        second, then restarted onto the desk: a space in an idle minute. 2 mm, replayed on
        recorded runs: that false press gone, no typing figure changed in 78 runs at 60 wpm (at
        4 mm two overhead strikes were lost). 0 turns it off.
    max_spread_m: a hand whose tracked fingertips lie more than this apart in height strikes
        nothing (keys it holds stay down). A typing hand keeps its five fingertips within a
        finger's lift of each other: at the virtual typist's presses the spread was 11 mm
        (median) and 40 mm at most, over 8556 presses of recorded runs at 60 wpm. A fit with
        fingers 40-70 mm up while another fingertip reads on the desk is broken: four of nine
        false presses in recorded idle minutes came from such fits (spreads of 57-81 mm), the
        hand confident all the same (0.7-0.9). 50 mm removed those four and changed no typing
        run.
    max_sink_m: a hand with a tracked fingertip more than this below the key plane strikes
        nothing (keys it holds stay down): the desk is solid, and at the virtual typist's presses
        the striking hand's fingertips stayed above -8.3 mm (within three frames of 15484
        presses of recorded runs at 60 wpm, both cameras). A fit with a finger sunk 16 mm into
        the desk is broken: an idle minute's hand, lowered to rest so fitted, typed with its
        little finger. 0 turns it off.
    lost_grace_s: a held key survives its fingertip being untracked this long (0.05 s: one missed
        frame at 30 fps); it is released at the first frame after.
    min_observed: a fingertip seen less than this (the tracker's 0..1 per finger) is unseen: its
        touch-downs wait a frame for confirmation (see CONFIRM above).
    floor_*: each finger's contact floor (see "Contact floor" above). A strike is recognised by
        its shape alone: a fall of at least floor_drop_m over two frames at floor_speed_mps or
        faster, then a frame that stays within floor_plateau_m; its height is a floor sample.
        After floor_samples samples (of the last floor_window) the finger's heights are read
        relative to their median minus floor_ref_m (the reading of a pad on the desk the other
        thresholds are set for), shifted by at most floor_lower_max_m down and floor_raise_max_m
        up (a fingertip the overhead camera cannot see is read up to ~6 mm into the desk, one
        longer than the model a few millimetres above it). floor_raise_max_m =
        floor_lower_max_m = 0 turns it off. floor_borrow: an index..little finger with fewer
        than floor_samples samples uses the samples of its hand's four fingers (the last
        floor_window of them) once they are floor_samples or more. floor_hand_drop_max: a fall
        is no floor sample where the hand's other index..little fingers fell, over the same two
        frames, by more than this fraction of it (median): that was the whole hand being
        lowered, to hover or to rest, not a strike.
    """

    down_height_m: float = 0.0065
    up_height_m: float = 0.0085
    min_down_velocity_mps: float = 0.12
    velocity_window_s: float = 0.10
    min_dwell_s: float = 0.03
    debounce_s: float = 0.08
    min_confidence: float = 0.7
    rest_fingers: int = 4
    rest_near_height_m: float = 0.008
    rest_height_m: float = 0.004
    rest_window_s: float = 0.1
    max_height_jump_m: float = 0.03
    sympathy_window_s: float = 0.04
    stop_band_m: float = 0.002
    stop_quiet_s: float = 0.1
    aim_s: float = 0.0
    lock_hold_s: float = 0.25
    refit_still_m: float = 0.002
    max_spread_m: float = 0.05
    max_sink_m: float = 0.012
    lost_grace_s: float = 0.05
    warmup_s: float = 1.0
    regain_s: float = 0.3
    min_observed: float = 0.5
    floor_drop_m: float = 0.008
    floor_speed_mps: float = 0.2
    floor_plateau_m: float = 0.002
    floor_samples: int = 3
    floor_window: int = 7
    floor_ref_m: float = 0.002
    floor_lower_max_m: float = 0.006
    floor_raise_max_m: float = 0.004
    floor_borrow: bool = True
    floor_hand_drop_max: float = 0.5

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "rest_fingers":
                if isinstance(value, bool) or not isinstance(value, int) or not 2 <= value <= N_FINGERS:
                    raise ValueError(f"rest_fingers must be an integer from 2 to {N_FINGERS}, got {value!r}")
                continue
            if f.name == "floor_borrow":
                if not isinstance(value, bool):
                    raise ValueError(f"floor_borrow must be true or false, got {value!r}")
                continue
            if f.name in ("floor_samples", "floor_window"):
                if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                    raise ValueError(f"{f.name} must be an integer >= 1, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{f.name} must be a finite number, got {value!r}")
            if value < 0 or (value == 0 and f.name not in ("min_dwell_s", "debounce_s", "min_confidence",
                                                            "min_down_velocity_mps", "lost_grace_s",
                                                            "rest_window_s", "warmup_s", "regain_s", "min_observed",
                                                            "sympathy_window_s", "stop_band_m", "stop_quiet_s", "refit_still_m", "aim_s", "lock_hold_s", "floor_ref_m",
                                                            "max_sink_m",
                                                            "floor_lower_max_m", "floor_raise_max_m")):
                raise ValueError(f"{f.name} must be > 0, got {value!r}")
        if self.up_height_m <= self.down_height_m:
            raise ValueError(f"up_height_m ({self.up_height_m}) must exceed down_height_m ({self.down_height_m}): "
                             "the gap between them is the hysteresis")
        if self.rest_height_m > self.rest_near_height_m:
            raise ValueError(f"rest_height_m ({self.rest_height_m}) must not exceed "
                             f"rest_near_height_m ({self.rest_near_height_m})")
        if self.rest_near_height_m < self.down_height_m:
            raise ValueError(f"rest_near_height_m ({self.rest_near_height_m}) must not be below "
                             f"down_height_m ({self.down_height_m})")
        if self.min_confidence > 1:
            raise ValueError(f"min_confidence must be between 0 and 1, got {self.min_confidence!r}")
        if self.min_observed > 1:
            raise ValueError(f"min_observed must be between 0 and 1, got {self.min_observed!r}")
        if self.floor_samples > self.floor_window:
            raise ValueError(f"floor_samples ({self.floor_samples}) must not exceed floor_window ({self.floor_window})")
        if self.min_dwell_s > self.debounce_s:
            raise ValueError(f"min_dwell_s ({self.min_dwell_s}) must not exceed debounce_s ({self.debounce_s})")
        if self.max_height_jump_m <= self.up_height_m:
            raise ValueError(f"max_height_jump_m ({self.max_height_jump_m}) must exceed up_height_m "
                             f"({self.up_height_m}), or every lift-off would look like a glitch")


class Phase(Enum):
    IDLE = "idle"          # armed: the next touch-down may press
    PENDING = "pending"    # touched down while the whole hand was near the desk: press or rest?
    CONFIRM = "confirm"    # an unseen fingertip touched down: a press if it is still down next frame
    AIM = "aim"            # a seen fingertip struck: pressed next frame, on the key it rests on
    DOWN = "down"          # pressing (holding a key)
    BLOCKED = "blocked"    # on or near the desk without pressing; re-armed once seen above up_height_m


class _Finger:
    """One finger's state; times in seconds, heights in metres; floor_window: how many floor
    samples it keeps (PressConfig.floor_window)."""

    def __init__(self, floor_window: int):
        self.phase = Phase.IDLE
        self.code: str | None = None          # the key this finger holds (until its key-up is out)
        self.unsent = False                   # code is a lock key whose key-down waits (lock_hold_s)
        self.down_t = -math.inf               # when it went down
        self.release_due: float | None = None  # a lift before min_dwell_s: key-up due at this time
        self.pending_code: str | None = None   # the key under a touch-down not yet decided (PENDING)
        self.touch_t = -math.inf              # when its last touch-down crossed the down threshold
        self.touch_frame_t = -math.inf        # the frame that saw that touch-down
        self.last_press_t = -math.inf
        self.last_h = math.nan                # last tracked height and its time
        self.last_t = -math.inf
        # Tracked samples (t, height, given velocity or NaN) of the last velocity_window_s.
        self.history: deque[tuple[float, float, float]] = deque()
        # The contact floor: the last raw heights (t, h) and the heights of recognised strikes.
        self.raw: deque[tuple[float, float]] = deque(maxlen=4)
        self.floor_samples: deque[float] = deque(maxlen=floor_window)
        self.floor_shift = 0.0                 # metres subtracted from this finger's heights
        # A change of floor_shift that the finger's own motion did not cause (it borrowed its
        # hand's new floor): taken out of its recent heights at the next frame (see
        # _relative_to_floor), so that it reads as no motion.
        self.rebase_m = 0.0


# Touch-downs being decided: the events of later frames wait behind them (see _deliver).
_WAITING = (Phase.PENDING, Phase.CONFIRM, Phase.AIM)
# A finger that has struck: pressing, or its strike being decided.
_STRUCK = (Phase.DOWN,) + _WAITING

# How one frame's sample of a finger is read.
_LOST, _GLITCH, _TRACKED = "lost", "glitch", "tracked"


class PressDetector:
    """Per-finger press detection for two hands.

    layout_or_keyplane: a layout (with `keys`, each with an evdev `code`) or a KeyPlane (its
        `layout` is used); key indices given to `update` index `layout.keys`.
    cfg: PressConfig (its defaults when None).
    """

    def __init__(self, layout_or_keyplane, cfg: PressConfig | None = None):
        layout = getattr(layout_or_keyplane, "layout", layout_or_keyplane)
        keys = getattr(layout, "keys", None)
        if keys is None:
            raise ValueError("layout_or_keyplane must be a layout with `keys` or a KeyPlane")
        self.codes: tuple[str, ...] = tuple(str(k.code) for k in keys)
        self.cfg = cfg if cfg is not None else PressConfig()
        if not isinstance(self.cfg, PressConfig):
            raise ValueError(f"cfg must be a PressConfig, got {type(self.cfg).__name__}")
        self.reset()

    def reset(self) -> None:
        """Forget everything, without events (call release_all first if keys may be down)."""
        self._fingers = [[_Finger(self.cfg.floor_window) for _ in range(N_FINGERS)] for _ in range(N_HANDS)]
        # Per hand, the floor samples of its index..little fingers (see floor_borrow).
        self._hand_floor = [deque(maxlen=self.cfg.floor_window) for _ in range(N_HANDS)]
        self._resting = [False] * N_HANDS
        # Per hand, since when its confidence has been at least min_confidence (inf: it is not
        # now; -inf: it has been since the start).
        self._confident_since = [-math.inf] * N_HANDS
        self._held: dict[str, int] = {}   # code -> number of fingers holding it
        self._last_t = -math.inf
        # Events held back behind a touch-down still being decided (_WAITING), so that
        # keys go out in the order they were struck: (sort key, KeyEvent), see _emit.
        self._outbox: list[tuple[tuple, KeyEvent]] = []

    @property
    def held_codes(self) -> tuple[str, ...]:
        """Key codes currently down, in the order they went down."""
        return tuple(self._held)

    def phase(self, hand: int, finger: int) -> Phase:
        return self._fingers[hand][finger].phase

    # -- the frame update ----------------------------------------------------------------------

    def update(self, t: float, heights, key_index, confidence, velocities=None, observed=None,
               refit=None) -> list[KeyEvent]:
        """Advance by one frame; returns the key events it causes (in emission order).

        t: seconds, the frame clock; must increase from call to call.
        heights: (2, 5) float metres above the desk per fingertip, NaN = not tracked.
        key_index: (2, 5) int index into layout.keys of the key under each fingertip, -1 = none.
        confidence: (2,) float 0..1 tracking confidence per hand (NaN counts as 0).
        velocities: optional (2, 5) float m/s, rate of change of height (negative = downwards);
            NaN entries (or None): the speed comes from the heights themselves.
        observed: optional (2, 5) float 0..1, how well the camera sees each fingertip (None: all
            seen); below min_observed a touch-down waits a frame for confirmation.
        refit: optional (2, 5) bool, fingers whose fit the tracker restarted this frame (None:
            none). An unseen one's change of height since the last frame is the fit's, not a
            motion: it is read like a glitch (no strike from it, and it teaches no contact
            floor). A seen one's new height is measured, and counts as usual, unless the
            finger had sat still before it (refit_still_m): then it is read like an unseen one's.
        """
        heights, key_index, confidence, velocities = self._check_inputs(t, heights, key_index,
                                                                        confidence, velocities)
        if observed is None:
            seen = np.ones((N_HANDS, N_FINGERS), bool)
        else:
            observed = np.asarray(observed, dtype=np.float64)
            if observed.shape != (N_HANDS, N_FINGERS):
                raise ValueError(f"observed must have shape (2, 5) or be None, got {observed.shape}")
            seen = ~(observed < self.cfg.min_observed)      # NaN counts as seen
        if refit is None:
            refit = np.zeros((N_HANDS, N_FINGERS), bool)
        else:
            refit = np.asarray(refit, dtype=bool)
            if refit.shape != (N_HANDS, N_FINGERS):
                raise ValueError(f"refit must have shape (2, 5) or be None, got {refit.shape}")
            # A seen finger's restart counts as a motion only if the finger was moving before it
            # (judged only in the frames that restart a seen finger).
            still = self._sat_still(float(t)) if (refit & seen).any() else False
            refit = refit & (~seen | still)
        t = float(t)
        self._last_t = t
        cfg = self.cfg
        plane_heights = heights                 # (above the key plane, not the learnt floors)
        heights, stopped = self._relative_to_floor(t, heights, refit)
        ups: list[tuple[str, int, int]] = []
        downs: list[tuple[str, int, int, float, float]] = []   # code, hand, finger, crossing time, touch frame

        # 1. Key-ups held back by the minimum dwell that are now due.
        for hand in range(N_HANDS):
            for f_idx, finger in enumerate(self._fingers[hand]):
                if finger.release_due is not None and t >= finger.release_due - _TIME_EPS_S:
                    ups.append((finger.code, hand, f_idx))
                    finger.code, finger.release_due = None, None

        for hand in range(N_HANDS):
            fingers = self._fingers[hand]
            # 2. Read each finger's sample: lost, glitch or tracked (updating its history).
            kinds = [self._observe(fingers[f], t, heights[hand, f], velocities[hand, f], refit[hand, f])
                     for f in range(N_FINGERS)]
            contact = [kinds[f] == _TRACKED and heights[hand, f] < cfg.down_height_m for f in range(N_FINGERS)]
            # A strike that stopped just above the threshold touched down too (stop_band_m).
            f = stopped[hand]
            if (f is not None and kinds[f] == _TRACKED and not contact[f] and fingers[f].phase is Phase.IDLE
                    and heights[hand, f] < cfg.down_height_m + cfg.stop_band_m
                    and not any(t - g.last_press_t < cfg.stop_quiet_s - _TIME_EPS_S for g in fingers)):
                contact[f] = True
            lifted = [kinds[f] == _TRACKED and heights[hand, f] > cfg.up_height_m for f in range(N_FINGERS)]

            # 3. A doubtful hand, or one confident again for less than regain_s, presses nothing
            #    and lets go of what it holds; every finger not seen lifted must be seen lifted
            #    before it presses again.
            if not confidence[hand] >= cfg.min_confidence:
                self._confident_since[hand] = math.inf
            elif self._confident_since[hand] == math.inf:
                self._confident_since[hand] = t
            if not (confidence[hand] >= cfg.min_confidence
                    and t - self._confident_since[hand] >= cfg.regain_s - _TIME_EPS_S):
                for f, finger in enumerate(fingers):
                    if finger.phase is Phase.DOWN:
                        self._release(finger, hand, f, t, ups)
                    finger.phase = Phase.IDLE if lifted[f] else Phase.BLOCKED
                    finger.pending_code = None
                self._resting[hand] = False
                continue

            # 4. Whole-hand rest: pending touch-downs were the hand coming down, not presses; at
            #    the onset let go of held keys other than modifiers.
            resting = sum(kinds[f] == _TRACKED and heights[hand, f] < cfg.rest_height_m
                          for f in range(N_FINGERS)) >= cfg.rest_fingers
            near = sum(kinds[f] == _TRACKED and seen[hand, f] and heights[hand, f] < cfg.rest_near_height_m
                       for f in range(N_FINGERS))
            if resting:
                for f, finger in enumerate(fingers):
                    if finger.phase in (Phase.PENDING, Phase.CONFIRM):
                        finger.phase, finger.pending_code = Phase.BLOCKED, None
                    elif finger.phase is Phase.AIM:     # struck as the hand landed: a tap
                        self._press(finger, hand, f, t, downs)
                        self._release(finger, hand, f, t, ups)
                        finger.phase = Phase.BLOCKED
                    elif (not self._resting[hand] and finger.phase is Phase.DOWN
                          and finger.code not in MODIFIER_CODES):
                        self._release(finger, hand, f, t, ups)
                        finger.phase = Phase.BLOCKED
            self._resting[hand] = resting

            # 5. This frame's strikes that press: one finger of a hand at a time (see _pressing);
            #    none from a hand whose fingertips lie implausibly far apart in height.
            tracked = [heights[hand, f] for f in range(N_FINGERS) if kinds[f] == _TRACKED]
            splayed = len(tracked) >= 2 and max(tracked) - min(tracked) > cfg.max_spread_m
            sunk = cfg.max_sink_m > 0 and any(kinds[f] == _TRACKED and plane_heights[hand, f] < -cfg.max_sink_m
                                              for f in range(N_FINGERS))
            speeds = {}
            for f in range(N_FINGERS):
                if (not (resting or splayed or sunk) and fingers[f].phase is Phase.IDLE and kinds[f] == _TRACKED
                        and contact[f]):
                    speed = self._strike_speed(fingers[f], t)
                    if speed is not None:
                        speeds[f] = speed
            pressing = self._pressing(fingers, t, speeds, heights[hand], seen[hand], key_index[hand] >= 0)

            # 6. Each finger's transition.
            for f, finger in enumerate(fingers):
                kind = kinds[f]
                if kind == _GLITCH:
                    continue
                if finger.phase is Phase.DOWN:
                    if (finger.unsent and kind == _TRACKED and not lifted[f]
                            and t - finger.down_t >= cfg.lock_hold_s - _TIME_EPS_S):
                        finger.unsent = False           # a lock key held long enough: it goes down
                        downs.append((finger.code, hand, f, t, t))
                    if kind == _LOST:
                        if t - finger.last_t > cfg.lost_grace_s + _TIME_EPS_S:
                            self._release(finger, hand, f, t, ups)
                            finger.phase = Phase.BLOCKED
                    elif lifted[f]:
                        self._release(finger, hand, f, t, ups)
                        finger.phase = Phase.IDLE
                elif finger.phase is Phase.AIM:
                    # A seen fingertip's strike: its key is the one it has come to rest on.
                    if contact[f] and key_index[hand, f] >= 0:
                        finger.pending_code = self.codes[int(key_index[hand, f])]
                    if lifted[f]:                       # a tap shorter than the wait
                        self._press(finger, hand, f, t, downs)
                        self._release(finger, hand, f, t, ups)
                        finger.phase = Phase.IDLE
                    elif kind == _LOST or t - finger.last_press_t >= cfg.aim_s - _TIME_EPS_S:
                        self._press(finger, hand, f, t, downs)
                elif finger.phase is Phase.CONFIRM:
                    # An unseen fingertip's touch-down: a press only if it stays down.
                    if contact[f]:
                        if key_index[hand, f] >= 0:
                            finger.pending_code = self.codes[int(key_index[hand, f])]
                        self._press(finger, hand, f, t, downs)
                    else:
                        finger.phase = Phase.IDLE if lifted[f] else Phase.BLOCKED
                        finger.pending_code = None
                elif finger.phase is Phase.PENDING:
                    # Decide a touch-down made while the rest of the hand was near the desk.
                    if kind == _LOST:
                        finger.phase, finger.pending_code = Phase.BLOCKED, None
                    elif lifted[f]:                     # a quick tap: down now, up when dwelt
                        self._press(finger, hand, f, t, downs)
                        self._release(finger, hand, f, t, ups)
                        finger.phase = Phase.IDLE
                    elif near < cfg.rest_fingers or t - finger.last_press_t >= cfg.rest_window_s - _TIME_EPS_S:
                        self._press(finger, hand, f, t, downs)
                elif finger.phase is Phase.IDLE:
                    if contact[f]:
                        if f in pressing:
                            # Off the keys at touch-down (a thumb landing just beside the space
                            # bar): the aim may still bring it onto one.
                            k = int(key_index[hand, f])
                            finger.pending_code = self.codes[k] if k >= 0 else None
                            finger.last_press_t = t
                            finger.touch_t = self._crossing_time(finger, t)
                            finger.touch_frame_t = t
                            if near >= cfg.rest_fingers and cfg.rest_window_s > 0:
                                # The hand may be coming down to rest: wait (at most
                                # rest_window_s) for the other fingers to land or to leave.
                                finger.phase = Phase.PENDING
                            elif not seen[hand, f]:
                                finger.phase = Phase.CONFIRM
                            elif cfg.aim_s > 0:
                                finger.phase = Phase.AIM
                            else:
                                self._press(finger, hand, f, t, downs)
                        else:
                            finger.phase = Phase.BLOCKED
                elif lifted[f]:                         # BLOCKED, now seen above the up threshold
                    finger.phase = Phase.IDLE

        return self._deliver(t, self._emit(t, ups, downs))

    def release_all(self, t: float) -> list[KeyEvent]:
        """Key-ups for every key held, now (at time t, seconds); fingers must lift to press again."""
        if not math.isfinite(float(t)):
            raise ValueError(f"t must be a finite number of seconds, got {t!r}")
        ups, downs = [], []
        for hand in range(N_HANDS):
            for f, finger in enumerate(self._fingers[hand]):
                if finger.phase is Phase.AIM:       # struck and seen: typed, then released
                    self._press(finger, hand, f, float(t), downs)
                if finger.code is not None and not finger.unsent:
                    ups.append((finger.code, hand, f))
                finger.code, finger.release_due, finger.pending_code = None, None, None
                finger.unsent = False
                finger.phase = Phase.BLOCKED
        self._last_t = max(self._last_t, float(t))
        # The aimed key-downs first (each goes out before its own key-up), then every key-up.
        out = self._deliver(float(t), self._emit(float(t), [], downs))
        return out + self._deliver(float(t), self._emit(float(t), ups, []))

    def forget_floor(self, hand: int) -> None:
        """Forget a hand's contact floors (its track restarted: the fitter's bias may differ)."""
        if hand not in range(N_HANDS):
            raise ValueError(f"hand must be 0 (left) or 1 (right), got {hand!r}")
        for finger in self._fingers[hand]:
            finger.raw.clear()
            finger.floor_samples.clear()
            finger.floor_shift = 0.0
            finger.rebase_m = 0.0
        self._hand_floor[hand].clear()

    # -- the pieces ----------------------------------------------------------------------------

    def _relative_to_floor(self, t: float, heights: np.ndarray,
                           refit: np.ndarray) -> tuple[np.ndarray, list[int | None]]:
        """heights (2, 5) metres relative to each finger's contact floor, learning the floors
        (refit: (2, 5) bool, fingers whose fall, if any, was the fit's restart, not a strike);
        and per hand the finger whose strike-shaped fall stopped this frame, or None.

        The shift in force is the one learnt up to the previous frame, so that a frame's own
        height never moves the threshold it is compared with.
        """
        cfg = self.cfg
        out = heights.copy()
        stopped: list[int | None] = [None] * N_HANDS
        for hand in range(N_HANDS):
            falls = {}                       # finger -> the height its strike-shaped fall stopped at
            drops = {}                       # finger -> how far it fell over the same two frames
            for f, finger in enumerate(self._fingers[hand]):
                if finger.rebase_m:
                    # Its heights so far read against the floor it has now, as its new ones will.
                    d = finger.rebase_m
                    finger.history = deque((tj, hj - d, vj) for tj, hj, vj in finger.history)
                    finger.last_h -= d
                    finger.rebase_m = 0.0
                h = float(heights[hand, f])
                out[hand, f] = h - finger.floor_shift
                if not math.isfinite(h) or refit[hand, f]:
                    finger.raw.clear()
                if not math.isfinite(h):
                    continue
                finger.raw.append((t, h))
                if len(finger.raw) < 4:
                    continue
                # A strike's shape: two frames of fast fall, then a frame that stays put.
                (t0, h0), _, (t2, h2), (_, h3) = finger.raw
                drops[f] = h0 - h2
                if (h0 - h2 >= cfg.floor_drop_m and (h0 - h2) / (t2 - t0) >= cfg.floor_speed_mps
                        and abs(h3 - h2) <= cfg.floor_plateau_m):
                    falls[f] = min(h2, h3)
            if not falls:
                continue
            # A neighbour dragged down with a strike falls in the same frames and stops above the
            # striking finger: of one hand's falls only the lowest is a strike.
            f = min(falls, key=falls.get)
            # A strike is one finger's move: where the hand's other fingers fell with it, the
            # whole hand was lowered (to hover, or to rest), and where it stopped is no floor.
            others = [drops[g] for g in range(1, N_FINGERS) if g != f and g in drops]
            if others and float(np.median(others)) > cfg.floor_hand_drop_max * drops[f]:
                continue
            stopped[hand] = f
            finger = self._fingers[hand][f]
            finger.floor_samples.append(falls[f])          # the last floor_window are kept
            # The shift changes only in the frame after a strike's bottom: a touch-down it makes
            # then is that strike, read a frame late.
            if len(finger.floor_samples) >= cfg.floor_samples:
                finger.floor_shift = self._floor_shift(finger.floor_samples)
            if f == 0 or not cfg.floor_borrow:
                continue
            pool = self._hand_floor[hand]
            pool.append(falls[f])
            if len(pool) >= cfg.floor_samples:
                shift = self._floor_shift(pool)
                for other in self._fingers[hand][1:]:
                    if len(other.floor_samples) < cfg.floor_samples:
                        if other is not finger:
                            other.rebase_m += shift - other.floor_shift
                        other.floor_shift = shift
        return out, stopped

    def _floor_shift(self, samples) -> float:
        """The height shift (metres) that puts the median of floor samples at floor_ref_m."""
        cfg = self.cfg
        shift = float(np.median(samples)) - cfg.floor_ref_m
        return min(max(shift, -cfg.floor_lower_max_m), cfg.floor_raise_max_m)

    def _check_inputs(self, t, heights, key_index, confidence, velocities):
        if isinstance(t, bool) or not isinstance(t, (int, float, np.floating, np.integer)) or not math.isfinite(t):
            raise ValueError(f"t must be a finite number of seconds, got {t!r}")
        if t <= self._last_t:
            raise ValueError(f"t must increase from one update to the next: got {t} after {self._last_t}")
        heights = np.asarray(heights, dtype=np.float64)
        if heights.shape != (N_HANDS, N_FINGERS):
            raise ValueError(f"heights must have shape (2, 5) (hand, thumb..little), got {heights.shape}")
        key_index = np.asarray(key_index)
        if key_index.shape != (N_HANDS, N_FINGERS) or not np.issubdtype(key_index.dtype, np.integer):
            raise ValueError(f"key_index must be integers of shape (2, 5), got {key_index.dtype} {key_index.shape}")
        if np.any(key_index < -1) or np.any(key_index >= len(self.codes)):
            raise ValueError(f"key_index must be -1 or an index into the layout's {len(self.codes)} keys, "
                             f"got {key_index.tolist()}")
        confidence = np.asarray(confidence, dtype=np.float64)
        if confidence.shape != (N_HANDS,):
            raise ValueError(f"confidence must have shape (2,), got {confidence.shape}")
        confidence = np.nan_to_num(confidence, nan=0.0)
        if velocities is None:
            velocities = np.full((N_HANDS, N_FINGERS), np.nan)
        else:
            velocities = np.asarray(velocities, dtype=np.float64)
            if velocities.shape != (N_HANDS, N_FINGERS):
                raise ValueError(f"velocities must have shape (2, 5) or be None, got {velocities.shape}")
        return heights, key_index, confidence, velocities

    def _observe(self, finger: _Finger, t: float, h: float, v: float, refit: bool = False) -> str:
        """Classify one sample (lost, glitch, tracked) and keep the finger's recent heights.
        refit: the tracker restarted this finger's fit this frame (its jump is a glitch)."""
        cfg = self.cfg
        if not math.isfinite(h):
            return _LOST
        recent = math.isfinite(finger.last_h) and t - finger.last_t <= cfg.velocity_window_s + _TIME_EPS_S
        if refit or (recent and abs(h - finger.last_h) > cfg.max_height_jump_m):
            # A glitch: no state change, and no strike from a descent that did not happen. The
            # sample becomes the reference, so a real jump (tracking recovered) is accepted a
            # frame later.
            finger.history.clear()
            if refit:
                # The restarted fit is where the finger is now: a strike tracked down from it in
                # the next frames is a strike (the restart is what catches a fast finger the
                # fit lagged behind), but the jump to it is not.
                finger.history.append((t, h, math.nan))
            finger.last_h, finger.last_t = h, t
            return _GLITCH
        finger.history.append((t, h, v))
        while finger.history and t - finger.history[0][0] > cfg.velocity_window_s + _TIME_EPS_S:
            finger.history.popleft()
        finger.last_h, finger.last_t = h, t
        return _TRACKED

    def _pressing(self, fingers: list[_Finger], t: float, speeds: dict[int, float], heights: np.ndarray,
                  seen: np.ndarray, on_key: np.ndarray) -> set[int]:
        """Which of this frame's strikes of one hand press.

        speeds: {finger: its strike speed (m/s)} for the fingers whose touch-down is a strike.
        When a finger strikes, its neighbours are dragged part of the way down with it (tendons
        and skin are shared), and the fitter, seeing the striking finger's data beside them,
        puts them lower still: they reach the desk in the same frame or the next. One hand
        does not strike two keys within `sympathy_window_s` (the fastest same-hand successions
        of typists are several times that), so of the strikes in that window only the first is
        a press, and of those in one frame one over a key before one beside the keys, then the
        fastest, then the lowest, then one the camera sees. heights, seen, on_key: (5,) this
        hand's fingers. With sympathy_window_s 0 every strike presses.
        Whether the camera sees the fingertips decides only ties: overhead it is often the striking
        finger that is hidden (the strike curls it under the hand) and a dragged neighbour that
        is seen. Preferring the seen one, replayed on recorded runs at 60 wpm (15 sentences per
        camera), gave the overhead camera more misses and extra presses (CER 0.156, 0.111 and
        0.154 on three sets of sentences, against 0.142, 0.109 and 0.154) and changed nothing
        from the front.
        """
        window = self.cfg.sympathy_window_s
        if window <= 0 or not speeds:
            return set(speeds)
        if any(g.phase in _STRUCK and t - window - _TIME_EPS_S <= g.last_press_t < t - _TIME_EPS_S
               for g in fingers):
            return set()
        return {max(speeds, key=lambda f: (bool(on_key[f]), speeds[f], -heights[f], bool(seen[f])))}

    def _sat_still(self, t: float) -> np.ndarray:
        """(2, 5) bool: fingers whose tracked heights of the velocity_window_s before t (two or
        more, this frame's not yet among them) lie within refit_still_m of each other."""
        cfg = self.cfg
        out = np.zeros((N_HANDS, N_FINGERS), bool)
        if cfg.refit_still_m <= 0:
            return out
        for hand in range(N_HANDS):
            for f, finger in enumerate(self._fingers[hand]):
                hs = [hj for tj, hj, _ in finger.history if t - tj <= cfg.velocity_window_s + _TIME_EPS_S]
                if len(hs) >= 2:
                    out[hand, f] = max(hs) - min(hs) < cfg.refit_still_m
        return out

    def _strike_speed(self, finger: _Finger, t: float) -> float | None:
        """The speed (m/s, downwards) of this touch-down if it is a key press, else None (the
        hand's confidence, rest and spread were checked before)."""
        cfg = self.cfg
        if t - finger.last_press_t < cfg.debounce_s - _TIME_EPS_S:
            return None
        # A strike comes from a lift: within the window the fingertip was above the up threshold
        # (a finger hovering in the hysteresis band, or settling, never was), and it came down
        # from there fast enough. The first condition is what makes noise harmless: a finger
        # creeping down through the hysteresis band would need a noise excursion above it and
        # one below it within a few frames.
        t_now, h_now, v_now = finger.history[-1]
        lifted = [(tj, hj) for tj, hj, _ in finger.history if tj < t_now - _TIME_EPS_S and hj > cfg.up_height_m]
        if not lifted:
            return None
        given = [-vj for _, _, vj in finger.history if math.isfinite(vj)]
        if math.isfinite(v_now):
            speed = max(given)
        else:
            speed = max((hj - h_now) / (t_now - tj) for tj, hj in lifted)
        return speed if speed >= cfg.min_down_velocity_mps else None

    def _press(self, finger: _Finger, hand: int, f: int, t: float, downs: list) -> None:
        """The finger's touch-down becomes a key-down now, of the key it was decided on; with no
        key under it (off the layout) it presses nothing and is BLOCKED."""
        if finger.pending_code is None:
            finger.phase = Phase.BLOCKED
            return
        finger.phase = Phase.DOWN
        finger.code, finger.pending_code = finger.pending_code, None
        finger.down_t = t
        if finger.code in LOCK_CODES and self.cfg.lock_hold_s > 0:
            finger.unsent = True            # down once held lock_hold_s (see the DOWN transition)
            return
        downs.append((finger.code, hand, f, finger.touch_t, finger.touch_frame_t))

    def _crossing_time(self, finger: _Finger, t: float) -> float:
        """When, between its last two samples, the fingertip crossed the down threshold (linear).

        Two keys struck within one frame (fast typing, 33 ms a frame) go out in the order the
        fingers really came down, not in hand and finger order.
        """
        if len(finger.history) < 2:
            return t
        (t0, h0, _), (t1, h1, _) = finger.history[-2], finger.history[-1]
        if not h0 > h1:
            return t
        frac = (h0 - self.cfg.down_height_m) / (h0 - h1)
        return t0 + min(max(frac, 0.0), 1.0) * (t1 - t0)

    def _release(self, finger: _Finger, hand: int, f: int, t: float, ups: list) -> None:
        """Let go of the finger's key now, or when its minimum dwell is over."""
        if finger.code is None or finger.release_due is not None:
            return
        if finger.unsent:                   # a lock key lifted before it went down: nothing
            finger.code, finger.unsent = None, False
            return
        if t - finger.down_t >= self.cfg.min_dwell_s - _TIME_EPS_S:
            ups.append((finger.code, hand, f))
            finger.code = None
        else:
            finger.release_due = finger.down_t + self.cfg.min_dwell_s

    def _deliver(self, t: float, items: list[tuple[tuple, KeyEvent]]) -> list[KeyEvent]:
        """Keep keys in the order they were struck.

        items: this frame's (sort key, event), in emission order (see `_emit`). While a touch-down
        waits to be decided (AIM, CONFIRM, PENDING), later events wait behind it: otherwise a key
        struck a frame after it would be typed before it ("liquro" for "liquor"). When nothing
        waits any more, what waited goes out in the order it happened (a key-down at its
        touch-down, a key-up when it was seen), stamped with this frame's time.
        """
        if any(f.phase in _WAITING for hand in self._fingers for f in hand):
            self._outbox.extend(items)
            return []
        queued = sorted(self._outbox + items, key=lambda item: item[0])
        self._outbox = []
        return [KeyEvent(e.code, e.down, t) for _, e in queued]

    def _emit(self, t: float, ups: list, downs: list) -> list[tuple[tuple, KeyEvent]]:
        """Order the frame's transitions and turn them into (sort key, event), counting fingers
        per key. Within a frame releases come before presses, modifiers last among releases and
        first among presses, presses in the order their fingers crossed the threshold. The sort
        key puts a key-down at the frame of its touch-down, even when it was decided later
        (AIM, CONFIRM, PENDING): (frame time, 0 = release | 1 = press, then the order within)."""
        events = []
        for code, _, _ in sorted(ups, key=lambda u: (u[0] in MODIFIER_CODES, u[1], u[2])):
            count = self._held.get(code, 0) - 1
            if count <= 0:
                self._held.pop(code, None)
                events.append(((t, 0, len(events)), KeyEvent(code, False, t)))
            else:
                self._held[code] = count
        for code, hand, f, touch, frame_t in sorted(downs, key=lambda d: (d[0] not in MODIFIER_CODES, d[3], d[1], d[2])):
            count = self._held.get(code, 0)
            self._held[code] = count + 1
            if count == 0:
                key = (frame_t, 1, code not in MODIFIER_CODES, touch, hand, f)
                events.append((key, KeyEvent(code, True, t)))
        return events
