"""Suite-wide set-up: the portable floating-point kernels (core/__init__.py), so the pinned hashes of
fixed-seed runs hold on any CI machine, AVX2 or AVX-512. Services the tests spawn inherit the setting."""

import os
import sys

if "numpy" in sys.modules and os.environ.get("UAVMEC_PORTABLE_FLOATS") != "1":
    raise RuntimeError("numpy was imported before tests/conftest.py could set UAVMEC_PORTABLE_FLOATS=1; "
                       "run the suite with UAVMEC_PORTABLE_FLOATS=1 in the environment")
os.environ["UAVMEC_PORTABLE_FLOATS"] = "1"
import core  # noqa: F401  (applies the setting before anything imports numpy)
