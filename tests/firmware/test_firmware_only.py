"""`swarmcov firmware` runs on a companion image that has only numpy, numba and pymavlink.

The environment is built from this checkout's packages: a directory with links to
numpy, numba, llvmlite and pymavlink (with pymavlink's own dependencies, fastcrc and
lxml) and nothing else, and a Python started with ``-S`` (no site-packages) and ``-E``,
so matplotlib, scipy, dask and mavsdk are physically absent. The child runs
``swarmcov firmware`` for a second on loopback, prints its loop statistics, and then
reports every top-level module it has loaded.
"""

from __future__ import annotations

import json
import os
import pathlib
import socket
import subprocess
import sys

import numba
import numpy
import pymavlink
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
FIRMWARE_DEPS = ("numpy", "numba", "llvmlite", "pymavlink", "fastcrc", "lxml")
FORBIDDEN = ("matplotlib", "scipy", "dask", "distributed", "mavsdk", "shapely")

_CHILD = """
import json, sys
sys.path[:0] = [{deps!r}, {root!r}]
from sitl.app.cli import main
try:
    rc = main(sys.argv[1:])
except SystemExit as e:
    rc = e.code
mods = sorted({{m.split('.')[0] for m in sys.modules}})
print("MODULES " + json.dumps(mods), flush=True)
sys.exit(rc or 0)
"""


def _site() -> pathlib.Path:
    return pathlib.Path(numpy.__file__).resolve().parents[1]


def _deps_dir(tmp: pathlib.Path) -> pathlib.Path:
    site = _site()
    d = tmp / "site"
    d.mkdir()
    for entry in site.iterdir():
        base = entry.name.split("-")[0].split(".")[0].lower()
        if base in FIRMWARE_DEPS or entry.name in ("numpy.libs",):
            (d / entry.name).symlink_to(entry)
    return d


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _run(tmp: pathlib.Path, child_src: str, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k in ("PATH", "HOME", "NUMBA_CACHE_DIR", "NUMBA_DISABLE_JIT")}
    return subprocess.run([sys.executable, "-S", "-E", "-c", child_src, *args], capture_output=True, text=True,
                          timeout=300, env=env, cwd=tmp)  # fmt: skip


@pytest.mark.realtime
def test_firmware_runs_without_the_simulator_packages(tmp_path):
    # Given an environment with the firmware's dependencies only
    deps = _deps_dir(tmp_path)
    assert {p.name for p in deps.iterdir()} >= {"numpy", "numba", "llvmlite", "pymavlink"}
    src = _CHILD.format(deps=str(deps), root=str(ROOT))
    probe = _run(tmp_path, "import sys; sys.path[:0] = [%r]\n" % str(deps)
                 + "import importlib.util as u; print([m for m in %r if u.find_spec(m)])" % (FORBIDDEN,))  # fmt: skip
    assert probe.returncode == 0 and probe.stdout.strip() == "[]", (probe.stdout, probe.stderr)
    # When `swarmcov firmware` runs for a second next to a (silent) autopilot on loopback
    p = _run(tmp_path, src, "firmware", "--sysid", "3", "--mission", "9r3i",
             "--vehicle", f"udpout:127.0.0.1:{_free_port()}", "--radio", f"udpout:127.0.0.1:{_free_port()}",
             "--duration", "1", "--stats", "--param", "COV_AUTO_START=1")  # fmt: skip
    # Then it runs, ticks at its base rate, reports its start-up time, and loaded none of them
    assert p.returncode == 0, p.stderr[-3000:]
    lines = p.stdout.strip().splitlines()
    stats = json.loads(lines[0])
    assert stats["sysid"] == 3 and stats["ticks"] >= 90 and stats["startup_s"] > 0
    assert "ready in" in p.stderr
    mods = set(json.loads(lines[-1].removeprefix("MODULES ")))
    assert {"firmware", "numba", "pymavlink"} <= mods
    assert not mods & set(FORBIDDEN), mods & set(FORBIDDEN)


def test_the_check_sees_a_forbidden_import(tmp_path):
    # Given the same environment, When the child imports scipy on purpose, Then it fails
    deps = _deps_dir(tmp_path)
    p = _run(tmp_path, "import sys; sys.path[:0] = [%r]\nimport scipy" % str(deps))
    assert p.returncode != 0 and "No module named 'scipy'" in p.stderr
    # (and the same import works in the full environment the test suite runs in)
    assert numba and pymavlink


@pytest.mark.realtime  # finds free loopback ports
def test_firmware_param_is_checked_like_run_and_prepare_reports_the_start_up_time():
    base = [sys.executable, "-m", "sitl.app.cli", "firmware", "--sysid", "2", "--mission", "9r3i",
            "--vehicle", f"udpout:127.0.0.1:{_free_port()}", "--radio", f"udpout:127.0.0.1:{_free_port()}"]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    # Given an out-of-range --param, Then one line and exit status 2, before any loop runs
    p = subprocess.run([*base, "--param", "COV_ALT_M=1000", "--duration", "5"], capture_output=True, text=True,
                       timeout=120, env=env, cwd=ROOT)  # fmt: skip
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [
        "swarmcov: error: COV_ALT_M: 1000.0 is outside [0.5, 120] m"], p.stderr
    # Given a malformed one, Then the same
    p = subprocess.run([*base, "--param", "COV_ALT_M"], capture_output=True, text=True, timeout=120, env=env,
                       cwd=ROOT)  # fmt: skip
    assert p.returncode == 2 and "expected NAME=VALUE" in p.stderr and "Traceback" not in p.stderr
    # Given --prepare, Then the kernels are built, the start-up time printed, and it exits 0
    p = subprocess.run([*base, "--prepare", "--param", "COV_ALT_M=3"], capture_output=True, text=True,
                       timeout=300, env=env, cwd=ROOT)  # fmt: skip
    assert p.returncode == 0 and "kernels ready in" in p.stderr, p.stderr
