"""uavmec: digital twin of a UAV mobile-edge IoT data-processing network (the application layer).

The engine, the CLI, the launcher, recording and the paper reproduction live here; they compose the
services (`twin`, `agents`, `cloud`) on top of `runtime`, `protocol` and the pure `core`.
"""

from core import __version__  # also sets one BLAS thread per process (core/__init__.py)

__all__ = ["__version__"]
