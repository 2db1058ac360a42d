"""Helpers for the tests that use real sockets and processes (loopback only)."""

from __future__ import annotations

import os
import pathlib
import socket
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
MARK_VAR = "SWARMCOV_TEST_MARK"
# Every port offset a test uses is shifted by this (default 0), so two checkouts can run
# their network tests side by side on one machine.
PORT_SHIFT = int(os.environ.get("SWARMCOV_TEST_PORT_SHIFT", "0"))


def until(cond, timeout_s: float, step_s: float):
    """Poll ``cond`` every ``step_s`` until it returns something true or ``timeout_s`` passes;
    its last value (checked once more at the end)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(step_s)
    return cond()


def swarm_thread(swarm, duration_s: float) -> tuple[threading.Thread, dict]:
    """A daemon thread (not started) that runs ``swarm`` for ``duration_s``, and the dict it
    fills: ``"res"``, the run's result, or ``"error"``, what it raised (for the test that
    joins to report)."""
    result: dict = {}

    def run() -> None:
        try:
            result["res"] = swarm.run(duration_s)
        except BaseException as e:  # noqa: BLE001 - reported by the test that joins
            result["error"] = e

    return threading.Thread(target=run, daemon=True), result


def port_offset(base: int) -> int:
    """A test's port offset: its own ``base`` plus the machine-wide :data:`PORT_SHIFT`."""
    return base + PORT_SHIFT
# A two-robot scenario small enough for real-time tests.
TINY = """
name = "tiny"
robots = [[-1.0, 0.5], [1.0, -0.5]]
duration_s = 2.0
[domain]
vertices = [[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]]
[[intruders]]
model = "static"
start = [0.5, 0.5]
"""


def env(marker: str | None = None) -> dict:
    """Environment for a child process: the repo importable, and an optional marker that
    every descendant inherits, so :func:`procs_with` can find leftovers."""
    e = dict(os.environ, PYTHONPATH=str(ROOT))
    if marker:
        e[MARK_VAR] = marker
    return e


def procs_with(marker: str) -> list[int]:
    """Live processes whose environment carries ``marker``."""
    found = []
    for d in pathlib.Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if marker.encode() in (d / "environ").read_bytes():
                    found.append(int(d.name))
            except OSError:
                pass
    return found


def bindable(port: int) -> bool:
    """Whether UDP ``port`` on 127.0.0.1 is free."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def wait_bound(port: int, proc=None, timeout_s: float = 60.0) -> None:
    """Wait until UDP ``port`` on 127.0.0.1 is bound (by ``proc``, a Popen, if given): the
    event a start barrier waits for, instead of a fixed sleep. Fails if ``proc`` exits or
    ``timeout_s`` passes first (a cold kernel cache compiles for a while before binding)."""
    end = time.monotonic() + timeout_s
    while bindable(port):
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process exited ({proc.returncode}) before binding port {port}")
        if time.monotonic() > end:
            raise AssertionError(f"port {port} not bound within {timeout_s:g} s")
        time.sleep(0.02)
