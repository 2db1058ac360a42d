"""pymavlink's own tools on a swarm's tlog, with and without the swarmcov dialect loaded.

Without it (their default dialects, ``all`` and ``ardupilotmega``) the coverage messages
are unknown ids: skipped, never a CRC error, and, coming from their own component with
their own sequence, never counted as loss. With it (``swarmcov dialect install``, then
``--dialect swarmcov`` or ``MAVLINK_DIALECT=swarmcov``) they decode with every field.
"""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys

import pymavlink
import pytest

from protocol import dialect_install
from sitl.sim.lockstep import Simulation
from sitl.sim.world import RunOptions
from sitl.sim.scenario import load
from tests.netutil import env

TOOLS = pathlib.Path(pymavlink.__file__).parent / "tools"


@pytest.fixture(scope="module")
def tlog(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    Simulation(load("5r1i"), RunOptions(duration_s=2.0, out_dir=out)).run()
    return out / "telemetry.tlog"


@pytest.fixture(scope="module")
def installed():
    had = all(f.exists() for f in dialect_install.installed_files())
    files = dialect_install.install()
    yield files
    if not had:
        dialect_install.uninstall()


def _tool(name: str, *args: str, extra_env: dict | None = None) -> str:
    p = subprocess.run([sys.executable, str(TOOLS / name), *args], capture_output=True, text=True, timeout=120,
                       env={**env(), **(extra_env or {})})  # fmt: skip
    assert p.returncode == 0, p.stderr[-500:]
    return p.stdout


@pytest.mark.parametrize("dialect", [None, "all", "ardupilotmega", "common"])
def test_without_the_dialect_coverage_frames_are_skipped_with_no_crc_error_and_no_loss(tlog, dialect):
    args = [] if dialect is None else ["--dialect", dialect]
    dump = _tool("mavlogdump.py", *args, str(tlog))
    assert "BAD_DATA" not in dump and "UNKNOWN_59000" in dump  # COVERAGE_STATE, not understood, not an error
    assert dump.count("LOCAL_POSITION_NED") == 5 * 2 * 20
    loss = _tool("mavloss.py", *args, str(tlog))
    assert re.search(r"Total: \d+ packets, 0 lost 0.0%", loss), loss[-300:]


def test_install_puts_the_xml_and_modules_where_pymavlink_looks(installed):
    root = dialect_install.pymavlink_dir() / "dialects"
    assert sorted(installed) == sorted(dialect_install.installed_files())
    assert {p.relative_to(root).as_posix() for p in installed} == {
        "v20/swarmcov.xml", "v20/swarmcov.py", "v10/swarmcov.xml", "v10/swarmcov.py"}  # fmt: skip
    # a fresh Python loads it by name, as MAVProxy's and mavlogdump's --dialect do
    code = ("from pymavlink import mavutil; mavutil.set_dialect('swarmcov'); "
            "print(mavutil.mavlink.MAVLINK_MSG_ID_COVERAGE_STATE)")  # fmt: skip
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       env={**env(), "MAVLINK20": "1"})  # fmt: skip
    assert p.returncode == 0 and p.stdout.strip() == "59000", p.stderr[-300:]


def test_with_the_dialect_mavlogdump_and_mavloss_read_every_coverage_field(tlog, installed):
    dump = _tool("mavlogdump.py", "--dialect", "swarmcov", "--types", "COVERAGE_STATE,COVERAGE_TIMING", str(tlog))
    states = [ln for ln in dump.splitlines() if "COVERAGE_STATE {" in ln]
    assert len(states) == 5 * 2 * 10 and dump.count("COVERAGE_TIMING {") == 5 * 2
    for field in ("error", "mass", "centroid_x", "centroid_y", "controller", "neighbours", "flags"):
        assert f"{field} :" in states[-1], field
    assert states[0].startswith("2025-01-01")  # Unix-epoch stamps from the lockstep epoch
    loss = _tool("mavloss.py", "--dialect", "swarmcov", str(tlog))
    assert re.search(r"Total: \d+ packets, 0 lost 0.0%", loss)


def test_a_pymavlink_script_reads_the_dialect_through_mavlink_dialect(tlog, installed):
    code = ("from pymavlink import mavutil\n"
            f"m = mavutil.mavlink_connection({str(tlog)!r})\n"
            "n = 0\n"
            "while (msg := m.recv_match(type='COVERAGE_STATE')) is not None:\n"
            "    n += msg.mass > 0\n"
            "print(n)\n")  # fmt: skip
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       env={**env(), "MAVLINK_DIALECT": "swarmcov", "MAVLINK20": "1"})  # fmt: skip
    assert p.returncode == 0 and int(p.stdout) == 5 * 2 * 10, p.stderr[-300:]


def test_dialect_path_lists_the_files_and_a_bad_target_is_one_line(tmp_path):
    ok = subprocess.run([sys.executable, "-m", "sitl.app.cli", "dialect", "path"], capture_output=True, text=True,
                        timeout=60, env=env())  # fmt: skip
    assert ok.returncode == 0
    assert [pathlib.Path(ln) for ln in ok.stdout.split()] == dialect_install.installed_files()
    bad = subprocess.run([sys.executable, "-m", "sitl.app.cli", "dialect", "install", "--pymavlink", str(tmp_path)],
                         capture_output=True, text=True, timeout=60, env=env())  # fmt: skip
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.strip().count("\n") == 0 and bad.stderr.startswith("swarmcov: error:")
    assert not any(os.scandir(tmp_path))  # nothing written
