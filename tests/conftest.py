"""Suite-wide set-up: the portable floating-point kernels (core/__init__.py), so the pinned hashes of
fixed-seed runs hold on any CI machine, AVX2 or AVX-512. Services the tests spawn inherit the setting."""

import os
import signal
import sys
from collections.abc import Iterator

import pytest  # pytest imports no numpy: the check below still holds

if "numpy" in sys.modules and os.environ.get("UAVMEC_PORTABLE_FLOATS") != "1":
    raise RuntimeError("numpy was imported before tests/conftest.py could set UAVMEC_PORTABLE_FLOATS=1; "
                       "run the suite with UAVMEC_PORTABLE_FLOATS=1 in the environment")
os.environ["UAVMEC_PORTABLE_FLOATS"] = "1"
import core  # noqa: F401  (applies the setting before anything imports numpy)

# A shell starts a background job (`cmd &`, no job control) with SIGINT ignored, and an ignored signal stays
# ignored across exec: every service the tests spawn would then ignore the Ctrl-C the signal tests send it.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(autouse=True)
def _signal_handlers_as_they_were() -> Iterator[None]:
    """A test must not leave its SIGINT/SIGTERM handlers to later ones: every child forked later inherits
    them. ray.init() installs a SIGTERM handler that ray.shutdown() keeps, and with it the engine's forked
    allocation child outlived its close (tests/unit/test_edge_lane.py, after tests/test_paper_ray.py)."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        if handler is not None and signal.getsignal(sig) is not handler:
            signal.signal(sig, handler)
