"""The batched lockstep's base tick in one compiled call (sitl/sim/fused.py): taken where the run
allows it, the same bytes as the tick in steps, whatever a call hands back to Python, and
nothing allocated in it."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import endpoint
from sitl.sim import fused
from sitl.sim.lockstep import RunOptions, Simulation
from sitl.sim.network import GCS
from sitl.sim.scenario import load

FILES = ("telemetry.tlog", "coverage.csv", "truth.csv")
pytestmark = pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1",
                                reason="the one-call tick is compiled only")  # fmt: skip


class _Sink:
    """A ground-station sink that logs what it is handed, in order."""

    def __init__(self) -> None:
        self.log: list[tuple] = []

    def frames(self, t_us, frames) -> None:
        self.log.append(("frames", t_us, [(f.sysid, f.msgid, f.seq, f.raw) for f in frames]))

    def sample(self, station, t_us, s, robots, intruders, ids) -> None:
        self.log.append(("sample", t_us, s.E_true, s.E_reported, robots.tobytes()))

    def close(self) -> None:
        self.log.append(("close",))


def _run(tmp_path, scenario: str, one_call: bool, monkeypatch, prepare=None, sink: bool = True,
         hook=None, **kw):  # fmt: skip
    """A run of ``scenario`` with its tick in one call or in steps; its files, the sink's log
    (with ``sink``; without one, ticks between samples run in one call, fused_ticks), and the
    status of every one-call tick (stage, status; a run of ticks: ("run", its out slots))."""
    out = tmp_path / f"{scenario}-{one_call}-{sink}"
    sim = Simulation(load(scenario), RunOptions(out_dir=out, **kw))
    sim.one_call = one_call
    sim.gcs.sink = kept = _Sink() if sink else None
    if prepare is not None:
        prepare(sim)
    calls: list[tuple[int, int]] = []

    def spying(real):
        def spy(stage, *args):
            real(stage, *args)
            calls.append((stage, int(sim.fused.res[fused.R_STATUS])))

        return spy

    def run_spying(real):
        def spy(n, k0, *args):
            real(n, k0, *args)
            calls.append(("run", k0, n, *sim.fused.out.tolist()))

        return spy

    made = Simulation._fused

    def spied(self):  # the run's one-call kernels, seen from Python (not the warm-up run's)
        fz = made(self)
        if fz is not None and self is sim:
            fz.kernel, fz.run_kernel = spying(fz.kernel), run_spying(fz.run_kernel)
        return fz

    monkeypatch.setattr(Simulation, "_fused", spied)
    res = sim.run(None if hook is None else lambda frac: hook(sim, frac))
    monkeypatch.undo()
    log = kept.log if kept is not None else None
    return sim, res, {f: (out / f).read_bytes() for f in FILES}, log, calls


@pytest.mark.parametrize(("scenario", "kw"), [
    ("9r3i", {"controller": "lloyd", "noise_m": 0.01, "detect_noise_m": 0.02, "duration_s": 2.0}),
    ("9r3i", {"controller": "scat", "duration_s": 2.0, "disturbance_mps": 0.05}),
    ("9r3i", {"controller": "rafc", "duration_s": 2.0}),
    ("25r4i", {"duration_s": 0.5}),
], ids=["lloyd-noise", "scat-gusts", "rafc", "25r4i"])  # fmt: skip
def test_the_one_call_tick_writes_the_bytes_of_the_tick_in_steps(tmp_path, monkeypatch, scenario, kw):
    # Given a swarm on ideal links run with its base tick in one call, and in steps
    sim_a, res_a, files_a, sink_a, calls = _run(tmp_path, scenario, True, monkeypatch, **kw)
    sim_b, res_b, files_b, sink_b, none = _run(tmp_path, scenario, False, monkeypatch, **kw)
    # Then the one-call run took every base tick in it (a sample's tick in two calls)
    ticks = round(res_a.duration_s / sim_a.dt)
    assert sim_a.fused is not None and sim_b.fused is None and none == []
    assert sum(1 for stage, _ in calls if stage & fused.TICK) == ticks
    # And the tlog, both CSVs, what the sink was handed, the positions and every record are
    # those of the tick in steps
    for name in FILES:
        assert len(files_a[name]) > 200 and files_a[name] == files_b[name], name
    assert sink_a == sink_b and len(sink_a) > ticks
    assert np.array_equal(res_a.robot_xy, res_b.robot_xy) and np.array_equal(sim_a.z, sim_b.z)
    for a, b in zip(sim_a.nodes, sim_b.nodes, strict=True):
        assert a.rec.tobytes() == b.rec.tobytes() and a.ticks == b.ticks


def test_a_fan_out_or_a_datagram_too_long_for_the_scratch_is_grown_or_heard_in_python(tmp_path, monkeypatch):
    # Given 9R3I in one call with a fan-out buffer of 64 bytes and a ground station whose
    # scratch takes datagrams of 64 bytes (both grow when a tick needs more), and in steps
    init = fused.FusedTick.__init__

    def small(self, *args):
        init(self, *args)
        self.fo_out = np.zeros(64, dtype=np.uint8)
        self._args()

    def prepare(sim):
        hs = sim.gcs._hs
        hs.scratch_n = -1  # its scratch made again, for 64-byte datagrams
        hs.reserve(64)

    monkeypatch.setattr(fused.FusedTick, "__init__", small)
    sim_a, _, files_a, sink_a, calls = _run(tmp_path, "9r3i", True, monkeypatch, prepare, duration_s=1.0)
    sim_b, _, files_b, sink_b, _ = _run(tmp_path, "9r3i", False, monkeypatch, prepare, duration_s=1.0)
    # Then a delivery that found the buffer too small (nothing done) was called again once it
    # had grown; a station's datagram too long for its scratch went to its own hear (which grew
    # the scratch), the tick then in a call of its own; each a few times at most
    both = fused.DELIVER | fused.TICK
    room = [k for k, c in enumerate(calls) if c == (both, fused.NEED_ROOM)]
    later = [k for k, c in enumerate(calls) if c == (both, fused.GCS_LATER)]
    assert 1 <= len(room) <= 4 and 1 <= len(later) <= 4, calls[:20]
    assert all(calls[k + 1][0] == both and calls[k + 1][1] != fused.NEED_ROOM for k in room)
    assert all(calls[k + 1] == (fused.TICK, fused.DONE) for k in later)
    assert len(sim_a.fused.fo_out) > 64 and sim_a.gcs._hs.max_n > 64
    # And the bytes, the sink's log and the records are those of the tick in steps
    for name in FILES:
        assert files_a[name] == files_b[name], name
    assert sink_a == sink_b
    for a, b in zip(sim_a.nodes, sim_b.nodes, strict=True):
        assert a.rec.tobytes() == b.rec.tobytes()


def test_frames_the_receive_hands_back_are_finished_on_the_per_step_path(tmp_path, monkeypatch):
    # Given 9R3I in which robot 3's receive hands every HEARTBEAT back to Python (a companion's
    # want table), in one call and in steps
    def prepare(sim):
        sim.nodes[2].rec["rx_want"] = 2  # firmware.node: _WANT_COMPANION

    kw = {"duration_s": 1.5, "seed": 3}
    sim_a, _, files_a, sink_a, calls = _run(tmp_path, "9r3i", True, monkeypatch, prepare, **kw)
    sim_b, _, files_b, sink_b, _ = _run(tmp_path, "9r3i", False, monkeypatch, prepare, **kw)
    # Then the one call stopped after the receive at the heartbeats' ticks, and Python handed
    # them on, heard the station's datagram and ran the tick in a call of its own
    both = fused.DELIVER | fused.TICK
    special = [k for k, c in enumerate(calls) if c == (both, fused.RX_SPECIAL)]
    assert len(special) >= 2 and all(calls[k + 1] == (fused.TICK, fused.DONE) for k in special)
    # And the bytes, the sink's log and the records are those of the tick in steps
    for name in FILES:
        assert files_a[name] == files_b[name], name
    assert sink_a == sink_b
    for a, b in zip(sim_a.nodes, sim_b.nodes, strict=True):
        assert a.rec.tobytes() == b.rec.tobytes(), a.sysid


def test_python_tasks_and_ground_traffic_keep_the_frames_in_the_network_queue(tmp_path, monkeypatch):
    # Given 9R3I whose ground station reads, lists and sets parameters and sends a command
    # during the run (robot 1's params task wrapped: a Python task due every tick), in one call
    # and in steps
    from tests.sitl.test_batch import _with_ground_traffic

    kw = {"duration_s": 1.5, "seed": 3}
    sim_a, _, files_a, sink_a, calls = _run(tmp_path, "9r3i", True, monkeypatch, _with_ground_traffic, **kw)
    sim_b, _, files_b, sink_b, _ = _run(tmp_path, "9r3i", False, monkeypatch, _with_ground_traffic, **kw)
    # Then every tick's frames went to the network (a robot ran Python each tick), which
    # delivered them on the per-step path: the one call only ticked
    assert sim_a.fused is not None and calls and all(c == (fused.TICK, fused.DONE) for c in calls)
    # And the bytes, the sink's log and the records are those of the tick in steps
    for name in FILES:
        assert files_a[name] == files_b[name], name
    assert sink_a == sink_b
    for a, b in zip(sim_a.nodes, sim_b.nodes, strict=True):
        assert a.rec.tobytes() == b.rec.tobytes(), a.sysid
    assert sim_a.nodes[6].mode == 1  # the law switch took effect


@pytest.mark.parametrize("links", [{"delay_ms": 20.0}, {"range_m": 3.0}, {"loss": 0.1, "jitter_ms": 2.0},
                                   {"loss": 0.1, "delay_ms": 5.0}, {"duplicate": 0.1}],
                         ids=["latency", "range", "lossy-jitter", "lossy-delayed", "duplicate"])  # fmt: skip
def test_links_that_delay_range_or_draw_beyond_loss_keep_the_tick_in_steps(tmp_path, links):
    # Given 9R3I on delayed or ranged links, or links that draw more than a loss stage
    sim = Simulation(load("9r3i"), RunOptions(duration_s=0.1, links=links, out_dir=tmp_path))
    sim.run()
    # Then its tick ran in steps: the one call does not model what such links do
    assert not sim.net.passes_through and sim.net.banked_through is None and sim.fused is None


@pytest.mark.parametrize("links", [{"loss": 0.1}, {"loss": 0.6}, {"ge": [0.05, 0.3, 0.1, 0.9]}],
                         ids=["loss-0.1", "loss-0.6", "gilbert-elliott"])  # fmt: skip
def test_lossy_links_in_one_call_draw_and_write_what_the_tick_in_steps_does(tmp_path, monkeypatch, links):
    # Given 9R3I with position noise on links that lose frames (each its own stream, in one
    # LossBank), in one call and in steps
    kw = {"duration_s": 2.0, "seed": 5, "noise_m": 0.01, "links": links}
    sim_a, res_a, files_a, sink_a, calls = _run(tmp_path, "9r3i", True, monkeypatch, **kw)
    sim_b, res_b, files_b, sink_b, _ = _run(tmp_path, "9r3i", False, monkeypatch, **kw)
    # Then the one-call run took the lossy path, asked Python for fresh uniforms now and then,
    # and did every tick in it
    both = fused.DELIVER | fused.TICK
    assert sim_a.fused is not None and sim_a.fused.bank is not None
    assert calls.count((both, fused.NEED_DRAWS)) >= 2
    assert sum(1 for stage, st in calls if stage & fused.TICK and st == fused.DONE) == 200
    # And every byte, the sink's log, the records, the link counts at the station and each
    # link's loss state are those of the tick in steps
    for name in FILES:
        assert files_a[name] == files_b[name], name
    assert sink_a == sink_b and res_a.link == res_b.link
    for a, b in zip(sim_a.nodes, sim_b.nodes, strict=True):
        assert a.rec.tobytes() == b.rec.tobytes(), a.sysid
    (bank_a,), (bank_b,) = sim_a.net.banks, sim_b.net.banks
    assert np.array_equal(bank_a._bad, bank_b._bad)
    lost = sum(s.lost for s in sim_a.gcs.stats.values())
    assert lost > 50  # the station missed frames: the links did lose some


def test_a_lossy_robot_link_and_a_perfect_station_link_share_the_call(tmp_path, monkeypatch):
    # Given 9R3I whose robots lose a fifth of each other's frames while the ground station
    # hears every frame (a scenario's [links] table), in one call and in steps
    def scenario(sc):
        from dataclasses import replace

        from sitl.sim.links import parse_links

        return replace(sc, link_plan=parse_links({"robot_to_robot": {"loss": 0.2}}, "test", len(sc.robots)))

    sc = scenario(load("9r3i"))
    runs = {}
    for one in (True, False):
        out = tmp_path / str(one)
        sim = Simulation(sc, RunOptions(duration_s=1.0, out_dir=out))
        sim.one_call = one
        sim.run()
        runs[one] = (sim, {f: (out / f).read_bytes() for f in FILES})
    (sim_a, files_a), (sim_b, files_b) = runs[True], runs[False]
    # Then the call took the lossy path with perfect receivers beside the bank's
    plan = sim_a.net.banked_through
    assert sim_a.fused is not None and sim_a.fused.bank is not None and len(plan[0][1]) == 9
    # And the bytes are those of the tick in steps; the station lost nothing
    for name in FILES:
        assert files_a[name] == files_b[name], name
    assert sum(s.lost for s in sim_a.gcs.stats.values()) == 0


def test_the_phase_shares_of_one_call_ticks_split_their_wall_time_by_cycles():
    # Given a one-call tick's wall time and cycles counted per phase
    class _Fz:
        wall_ns = 1_000_000
        cyc = np.array([600, 200, 150, 50], dtype=np.int64)

    # Then each phase gets its share of the wall time, and the shares add up to it
    ns = fused.FusedTick.charge(_Fz())  # type: ignore[arg-type]
    assert ns == {"firmware": 600_000, "network": 200_000, "groundstation": 150_000, "world": 50_000}
    # (without a cycle counter, the whole call is the firmware's)
    _Fz.cyc = np.zeros(4, dtype=np.int64)
    ns = fused.FusedTick.charge(_Fz())  # type: ignore[arg-type]
    assert ns == {"firmware": 1_000_000, "network": 0, "groundstation": 0, "world": 0}
    # And a run's phases are measured: positive, within its wall time
    sim = Simulation(load("9r3i"), RunOptions(duration_s=0.5))
    res = sim.run()
    assert sim.fused is not None and (sim.fused.cyc.min() > 0 or not fused.HAS_CYCLES)
    assert all(v > 0 for v in res.phases_s.values()) and sum(res.phases_s.values()) <= res.wall_s * 1.001


def _with_heartbeats_back(sim):
    sim.nodes[2].rec["rx_want"] = 2  # robot 3's receive hands every HEARTBEAT back to Python


def _grown(monkeypatch):
    """A fan-out buffer of 64 bytes and a ground station scratch for 64-byte datagrams."""
    init = fused.FusedTick.__init__

    def small(self, *args, **kw):
        init(self, *args, **kw)
        self.fo_out = np.zeros(64, dtype=np.uint8)
        self._args()

    monkeypatch.setattr(fused.FusedTick, "__init__", small)

    def prepare(sim):
        sim.gcs._hs.scratch_n = -1
        sim.gcs._hs.reserve(64)

    return prepare


@pytest.mark.parametrize("case", ["lloyd", "rafc", "25r4i", "lossy", "gilbert-elliott", "handed-back",
                                  "ground-traffic", "grown", "hook"])  # fmt: skip
def test_runs_of_ticks_between_samples_in_one_call_write_the_bytes_of_the_tick_in_steps(
    tmp_path, monkeypatch, case
):
    # Given a run without noise, gusts or sink (its ticks between two samples in one call:
    # fused_ticks), in one call and in steps: two laws, 25 robots, lossy links, a receive that
    # hands frames back, ground-station traffic with a Python task due every tick, buffers
    # too small at first, and a progress hook that changes stream rates and asks for a
    # parameter list at a sample (frames on the air before the run of ticks)
    from tests.sitl.test_batch import _ground_station_requests, _with_ground_traffic

    scenario, prepare, kw, hook = "9r3i", None, {"duration_s": 1.5, "seed": 4}, None
    if case in ("lloyd", "rafc"):
        kw["controller"] = case
    elif case == "25r4i":
        scenario, kw = "25r4i", {"duration_s": 0.5}
    elif case == "lossy":
        kw["links"] = {"loss": 0.3}
    elif case == "gilbert-elliott":
        kw["links"] = {"ge": [0.05, 0.3, 0.1, 0.9]}
    elif case == "handed-back":
        prepare = _with_heartbeats_back
    elif case == "ground-traffic":
        prepare = _with_ground_traffic
    elif case == "hook":
        def hook(sim, frac):  # the requests, and a parameter read on the air from the station
            _ground_station_requests(sim, frac)
            if sim.net.now_us in (300_000, 1_400_000):
                out: list[bytes] = []
                endpoint(255, mavlink.MAV_COMP_ID_MISSIONPLANNER, out.append).param_request_read_send(
                    3, 1, b"CTL_VMAX", -1)  # fmt: skip
                sim.net.transmit(GCS, out[0])

    else:
        prepare = _grown(monkeypatch)
    sim_a, res_a, files_a, _, calls = _run(tmp_path, scenario, True, monkeypatch, prepare, sink=False,
                                           hook=hook, **kw)  # fmt: skip
    if case == "grown":
        monkeypatch.undo()
        prepare = _grown(monkeypatch)  # the same small buffers for the tick in steps
    sim_b, res_b, files_b, _, _ = _run(tmp_path, scenario, False, monkeypatch, prepare, sink=False,
                                       hook=hook, **kw)  # fmt: skip
    # Then the runs of ticks took the ticks between samples (or stopped where Python had work
    # and went on tick by tick)
    runs = [c for c in calls if c[0] == "run"]
    ticks = round(res_a.duration_s / sim_a.dt)
    assert sim_a.fused is not None and len(runs) == ticks // 10 - 2 * (case == "hook")
    ends = {c[3 + fused.O_END] for c in runs}
    if case in ("lloyd", "rafc"):  # (new senders heard at first)
        assert [c[3 + fused.O_END] for c in runs[1:]] == [fused.O_ALL] * (len(runs) - 1)
    if case in ("lossy", "gilbert-elliott"):  # (uniforms fetched, senders first heard late)
        assert fused.O_STATUS in ends and [c[3 + fused.O_END] for c in runs].count(fused.O_ALL) >= 3
    if case == "handed-back":
        assert fused.O_STATUS in ends
    if case == "ground-traffic":
        assert ends == {fused.O_AFTER}
    # And every byte and record is that of the tick in steps
    for name in FILES:
        assert files_a[name] == files_b[name], name
    assert res_a.link == res_b.link and np.array_equal(sim_a.z, sim_b.z)
    for a, b in zip(sim_a.nodes, sim_b.nodes, strict=True):
        assert a.rec.tobytes() == b.rec.tobytes() and a.ticks == b.ticks, a.sysid


_ALLOC_SCRIPT = """
import json, sys
sys.path.insert(0, {root!r})
import numpy as np
from numba import njit
from numba.core.runtime import rtsys
from sitl.sim import fused
from sitl.sim.lockstep import RunOptions, Simulation
from sitl.sim.scenario import load

got = {{}}
made = Simulation._fused
def keeping(self):  # the arguments of the run's first calls of each kind, as the loop makes them
    fz = made(self)
    if fz is None:
        return fz
    one, run = fz.kernel, fz.run_kernel
    def kernel(stage, *a):
        one(stage, *a)
        if stage == 3:
            got.setdefault("one_call", (stage, *a))
    def run_kernel(*a):
        run(*a)
        got.setdefault("run_of_ticks", a)
    fz.kernel, fz.run_kernel = kernel, run_kernel
    got.setdefault("kernels", (fz.kernel, one, run))
    return fz
Simulation._fused = keeping
Simulation(load("9r3i"), RunOptions(duration_s=0.6, noise_m=0.001)).run()  # ticks one by one
Simulation(load("9r3i"), RunOptions(duration_s=0.6)).run()  # runs of ticks between samples
_, one, run = got["kernels"]

@njit(cache=False)
def loop(n, a):
    for _ in range(n):
        one(*a)

@njit(cache=False)
def loop_runs(n, a):
    for _ in range(n):
        run(*a)

@njit(cache=False)
def allocating(n, a):  # the negative control: the same call plus one new array
    s = 0
    for _ in range(n):
        one(*a)
        s += np.empty(4, dtype=np.int64).shape[0]
    return s

def allocs(fn, n, args):
    s0 = rtsys.get_allocation_stats()
    fn(n, args)
    return rtsys.get_allocation_stats().alloc - s0.alloc

out = {{}}
for name, fn, args in (("one_call", loop, got["one_call"]), ("negative_control", allocating, got["one_call"]),
                       ("run_of_ticks", loop_runs, got["run_of_ticks"])):
    fn(1, args)
    out[name] = allocs(fn, 1000, args) - allocs(fn, 1, args)  # the boundary's allocations cancel out
print(json.dumps(out))
"""


def test_the_one_call_tick_allocates_nothing():
    # Given a process with numba's allocation counters on, and the arguments of a one-call tick
    # (both stages) of 9R3I and of a run of its ticks between two samples
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ, NUMBA_NRT_STATS="1")
    p = subprocess.run([sys.executable, "-c", _ALLOC_SCRIPT.format(root=root)], capture_output=True,
                       text=True, env=env, timeout=600, check=False)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    # Then the counters see the negative control allocate once per call, and 1000 one-call
    # ticks (deliver, receive, hear, tick, move) allocate nothing, nor 1000 runs of ticks
    assert res["negative_control"] >= 999, res
    assert res["one_call"] == 0 and res["run_of_ticks"] == 0, res
