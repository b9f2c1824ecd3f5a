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

__version__ = "0.1.0"
