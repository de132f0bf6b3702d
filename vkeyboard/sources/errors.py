"""Errors a depth source raises; the daemon and the CLI tell them apart."""
from __future__ import annotations

from ..errors import UserError


class SourceError(UserError):
    """A source cannot start or go on: one line naming the device or file and what to do."""


class SourceDisconnected(SourceError):
    """A running source lost its device or stalled; the daemon releases all keys and reconnects."""
