"""core: the model's pure mathematics (numpy and scipy only; no transport, no torch, no files but TOML).

Everything else builds on it: `protocol` (messages), `runtime` (Zenoh plumbing), the process shells
`twin`, `agents` and `cloud`, and the application `uavmec`. The model it implements is stated
equation by equation in docs/MODEL.md.
"""

import os as _os

# One BLAS thread per process unless the user says otherwise: services run many processes on few
# cores, and the acting network's matrix products must not depend on how BLAS splits them.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

# Floating-point results depend on the SIMD kernels numpy and torch pick for the CPU: an AVX-512 machine
# and an AVX2 one agree only to the last bits, and a learning run then diverges. UAVMEC_PORTABLE_FLOATS=1
# makes every x86-64 machine with AVX2 take the same (AVX2) kernels, so fixed-seed runs are bit-identical
# across machines; the test suite sets it, so its pinned hashes hold on any CI machine. It must be set
# before numpy is imported, as here (core is the first package every entry point imports).
PORTABLE_FLOAT_ENV = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    "ATEN_CPU_CAPABILITY": "avx2",
    "OPENBLAS_CORETYPE": "Haswell",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",
}
if _os.environ.get("UAVMEC_PORTABLE_FLOATS") == "1":
    for _var, _value in PORTABLE_FLOAT_ENV.items():
        _os.environ.setdefault(_var, _value)

__version__ = "0.1.0"
