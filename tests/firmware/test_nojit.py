"""The firmware is plain Python under NUMBA_DISABLE_JIT=1 and gives the same answers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

_SCRIPT = textwrap.dedent(
    """
    import json, sys
    from sitl.lockstep import RunOptions, Simulation
    from sitl.scenario import load
    out = {}
    for c in sys.argv[1:]:
        res = Simulation(load("5r1i"), RunOptions(controller=c, duration_s=0.2)).run()
        out[c] = [float(e) for e in res.E_true] + [float(e) for e in res.E_reported]
    print(json.dumps(out))
    """
)


def _run(jit: bool, controllers: list[str]) -> dict:
    env = dict(os.environ)
    env.pop("NUMBA_DISABLE_JIT", None)
    if not jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    p = subprocess.run([sys.executable, "-c", _SCRIPT, *controllers], capture_output=True, text=True,
                       env=env, timeout=600)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="compares against the JIT run")
def test_the_same_run_with_and_without_the_jit():
    from firmware.control import available_controllers

    ctls = available_controllers()
    jit, py = _run(True, ctls), _run(False, ctls)
    for c in ctls:
        # float32 either way; libm vs numpy transcendental functions may differ in the last bit
        assert py[c] == pytest.approx(jit[c], rel=1e-3, abs=1e-6), c
