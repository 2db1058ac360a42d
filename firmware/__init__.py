"""One robot's onboard program (see docs/architecture.md).

Compiled kernels are cached (numba ``cache=True``), but numba keys a cache entry
on the calling function's own file only: a control step compiled against an old
version of a law in another file would be reused. The cache therefore lives in a
directory named after a hash of every firmware source file and of the generated
dialect module, so any change to the firmware or the dialect starts a clean cache.
Set ``NUMBA_CACHE_DIR`` to choose the place yourself.
"""

from __future__ import annotations

import hashlib
import os
import pathlib

import numba

_HERE = pathlib.Path(__file__).resolve().parent


def _source_hash() -> str:
    h = hashlib.sha256(numba.__version__.encode())
    # The comms kernel compiles the generated dialect's field offsets in as constants.
    for p in [*sorted(_HERE.glob("*.py")), _HERE.parent / "protocol" / "mavlink_swarmcov.py"]:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


if not os.environ.get("NUMBA_CACHE_DIR"):
    numba.config.CACHE_DIR = str(_HERE / "__pycache__" / f"numba-{_source_hash()}")
