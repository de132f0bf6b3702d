"""Depth sources: replay of a sequence file, OpenNI2 and RealSense cameras, the virtual typist.

`open_source(spec)` picks one ("replay:FILE", "openni2", "realsense", "synthetic"); the
camera SDKs are imported only when their source is opened.
"""
from .base import CameraSettings, Source, SourceBase, open_source, opened_source
from .errors import SourceDisconnected, SourceError

__all__ = ["CameraSettings", "Source", "SourceBase", "SourceDisconnected", "SourceError", "open_source",
           "opened_source"]
