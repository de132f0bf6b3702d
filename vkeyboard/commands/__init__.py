"""One module per `vkeyboard` subcommand; each defines `register(subparsers)`.

A command's `register` adds its parser and sets `func=run` where
`run(args) -> int` returns the process exit status.
"""
