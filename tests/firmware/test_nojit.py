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
    from sitl.sim.lockstep import Simulation
    from sitl.sim.world import RunOptions
    from sitl.sim.scenario import load
    out = {}
    for c in sys.argv[1:]:
        res = Simulation(load("5r1i"), RunOptions(controller=c, duration_s=0.2)).run()
        out[c] = {"E_true": [float(e) for e in res.E_true], "E_reported": [float(e) for e in res.E_reported]}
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

    # Given 5R1I for 0.2 s with each law, compiled and as plain Python
    ctls = available_controllers()
    jit, py = _run(True, ctls), _run(False, ctls)
    for c in ctls:
        # Then the two agree to rounding. Both are float32 throughout; numba's and numpy's exp,
        # sqrt and summation order may differ in the last bit. E_reported is the firmware's own
        # float32 number: measured within 1.4 float32 ulps (8.6e-8 relative); allowed 8 ulps
        # (2^-20 ~ 9.5e-7). E_true is the ground station's float64 geometry on the true
        # positions, which the closed loop keeps within a fraction of a float32 ulp of each
        # other: measured 3.1e-9 relative; allowed 1e-7. The old rel=1e-3 let a law differ
        # by 0.1 % between the two builds.
        assert py[c]["E_reported"] == pytest.approx(jit[c]["E_reported"], rel=2.0**-20, abs=1e-9), c
        assert py[c]["E_true"] == pytest.approx(jit[c]["E_true"], rel=1e-7, abs=1e-12), c
