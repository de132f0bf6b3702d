"""vkeyboard: a depth camera as a keyboard (the application around handfit)."""

import os

# The fitter works on small matrices (hundreds by 31); OpenBLAS threads only add hand-off cost
# there, and on a 2-core machine they fight the other hand's fit and the camera for the CPU
# (measured: 42 ms vs 87 ms for one 6-step fit). Set before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
