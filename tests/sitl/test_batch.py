"""The batched lockstep: one compiled call per base tick for the control-rate work of every
robot that can take it, one for their datagrams, and the same bytes as running each robot on
its own."""

from __future__ import annotations

import os

import numpy as np
import pytest

from firmware.node import FirmwareNode
from firmware.params import PARAMS
from firmware.rxbatch import BatchReceiver
from firmware.state import HOT_GPI, HOT_LPN
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import FrameReader, endpoint
from sitl.sim.faults import Fault
from sitl.sim.lockstep import RunOptions, Simulation
from sitl.sim.network import GCS
from sitl.sim.scenario import load

FILES = ("telemetry.tlog", "coverage.csv", "truth.csv")
JIT_OFF = os.environ.get("NUMBA_DISABLE_JIT") == "1"


def _run(tmp_path, name: str, batch: bool, hook=None, one_call: bool = True,
         **kw) -> tuple[Simulation, dict[str, bytes]]:  # fmt: skip
    out = tmp_path / f"{name}-{'batched' if batch else 'per-robot'}-{one_call}"
    sim = Simulation(load("9r3i"), RunOptions(duration_s=2.0, seed=7, noise_m=0.01, detect_noise_m=0.02,
                                              out_dir=out, batch=batch, **kw))  # fmt: skip
    sim.one_call = one_call  # the batched tick in one call where it can (sitl/sim/fused.py)
    sim.run(None if hook is None else lambda frac: hook(sim, frac))
    return sim, {f: (out / f).read_bytes() for f in FILES}


@pytest.mark.skipif(JIT_OFF, reason="2-s runs of nine robots need the compiled kernels")
@pytest.mark.parametrize("controller", ["lloyd", "scat", "rafc"])
def test_batched_and_per_robot_lockstep_write_identical_bytes(tmp_path, controller):
    # Given 9R3I with position and detection noise, run once batched and once robot by robot
    sim_b, batched = _run(tmp_path, controller, True, controller=controller)
    sim_p, per_robot = _run(tmp_path, controller, False, controller=controller)
    # Then the batched run did take all nine robots in one array, the other none
    assert sim_b.batched.all() and len(sim_b.batches) == 1 and len(sim_b.batches[0][0]) == 9
    assert not sim_p.batched.any() and sim_p.batches == []
    # And the tlog and both CSVs are byte for byte the same
    for name in FILES:
        assert len(batched[name]) > 500, name
        assert batched[name] == per_robot[name], f"{controller}: {name} differs"
    # And the nodes' records agree after the run (controller state and counters included)
    for a, b in zip(sim_b.nodes, sim_p.nodes, strict=True):
        assert a.rec.tobytes() == b.rec.tobytes()


@pytest.mark.skipif(JIT_OFF, reason="2-s runs of nine robots need the compiled kernels")
@pytest.mark.parametrize("links", [{"range_m": 3.0}, {"delay_ms": 20.0}, {"loss": 0.1}],
                         ids=["range", "latency", "loss"])  # fmt: skip
def test_batched_senders_on_ranged_delayed_and_lossy_links_write_the_per_robot_bytes(
    tmp_path, links, monkeypatch
):
    # Given 9R3I on 3-m radios, 20-ms links or lossy links, run batched with the tick in steps
    # (counting the network calls that carry several robots' frames; lossy links in one call:
    # tests/sitl/test_fused.py) and robot by robot
    from sitl.sim.network import RadioNetwork

    blocks = []
    block = RadioNetwork.transmit_block

    def counted(net, srcs, *args):
        blocks.append(len(srcs))
        block(net, srcs, *args)

    monkeypatch.setattr(RadioNetwork, "transmit_block", counted)
    _, batched = _run(tmp_path, "links", True, one_call=False, links=links)
    _, per_robot = _run(tmp_path, "links", False, links=links)
    # Then the tlog and both CSVs are byte for byte the same
    for name in FILES:
        assert len(batched[name]) > 500, name
        assert batched[name] == per_robot[name], f"{links}: {name} differs"
    # And the batched run handed the network whole runs of senders, often several robots' at once
    assert len(blocks) > 150 and sum(k > 1 for k in blocks) > 50


@pytest.mark.skipif(JIT_OFF, reason="2-s runs of nine robots need the compiled kernels")
def test_a_robot_a_fault_touches_stays_on_its_own_path_with_the_same_bytes(tmp_path):
    # Given 9R3I in which robot 3 loses GPS for half a second and robot 5 dies
    faults = [Fault("gps", 3, 0.5, 0.5), Fault("death", 5, 1.0)]
    sim_b, batched = _run(tmp_path, "faults", True, faults=faults)
    _, per_robot = _run(tmp_path, "faults", False, faults=faults)
    # Then those two run robot by robot, the other seven batched
    assert sim_b.batched.tolist() == [True, True, False, True, False, True, True, True, True]
    # And the bytes are those of the run without batching
    for name in FILES:
        assert batched[name] == per_robot[name], name


@pytest.mark.skipif(JIT_OFF, reason="2-s runs of nine robots need the compiled kernels")
@pytest.mark.parametrize("faults", [[], [Fault("death", 5, 1.0)]], ids=["all-batched", "mixed"])
def test_every_node_counts_the_ticks_it_ran_during_and_after_a_batched_run(tmp_path, faults):
    # Given 9R3I run batched (all robots, or all but one a fault keeps on its own path) and
    # robot by robot, reading every node's tick count each time the run reports progress
    def seen(log):
        def hook(sim, frac):
            log.append([round(frac * 2.0 / period_s)] + [n.ticks for n in sim.nodes])

        return hook

    period_s = 0.01  # 9R3I's base period
    log_b: list[list[int]] = []
    log_p: list[list[int]] = []
    sim_b, _ = _run(tmp_path, f"ticks{len(faults)}", True, seen(log_b), faults=faults)
    sim_p, _ = _run(tmp_path, f"ticks{len(faults)}", False, seen(log_p), faults=faults)
    assert sim_b.batched.sum() == 9 - len(faults)
    # Then at each report a batched robot has run one tick per base period so far, and every
    # node's count is the one it has robot by robot, during the run and after it
    assert sim_b.period_us * 1e-6 == period_s
    assert len(log_b) > 10 and log_b[-1][0] > log_b[1][0] > 0
    for k, *counts in log_b:
        assert set(np.array(counts)[sim_b.batched]) == {k}
    assert log_b == log_p
    assert [n.ticks for n in sim_b.nodes] == [n.ticks for n in sim_p.nodes]
    assert sim_b.nodes[0].ticks == round(2.0 / period_s)


@pytest.mark.skipif(JIT_OFF, reason="2-s runs of nine robots need the compiled kernels")
@pytest.mark.parametrize("one_call", [False, True], ids=["per-step", "one-call"])
def test_a_tick_whose_only_python_work_was_coverage_timing_stays_compiled(tmp_path, monkeypatch, one_call):
    # Given 9R3I run batched (its base tick in steps, or in one call: sitl/sim/fused.py),
    # counting the robots' visits to Python, the network calls and the one-call ticks, and
    # robot by robot
    from sitl.sim import fused as one_call_tick
    from sitl.sim.network import RadioNetwork

    visits, blocks, calls = [], [], []
    after, block, made = FirmwareNode.tick_after_control, RadioNetwork.transmit_block, Simulation._fused

    def visited(node, t_us):
        visits.append(t_us)
        after(node, t_us)

    def counted(net, srcs, *args):
        blocks.append((net, net.now_us))
        block(net, srcs, *args)

    def spied(sim):  # the one-call tick's calls from Python, counted
        fz = made(sim)
        if fz is not None and sim.gcs.out_dir is not None:  # (not the kernels' warm-up run's)
            kernel = fz.kernel

            def one(stage, t_us, *args):
                calls.append((stage, t_us))
                kernel(stage, t_us, *args)

            fz.kernel = one
        return fz

    monkeypatch.setattr(FirmwareNode, "tick_after_control", visited)
    monkeypatch.setattr(RadioNetwork, "transmit_block", counted)
    monkeypatch.setattr(Simulation, "_fused", spied)
    sim_b, batched = _run(tmp_path, "timing", True, one_call=one_call)
    monkeypatch.undo()
    _, per_robot = _run(tmp_path, "timing", False)
    # Then every robot sent its COVERAGE_TIMING at 1 Hz, yet none visited Python
    reader = FrameReader(wanted=(mavlink.MAVLINK_MSG_ID_COVERAGE_TIMING,))
    timing = [f for f in reader.feed(batched["telemetry.tlog"]) if f.fields is not None]
    assert sorted({f.sysid for f in timing}) == list(range(1, 10)) and len(timing) >= 18
    assert sim_b.batched.all() and visits == []
    ticks = [t for net, t in blocks if net is sim_b.net]  # (not the kernels' warm-up run's)
    if not one_call:  # each base tick's frames went to the network in one call
        assert len(ticks) == len(set(ticks)) > 150 and calls == []
    else:  # every base tick ran in the one call (a sample's tick in two), no frame went by Python
        ticked = [t for stage, t in calls if stage & one_call_tick.TICK]
        assert ticked == list(range(0, 2_000_000, 10_000)) and ticks == []
    # And the bytes are those of the robot-by-robot run (same frames, order, sequence numbers)
    for name in FILES:
        assert batched[name] == per_robot[name], name


def _counting(calls: list[int]):
    """A task wrapper that appends each run's time to ``calls``, then runs the task."""

    def wrap(body):
        def run(t_us: int) -> None:
            calls.append(t_us)
            body(t_us)

        return run

    return wrap


def test_a_wrapped_control_task_runs_on_the_per_robot_path():
    # Given 5R1I in which robot 2's control task is wrapped (a fault injected after the step)
    sim = Simulation(load("5r1i"), RunOptions(duration_s=0.2))
    calls: list[int] = []
    wrap = _counting(calls)
    sim.nodes[1].wrap_task("control", wrap)
    sim.run()
    # Then robot 2 runs robot by robot, its wrapped task on every one of the 20 ticks, the others batched
    assert sim.batched.tolist() == [True, False, True, True, True]
    assert calls == [k * 10_000 for k in range(20)]


_LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_GPI = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT


def _ground_station_requests(sim: Simulation, frac: float) -> None:
    """What a ground station asks of three robots during the run, at the same simulated times
    in either run (between two ticks, where a delivered request takes effect too)."""
    t = sim.net.now_us
    if t == 500_000:
        sim.nodes[1].set_stream_div(_LPN, 2)  # robot 2: LOCAL_POSITION_NED at 50 Hz
        sim.nodes[3].set_stream_div(_GPI, 0)  # robot 4: GLOBAL_POSITION_INT off
        out: list[bytes] = []
        endpoint(255, mavlink.MAV_COMP_ID_MISSIONPLANNER, out.append).param_request_list_send(6, 0)
        sim.nodes[5].radio_in(t, out[0])  # robot 6: the parameter list, one PARAM_VALUE a tick
    elif t == 1_200_000:
        sim.nodes[3].set_stream_div(_GPI, 4)  # robot 4: GLOBAL_POSITION_INT back, at 25 Hz


@pytest.mark.skipif(JIT_OFF, reason="2-s runs of nine robots need the compiled kernels")
def test_stream_rates_and_a_parameter_list_set_during_the_run_give_the_same_bytes(tmp_path):
    # Given 9R3I in which a ground station changes two robots' stream rates and asks a third for
    # its parameter list (PARAM_VALUEs from pymavlink between the compiled frames, one sequence)
    sim_b, batched = _run(tmp_path, "rates", True, _ground_station_requests)
    sim_p, per_robot = _run(tmp_path, "rates", False, _ground_station_requests)
    # Then all nine robots stayed batched, and the record's copy of the rates followed the changes
    assert sim_b.batched.all()
    assert sim_b.nodes[1].rec["tx_div"][HOT_LPN] == 2 and sim_b.nodes[3].rec["tx_div"][HOT_GPI] == 4
    reader = FrameReader(wanted=(mavlink.MAVLINK_MSG_ID_PARAM_VALUE,))
    values = [f for f in reader.feed(batched["telemetry.tlog"]) if f.fields is not None and f.sysid == 6]
    assert len(values) == len(PARAMS)  # robot 6 answered the whole list
    assert sim_b.nodes[5].rec["param_list"] == 0  # ...and its params task is idle again
    # And the tlog, both CSVs and every record are those of the robot-by-robot run
    for name in FILES:
        assert batched[name] == per_robot[name], name
    for a, b in zip(sim_b.nodes, sim_p.nodes, strict=True):
        assert a.rec.tobytes() == b.rec.tobytes()


def _with_ground_traffic(sim: Simulation) -> None:
    """Robot 1's params task (every base tick) also puts the ground station's PARAM and command
    traffic on the air at set times: reads, a parameter list, sets (the failure detector's gain, a law
    switch to SCAT) and a message-interval command, each for one robot."""
    gcs = endpoint(255, mavlink.MAV_COMP_ID_MISSIONPLANNER, lambda b: sim.net.transmit(GCS, b))
    real = mavlink.MAV_PARAM_TYPE_REAL32
    plan = {
        200_000: lambda: gcs.param_request_read_send(3, 1, b"CTL_VMAX", -1),
        400_000: lambda: gcs.param_request_list_send(2, 1),
        600_000: lambda: gcs.param_set_send(5, 1, b"NBR_FD_K", 8.0, real),
        800_000: lambda: gcs.param_set_send(7, 1, b"CTL_MODE", 1.0, real),  # to SCAT
        1_000_000: lambda: gcs.command_long_send(4, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                 mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 200_000, 0, 0, 0,
                                                 0, 0),  # fmt: skip
    }

    def wrap(body):
        def run(t_us: int) -> None:
            body(t_us)
            send = plan.get(t_us)
            if send is not None:
                send()

        return run

    sim.nodes[0].wrap_task("params", wrap)


@pytest.mark.skipif(JIT_OFF, reason="2-s runs of nine robots need the compiled kernels")
def test_batched_receive_hands_parameter_traffic_back_in_order_with_the_same_bytes(tmp_path, monkeypatch):
    # Given 9R3I whose ground station reads, lists and sets parameters and sends a command
    # during the run, once batched (receive included) and once robot by robot
    handed: list[tuple[int, int]] = []
    calls = {"radio_in": 0}
    hand_back, radio_in = BatchReceiver.hand_back, FirmwareNode.radio_in

    def spy_hand_back(self, t_us, e, data):
        if self.n_pend[e]:
            handed.append((t_us, int(self.rows[e])))
        hand_back(self, t_us, e, data)

    def spy_radio_in(self, t_us, data):
        calls["radio_in"] += 1
        radio_in(self, t_us, data)

    monkeypatch.setattr(BatchReceiver, "hand_back", spy_hand_back)
    monkeypatch.setattr(FirmwareNode, "radio_in", spy_radio_in)
    runs = {}
    for batch in (True, False):
        out = tmp_path / ("batched" if batch else "per-robot")
        sim = Simulation(load("9r3i"), RunOptions(duration_s=1.5, seed=3, out_dir=out, batch=batch))
        _with_ground_traffic(sim)
        calls["radio_in"] = 0
        sim.run()
        runs[batch] = (sim, {f: (out / f).read_bytes() for f in FILES}, calls["radio_in"])
    (sim_b, batched, rin_b), (sim_p, per_robot, rin_p) = runs[True], runs[False]
    # Then the batched run delivered every robot's datagrams in its compiled call (no radio_in)
    # and handed the ground station's frames back to every robot's service (each hears them;
    # the service answers those for it), at the ticks of the traffic only
    assert sim_b.batched.all() and rin_b == 0 and rin_p > 1000
    assert {row for _, row in handed} == set(range(9))
    assert {t for t, _ in handed} == {t + 10_000 for t in range(200_000, 1_000_001, 200_000)}
    # And the tlog (the robots' PARAM_VALUE and COMMAND_ACK answers included) and CSVs are the same
    for name in FILES:
        assert batched[name] == per_robot[name], name
    acks = _tlog_msgids(batched["telemetry.tlog"])
    assert acks.count(mavlink.MAVLINK_MSG_ID_PARAM_VALUE) > 20 and mavlink.MAVLINK_MSG_ID_COMMAND_ACK in acks
    # And the records agree: the sets took effect on both paths
    for a, b in zip(sim_b.nodes, sim_p.nodes, strict=True):
        assert a.rec.tobytes() == b.rec.tobytes(), a.sysid
    assert sim_b.nodes[4].fd["k"] == np.float32(8.0) and sim_b.nodes[6].mode == 1


def _tlog_msgids(tlog: bytes) -> list[int]:
    """Message ids of a tlog's MAVLink 2 frames (8-byte stamp, then the frame)."""
    ids, i = [], 0
    while i + 8 < len(tlog):
        f = tlog[i + 8 :]
        n = 12 + f[1] + (13 if f[2] & 1 else 0)
        ids.append(f[7] | f[8] << 8 | f[9] << 16)
        i += 8 + n
    return ids


def test_a_wrapped_stream_task_keeps_its_robot_on_the_per_robot_path():
    # Given 5R1I in which robot 4's LOCAL_POSITION_NED task is wrapped (it counts its runs)
    sim = Simulation(load("5r1i"), RunOptions(duration_s=0.2))
    calls: list[int] = []
    wrap = _counting(calls)
    sim.nodes[3].wrap_task("position", wrap)
    sim.run()
    # Then robot 4 runs robot by robot, its wrapped task on its 4 position ticks of 20 (phase 4 of 5)
    assert sim.batched.tolist() == [True, True, True, False, True]
    assert calls == [k * 10_000 for k in range(20) if k % 5 == 4]
