"""Sinks: where key events go (uinput virtual keyboard, stdout text, JSON-lines recorder).

`open_sink(spec, layout, config)` turns a `--sink` value into a sink:

    uinput         the kernel virtual keyboard (types into any application)
    stdout         the typed text on standard output
    record:FILE    one JSON object per key transition in FILE (created or truncated)
"""
from __future__ import annotations

from .base import DEFAULT_MAX_HOLD_S, Sink
from .record import RecordSink
from .stdout import StdoutSink
from .uinput import MODIFIERS, UInputSink, UInputUnavailable, check_uinput

__all__ = [
    "Sink", "UInputSink", "StdoutSink", "RecordSink", "UInputUnavailable", "check_uinput",
    "open_sink", "parse_sink_spec", "SINK_FORMS", "MODIFIERS",
]

SINK_FORMS = "uinput, stdout, record:FILE"


def parse_sink_spec(spec: str) -> tuple[str, str | None]:
    """Split a sink spec into (kind, argument): "record:out.jsonl" -> ("record", "out.jsonl").

    ValueError naming the spec and the allowed forms for anything else.
    """
    if not isinstance(spec, str):
        raise ValueError(f"sink spec must be a string ({SINK_FORMS}), got {spec!r}")
    if spec in ("uinput", "stdout"):
        return spec, None
    kind, sep, argument = spec.partition(":")
    if kind == "record" and sep:
        if not argument:
            raise ValueError(f"sink spec {spec!r} names no file (allowed: {SINK_FORMS})")
        return kind, argument
    raise ValueError(f"unknown sink spec {spec!r} (allowed: {SINK_FORMS})")


def open_sink(spec: str, layout, config=None, *, device_factory=None, stream=None) -> Sink:
    """Open the sink `spec` names.

    layout: the active layout; uinput advertises `layout.codes` (+ `layout.modifiers` if it has
        them, + MODIFIERS), stdout uses `layout.key(code)` for characters.
    config: a SinkConfig, or a Config (its `.sink` is used), or None for the defaults;
        supplies max_hold_s.
    device_factory: for uinput only, replaces evdev.UInput (tests pass a recording fake).
    stream: for stdout only, replaces sys.stdout.
    """
    kind, argument = parse_sink_spec(spec)
    sink_config = getattr(config, "sink", config)
    max_hold_s = getattr(sink_config, "max_hold_s", DEFAULT_MAX_HOLD_S)
    if kind == "uinput":
        codes = [*getattr(layout, "codes"), *getattr(layout, "modifiers", ())]
        if device_factory is None:
            return UInputSink(codes, max_hold_s=max_hold_s)
        return UInputSink(codes, max_hold_s=max_hold_s, device_factory=device_factory)
    if kind == "stdout":
        return StdoutSink(layout, stream, max_hold_s=max_hold_s)
    return RecordSink(argument, max_hold_s=max_hold_s)
