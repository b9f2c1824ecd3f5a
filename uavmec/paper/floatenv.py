"""The floating-point environment a job ran in: what decides the last bits of its results.

numpy and torch pick their vector kernels at run time from the CPU (numpy's dispatch targets, torch's CPU
capability), and OpenBLAS and oneDNN pick theirs too; the same code on an AVX2 and an AVX-512 machine then
differs in the last bits (a sum's order, a fused multiply-add). The job store records this with every
result and says when one output directory mixes results of different environments.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

import numpy as np

from core import PORTABLE_FLOAT_ENV

KNOBS = ("UAVMEC_PORTABLE_FLOATS", *PORTABLE_FLOAT_ENV)
"""environment variables that restrict those choices (core/__init__.py; set ones are recorded)."""

_ENV: dict[str, Any] | None = None


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def numpy_dispatch() -> list[str]:
    """numpy's dispatch targets enabled in this process (compiled in, supported by the CPU, not disabled)."""
    from numpy._core import _multiarray_umath as umath  # type: ignore[attr-defined]

    feats: dict[str, bool] = umath.__cpu_features__
    return [f for f in umath.__cpu_dispatch__ if feats.get(f)]


def torch_capability() -> str:
    import torch

    cap: str = torch.backends.cpu.get_cpu_capability()
    return cap


def float_environment() -> dict[str, Any]:
    """This process's float environment (cached: it is fixed when numpy and torch load)."""
    global _ENV
    if _ENV is None:
        import torch

        _ENV = {"cpu": cpu_model(), "numpy": np.__version__, "numpy_dispatch": numpy_dispatch(),
                "torch": torch.__version__, "torch_cpu": torch_capability(),
                "knobs": {k: os.environ[k] for k in KNOBS if k in os.environ}}
    return dict(_ENV)


def describe(env: dict[str, Any] | None) -> str:
    """One line for a report or the console."""
    if env is None:
        return "not recorded"
    knobs = ", ".join(f"{k}={v}" for k, v in env.get("knobs", {}).items()) or "none"
    return (f"{env['cpu']}; numpy {env['numpy']} dispatch {'+'.join(env['numpy_dispatch']) or 'baseline only'}; "
            f"torch {env['torch']} CPU capability {env['torch_cpu']}; knobs: {knobs}")
