"""The lockstep loop loads no compiled kernel: Simulation.run loads them first (load_kernels),
reports the time (RunResult.kernel_load_s), and the run's bytes do not depend on it."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import pytest

from sitl.sim import lockstep
from sitl.sim.lockstep import Simulation
from sitl.sim.scenario import load
from sitl.sim.world import RunOptions

ROOT = pathlib.Path(__file__).resolve().parent.parent.parent

# In a fresh process (nothing loaded yet), one run: every numba dispatcher's overloads counted
# after load_kernels and after the loop. {skip} replaces load_kernels (the negative control).
_COUNT = """
import json, sys
from numba.core.registry import CPUDispatcher
from sitl.sim import lockstep
from sitl.sim.scenario import load
from sitl.sim.world import RunOptions
from sitl.sim.faults import parse_spec
{skip}

def overloads():
    n = 0
    for m in list(sys.modules.values()):
        for v in list(vars(m).values()) if m is not None else ():
            if isinstance(v, CPUDispatcher):
                n += len(v.overloads)
    return n

kw = {kw}
one_call = kw.pop("one_call", True)  # Simulation.one_call: the batched tick in one call or steps
if "faults" in kw:
    kw["faults"] = [parse_spec(s) for s in kw["faults"]]
sim = lockstep.Simulation(load({name!r}), RunOptions(duration_s=0.5, **kw))
sim.one_call = one_call
sim.load_kernels()
before = overloads()
res = sim.run()
print(json.dumps([before, overloads(), res.kernel_load_s]))
"""

KINDS = {
    "lloyd": ("9r3i", {"controller": "lloyd"}),
    "lloyd-in-steps": ("9r3i", {"controller": "lloyd", "one_call": False}),
    "rafc-lossy": ("9r3i", {"controller": "rafc", "links": {"loss": 0.1}}),
    "scat-delayed": (
        "9r3i",
        {"controller": "scat", "links": {"delay_ms": 30.0, "jitter_ms": 10.0}},
    ),
    "ranged": ("9r3i", {"links": {"range_m": 3.0}}),
    "fault": ("9r3i", {"faults": ["death:2@0.1"]}),  # robot 2 on the per-robot path
    "autopilots": ("9r3i-px4", {}),
    # a scratch run of fewer robots than the run's (sitl.sim.lockstep.LOAD_ROBOTS)
    "100-lossy-ranged": ("100r2i", {"links": {"loss": 0.05, "range_m": 5.0}}),
    "250-delayed": ("250r4i", {"links": {"delay_ms": 30.0, "jitter_ms": 5.0}}),
}


def _counts(name: str, kw: dict, skip: str = "") -> list:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    code = _COUNT.format(skip=skip, name=name, kw=repr(kw))
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=600, check=False)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_no_kernel_is_loaded_inside_the_loop_of_a_run(kind: str) -> None:
    # Given a fresh process and a run of one kind (a law, lossy, delayed or ranged links, a
    # fault on the per-robot path, simulated autopilots)
    # When its kernels are loaded and it runs
    before, after, load_s = _counts(*KINDS[kind])
    # Then its loop added no overload to any dispatcher, and run() found them loaded already
    assert after == before, f"{kind}: {after - before} kernels loaded inside the loop"
    assert load_s == 0.0


@pytest.mark.parametrize("kind", ["scat-delayed", "fault"])
def test_negative_control_without_the_scratch_run_the_loop_loads_kernels(kind: str) -> None:
    # Given the same, with load_kernels doing nothing, or a scratch run too short to see the
    # first deliveries and the faulted robot's first ticks
    for skip in ("lockstep.load_kernels = lambda sc, opt=None, one_call=True: 0.0", "lockstep.LOAD_S = 0.02"):
        # When it runs
        before, after, _ = _counts(*KINDS[kind], skip=skip)
        # Then the loop loaded kernels: the count sees them
        assert after > before, skip


@pytest.mark.parametrize("kind", ["scat-delayed", "fault"])
def test_a_short_first_run_loads_what_a_long_run_of_its_kind_calls(kind: str) -> None:
    # Given a fresh process whose first run of a kind is shorter than the first deliveries
    name, kw = KINDS[kind]
    first = (f"_kw = {kw!r}\n"
             "if 'faults' in _kw: _kw['faults'] = [parse_spec(s) for s in _kw['faults']]\n"
             f"lockstep.Simulation(load({name!r}), RunOptions(duration_s=0.02, **_kw)).run()")  # fmt: skip
    # When a longer run of the same kind runs after it
    before, after, load_s = _counts(name, kw, skip=first)
    # Then the first run's scratch run loaded everything: the longer loop loads nothing
    assert load_s == 0.0
    assert after == before, f"{kind}: {after - before} kernels loaded inside the loop"


def test_run_reports_its_kernel_load_once_per_kind_of_run() -> None:
    # Given a kind of run this process has not loaded (forgotten)
    sc = load("9r3i")
    lockstep._LOADED.clear()
    # When two runs of it, seeds apart, and one of another kind run
    first = Simulation(sc, RunOptions(duration_s=0.3, seed=1)).run()
    second = Simulation(sc, RunOptions(duration_s=0.3, seed=2)).run()
    other = Simulation(sc, RunOptions(duration_s=0.3, seed=2, links={"loss": 0.2})).run()
    # Then the first and the other kind loaded (a scratch run each), the second did not
    assert first.kernel_load_s > 0.0
    assert second.kernel_load_s == 0.0
    assert other.kernel_load_s > 0.0


@pytest.mark.parametrize("controller", ["lloyd", "rafc"])
def test_the_scratch_run_changes_no_byte_of_the_run(
    tmp_path: pathlib.Path, controller: str
) -> None:
    # Given a lossy run whose kernels a scratch run loads first, and the same run without it
    sc = load("9r3i")
    opt = {
        "controller": controller,
        "duration_s": 1.0,
        "links": {"loss": 0.2},
        "tlog_zero_time": True,
    }
    lockstep._LOADED.clear()
    a = Simulation(sc, RunOptions(out_dir=tmp_path / "a", **opt))
    res_a = a.run()
    assert res_a.kernel_load_s > 0.0
    b = Simulation(sc, RunOptions(out_dir=tmp_path / "b", **opt))
    res_b = b.run()
    assert res_b.kernel_load_s == 0.0
    # Then both wrote the same bytes
    for f in ("telemetry.tlog", "coverage.csv", "truth.csv"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    assert res_a.link == res_b.link


def test_summary_and_the_run_line_report_the_kernel_load(tmp_path: pathlib.Path, capsys) -> None:
    # Given a swarmcov run of a kind not loaded in this process
    from sitl.app.cli import main

    lockstep._LOADED.clear()
    out = tmp_path / "o"
    # When it runs
    main(["run", "9r3i", "--duration", "0.3", "--no-figures", "--no-mcap", "--out", str(out)])
    # Then summary.json holds the load time apart from the loop's wall time
    s = json.loads((out / "summary.json").read_text())
    assert s["kernel_load_s"] > 0.0
    assert s["realtime_factor"] == pytest.approx(s["duration_s"] / s["wall_s"])
    # ... and the printed line says it next to the real-time factor
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert f"after {s['kernel_load_s']:.2f} s loading kernels" in line


_SWEEP = """
import json, sys
from numba.core.registry import CPUDispatcher
from sitl.app import sweep
{skip}

def overloads():
    return sum(len(v.overloads) for m in list(sys.modules.values()) if m is not None
               for v in list(vars(m).values()) if isinstance(v, CPUDispatcher))

spec = sweep.build_spec("9r3i", ["lloyd"], {{"loss": [0.0, 0.1], "latency_ms": [0.0, 40.0]}}, seeds=2,
                        duration_s=0.5)
tasks = [spec.task(p) for p in spec.grid()]
sweep.warm_up(tasks)
before = overloads()
for t in tasks:
    sweep.run_one(t)
print(json.dumps([before, overloads()]))
"""


@pytest.mark.parametrize("one_per_kind", [True, False])
def test_a_warmed_sweep_process_loads_no_kernel_in_any_run(one_per_kind: bool) -> None:
    # Given a fresh process warmed up for a sweep over loss and latency (what forked workers
    # inherit); the negative control warms up one kind only
    skip = "" if one_per_kind else "sweep._one_per_kind = lambda tasks: tasks[:1]"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    out = subprocess.run([sys.executable, "-c", _SWEEP.format(skip=skip)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=600, check=False)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    before, after = json.loads(out.stdout.strip().splitlines()[-1])
    # When every run of the grid runs, then none loaded a kernel (the control: some did)
    assert (after == before) is one_per_kind
