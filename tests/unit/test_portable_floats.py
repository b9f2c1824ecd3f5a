"""UAVMEC_PORTABLE_FLOATS=1 (core/__init__.py) makes numpy and torch take their AVX2 kernels, so that
fixed-seed runs, and the hashes pinned in this suite, are bit-identical on AVX2 and AVX-512 machines."""

import subprocess
import sys

import pytest
import torch
from numpy._core import _multiarray_umath as umath

from core import PORTABLE_FLOAT_ENV


def test_the_suite_runs_on_the_portable_kernels() -> None:
    assert not umath.__cpu_features__.get("X86_V4", False)
    assert not umath.__cpu_features__.get("AVX512_ICL", False)
    assert torch.backends.cpu.get_cpu_capability() in ("AVX2", "DEFAULT", "NO AVX")


@pytest.mark.skipif(sys.platform != "linux", reason="x86-64 Linux kernels")
def test_a_fresh_process_takes_the_setting_from_core() -> None:
    code = ("import os; os.environ['UAVMEC_PORTABLE_FLOATS'] = '1'; import core, os; "
            "print(all(os.environ[k] == v for k, v in core.PORTABLE_FLOAT_ENV.items()))")
    env = {k: v for k, v in __import__("os").environ.items() if k not in PORTABLE_FLOAT_ENV}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"

