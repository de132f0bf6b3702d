"""`vkeyboard run`: the keyboard service (source -> pipeline -> sink, frame by frame)."""
from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the keyboard: type what the hands strike (the service)",
                       description="Read depth frames, track the hands, detect key presses and type them. "
                                   "Configuration: /etc/vkeyboard/config.yaml, then $XDG_CONFIG_HOME/vkeyboard/"
                                   "config.yaml, then --config FILE, then these flags.")
    p.add_argument("--source", help="synthetic | replay:FILE | openni2 | realsense (default: from the config)")
    p.add_argument("--sink", help="uinput | stdout | record:FILE (default: from the config, else uinput)")
    p.add_argument("--config", help="a configuration file (YAML) on top of the system and user ones")
    p.add_argument("--fast", action="store_true", default=None,
                   help="do not pace a replay to its timestamps; process every frame")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..service import run as run_service

    overrides = {"source.spec": args.source, "sink.spec": args.sink, "source.fast": args.fast}
    return run_service(args.config, overrides)
