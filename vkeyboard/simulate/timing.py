"""The keystroke schedule: which finger strikes which key when, from a text and a typing speed.

Timing follows real typists (Dhakal et al., CHI 2018, 136M keystrokes: median interval between
presses about 126-187 ms, median hold about 64-101 ms): intervals are log-normal around the mean
that the words-per-minute setting gives (one word = 5 characters), slower when the same finger
strikes twice, a little faster when the hands alternate, with occasional pauses between words.
Capitals and shifted symbols: the little finger of the OTHER hand presses its shift key before
the character and releases it after, holding it across a run of shifted characters.

Every key-down lies on a frame time (the frame where the pad touches the plane), so that the
sampled frames always see the contact; key-ups are continuous times.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..layout import Key, Layout


@dataclass(frozen=True)
class TimingSettings:
    """Figures of the schedule (seconds unless stated).

    interval_sigma: log-normal sigma of the interval between presses.
    hold_median_s, hold_sigma, hold_min_s, hold_max_s: the key hold (down to up) distribution.
    same_finger_factor: intervals are this much longer when one finger strikes twice.
    same_finger_gap_s: a finger lifts for at least this long between two of its strokes.
    alternate_hand_factor: intervals when the other hand strikes next.
    word_pause_probability, word_pause_s: an extra pause (uniform range) after a space.
    min_interval_s: no two presses closer than this.
    shift_lead_s, shift_lag_s: shift goes down this long (uniform range) before the character
        and up this long after the character's release.
    shift_release_margin_s: shift is up at least this long before the next unshifted press.
    shift_merge_gap_s: shifted characters on the same shift key closer than this share one hold.
    """

    interval_sigma: float = 0.35
    hold_median_s: float = 0.082
    hold_sigma: float = 0.15
    hold_min_s: float = 0.055
    hold_max_s: float = 0.13
    same_finger_factor: float = 1.35
    same_finger_gap_s: float = 0.07
    alternate_hand_factor: float = 0.9
    word_pause_probability: float = 0.1
    word_pause_s: tuple[float, float] = (0.15, 0.45)
    min_interval_s: float = 0.06
    shift_lead_s: tuple[float, float] = (0.07, 0.13)
    shift_lag_s: tuple[float, float] = (0.02, 0.06)
    shift_release_margin_s: float = 0.02
    shift_merge_gap_s: float = 0.3


@dataclass
class Stroke:
    """One key press by one finger.

    key: the layout Key. hand: "left" | "right"; finger: "thumb" .. "little".
    down_t, up_t: seconds (down_t on a frame time). char_index: index into the text of the
    character this press types, or -1 for a shift press. landing_xy: (2,) metres, layout frame,
    where the pad lands on the key (filled in by the motion planner).
    """

    key: Key
    hand: str
    finger: str
    down_t: float
    up_t: float
    char_index: int
    landing_xy: np.ndarray | None = field(default=None, repr=False)

    def event(self) -> dict:
        """The gt_events entry of this press."""
        # Not rounded: down_t is exactly the frame time k / fps of the touching frame.
        return {"key": self.key.code, "down_t": float(self.down_t), "up_t": float(self.up_t),
                "hand": self.hand, "finger": self.finger}


def check_text(text: str, layout: Layout) -> None:
    """ValueError naming `text` and the first character the layout cannot type."""
    if not isinstance(text, str) or not text:
        raise ValueError("text must be a non-empty string")
    for i, ch in enumerate(text):
        if not layout.can_type(ch):
            raise ValueError(f"text: character {ch!r} at position {i} cannot be typed on layout "
                             f"{layout.name!r}")


def _snap_up(t: float, fps: float) -> float:
    """The first frame time at or after t."""
    return math.ceil(t * fps - 1e-6) / fps      # the same float as timestamps[k] = k / fps


def schedule(text: str, layout: Layout, wpm: float, rng: np.random.Generator, start_t: float,
             fps: float, settings: TimingSettings = TimingSettings()) -> list[Stroke]:
    """Every press that types `text`, in time order of key-down.

    text: the characters to type; layout: where they are; wpm: words (5 characters) per minute;
    rng: the schedule's random stream; start_t: the first press's earliest time, seconds;
    fps: the frame rate (key-downs land on frame times k / fps).
    Returns the strokes (character presses and shift presses), sorted by down_t.
    """
    check_text(text, layout)
    if not (isinstance(wpm, (int, float)) and 5 <= wpm <= 200):
        raise ValueError(f"wpm must be a number of words per minute within 5..200, got {wpm!r}")
    s = settings
    mean_interval = 60.0 / (5.0 * wpm)
    median_interval = mean_interval / math.exp(0.5 * s.interval_sigma ** 2)
    strokes: list[Stroke] = []
    free_at: dict[tuple[str, str], float] = {}       # (hand, finger) -> earliest next down
    open_shift: Stroke | None = None                 # a shift press still held
    prev: Stroke | None = None
    for i, ch in enumerate(text):
        key, needs_shift = layout.keys_for_char(ch)[0]
        hand, finger = layout.finger_for(key.code)
        if finger == "thumb" and key.code == "KEY_SPACE" and prev is not None:
            # Either thumb rests on the space bar: use the one of the hand that did not type last.
            hand = "left" if prev.hand == "right" else "right"
        # 1. The interval since the previous press.
        if prev is None:
            earliest = start_t
        else:
            interval = median_interval * math.exp(s.interval_sigma * rng.standard_normal())
            if (prev.hand, prev.finger) == (hand, finger):
                interval *= s.same_finger_factor
            elif prev.hand != hand:
                interval *= s.alternate_hand_factor
            if prev.key.code == "KEY_SPACE" and rng.random() < s.word_pause_probability:
                interval += rng.uniform(*s.word_pause_s)
            earliest = prev.down_t + max(interval, s.min_interval_s)
        earliest = max(earliest, free_at.get((hand, finger), -math.inf))
        shift_key = layout.shift_key_for(key.code) if needs_shift else None
        # 2. Release a held shift this character must not see (or whose finger it needs).
        if open_shift is not None:
            keep = (shift_key is not None and shift_key.code == open_shift.key.code
                    and earliest - prev.up_t < s.shift_merge_gap_s)
            if not keep:
                # Up after the shifted character's release, or earlier (typists let go of shift
                # while the key is still down) when the next press comes quickly.
                up = min(prev.up_t + rng.uniform(*s.shift_lag_s), earliest - s.shift_release_margin_s)
                up = max(up, prev.down_t + s.hold_min_s / 2)
                earliest = max(earliest, up + s.shift_release_margin_s)
                if (open_shift.hand, open_shift.finger) == (hand, finger):
                    earliest = max(earliest, up + s.same_finger_gap_s)
                open_shift.up_t = up
                free_at[(open_shift.hand, open_shift.finger)] = up + s.same_finger_gap_s
                open_shift = None
        # 3. Press a new shift first if needed.
        if shift_key is not None and open_shift is None:
            s_hand, s_finger = layout.finger_for(shift_key.code)
            lead = rng.uniform(*s.shift_lead_s)
            shift_down = max(earliest - lead, free_at.get((s_hand, s_finger), -math.inf),
                             (prev.down_t + s.min_interval_s / 2) if prev is not None else start_t)
            shift_down = _snap_up(shift_down, fps)
            earliest = max(earliest, shift_down + s.shift_lead_s[0])
            open_shift = Stroke(shift_key, s_hand, s_finger, shift_down, math.inf, -1)
            strokes.append(open_shift)
        # 4. The character's press.
        down = _snap_up(earliest, fps)
        hold = s.hold_median_s * math.exp(s.hold_sigma * rng.standard_normal())
        hold = float(np.clip(hold, s.hold_min_s, s.hold_max_s))
        stroke = Stroke(key, hand, finger, down, down + hold, i)
        strokes.append(stroke)
        free_at[(hand, finger)] = stroke.up_t + s.same_finger_gap_s
        prev = stroke
    if open_shift is not None:
        open_shift.up_t = prev.up_t + rng.uniform(*s.shift_lag_s)
    strokes.sort(key=lambda st: (st.down_t, st.char_index))
    return strokes
