"""`vkeyboard pause`, `vkeyboard resume`, `vkeyboard status`: talk to the running daemon.

All three go through the control socket (vkeyboard.control); only the user the daemon
runs as, or root, may use it. A daemon that is not running is a one-line error, exit 2.
"""
from __future__ import annotations

import argparse
import json

from ..control import client_command

_HELP = {
    "pause": "stop typing: release all keys, emit nothing until resume",
    "resume": "start typing again after a pause",
    "status": "show whether vkeyboard is running, paused, its fps and frame counters",
}


def register(subparsers: argparse._SubParsersAction) -> None:
    for name in ("pause", "resume", "status"):
        parser = subparsers.add_parser(name, help=_HELP[name], description=_HELP[name])
        parser.add_argument("--socket", metavar="PATH", default=None,
                            help="control socket (default: $XDG_RUNTIME_DIR/vkeyboard/control.sock, "
                                 "else /run/vkeyboard/control.sock)")
        if name == "status":
            parser.add_argument("--json", action="store_true", help="print the daemon's JSON reply")
        parser.set_defaults(func=run, control_command=name)


def format_status(reply: dict) -> str:
    """The human-readable lines for a status reply."""
    state = "paused (nothing is typed)" if reply.get("paused") else "typing"
    return "\n".join([
        f"vkeyboard: running, {state}",
        f"source: {reply.get('source')}, tracking: {reply.get('tracking')}, fps: {reply.get('fps')}",
        "frames: {frames}, processed: {processed}, dropped: {dropped}, corrupt: {corrupt}, "
        "errors: {errors}, reconnects: {reconnects}".format(
            **{k: reply.get(k, 0) for k in
               ("frames", "processed", "dropped", "corrupt", "errors", "reconnects")}),
    ])


def run(args: argparse.Namespace) -> int:
    command = args.control_command
    reply = client_command(command, args.socket)
    if command == "status":
        print(json.dumps(reply, sort_keys=True) if args.json else format_status(reply))
    elif command == "pause":
        note = "" if reply.get("applied", True) else " (requested; the frame loop has not confirmed yet)"
        print(f"vkeyboard paused: all keys released, nothing is typed until `vkeyboard resume`{note}")
    else:
        print("vkeyboard resumed")
    return 0
