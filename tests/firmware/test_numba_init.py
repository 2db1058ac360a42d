"""init_numba: numba's CPU target ready without importing scipy.linalg, BLAS still usable."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent.parent

_PROBE = """
import json, sys
import numba.np  # noqa: F401 - numba itself, without its registries
import firmware
{init}
from numba.core.registry import cpu_target
cpu_target.target_context.refresh()  # what numba's first cached-kernel load does
import numba.np.arraymath as am
state = {{"scipy_linalg": "scipy.linalg" in sys.modules, "blas": am._HAVE_BLAS,
          "placeholder": firmware.BLAS_PROBE in sys.modules}}
import numba, numpy as np
@numba.njit
def dot(a, b):
    return np.dot(a, b)
state["dot"] = float(dot(np.arange(3.0), np.arange(3.0)))
print(json.dumps(state))
"""


def _probe(init: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    out = subprocess.run([sys.executable, "-c", _PROBE.format(init=init)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300, check=False)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_init_numba_loads_the_registries_without_scipy_linalg_and_blas_stays_usable() -> None:
    # Given a fresh process without init_numba (the negative control: the probe sees the import)
    plain = _probe("")
    assert plain["scipy_linalg"] is True
    # When init_numba runs before numba's registries load
    state = _probe("firmware.init_numba()")
    # Then scipy.linalg was not imported for them, numba records BLAS as the plain process
    # does, the placeholder is gone, and a kernel calling BLAS compiles and is right
    assert state["scipy_linalg"] is False
    assert state["blas"] is plain["blas"] is True
    assert state["placeholder"] is False
    assert state["dot"] == plain["dot"] == 5.0
