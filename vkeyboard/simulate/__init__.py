"""The virtual typist: synthetic structured-light typing sequences with ground truth.

Two hands (the handfit model, a seeded hand shape per sequence) touch-type a text on a layout
lying on a desk, seen by a depth camera (`top` or `front` preset), rendered with the
structured-light noise model. Modules, one concept each:

- timing.py   the keystroke schedule from text and words per minute (and the shift holds)
- cameras.py  the camera presets and the desk frame
- scene.py    desk plane, layout placement, ground-truth transforms
- motion.py   home posture, palm path, per-finger strike chains, coupling
- idle.py     hovering, resting, leaving and entering segments
- ik.py       fingertip inverse kinematics on the model's Jacobian
- typist.py   all of it into frames and ground truth (`VirtualTypist`)
- source.py   the same as a depth source (`SyntheticSource`)
"""
from .source import GroundTruth, SyntheticSource
from .typist import DEFAULT_TEXT, TypistSettings, VirtualTypist

__all__ = ["DEFAULT_TEXT", "GroundTruth", "SyntheticSource", "TypistSettings", "VirtualTypist"]
