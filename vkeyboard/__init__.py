"""vkeyboard: a depth camera as a keyboard (the application around handfit)."""

__version__ = "0.1.0"
