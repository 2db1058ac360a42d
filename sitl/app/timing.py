"""What one control step costs: the measuring used by ``swarmcov bench`` and ``swarmcov paper``.

Both time one robot of a scenario at its initial position, its neighbour table
filled with the others (positions and centroids) and the intruders detected;
``timing_node`` builds that node once, the two timers measure it:

* ``control_step_us``: the node's control task (Python call plus compiled kernel),
  call by call after warm-up, the median in microseconds;
* ``compiled_step_ns``: the compiled control step alone, in batches run inside
  compiled code, the median per step in nanoseconds;
* ``telemetry_task_us`` and ``encoder_ns``: what each hot telemetry message costs to send,
  through pymavlink and through the compiled encoders (firmware/txframe.py), and the
  compiled encoder alone;
* ``batched_tick_us``: the batched lockstep's compiled tick (control task and hot streams of
  every robot of the scenario in one call), per robot-tick;
* ``receive_us``: what the receive task costs per datagram, robot by robot and batched.

Timings are wall-clock on a shared machine: compare numbers from one run.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from numba import njit

from firmware import txframe as T
from firmware.batch import TxBuffer, tick_batch
from firmware.companion import POS_LIMIT_M
from firmware.control import MODE_NAMES, control_step
from firmware.node import FirmwareNode, Mission
from firmware.rxbatch import BatchReceiver
from firmware.state import new_records

from ..sim.lockstep import Simulation
from ..sim.scenario import Scenario, load
from ..sim.world import RunOptions

_LIMIT32 = np.float32(POS_LIMIT_M)  # what the batched tick accepts as a position or detection


def timing_node(controller: str, scenario: str = "9r3i", robot: int = 3) -> tuple[FirmwareNode, Scenario]:
    """Robot ``robot`` (index) of ``scenario`` running ``controller``, every neighbour heard at t = 0."""
    sc = load(scenario)
    params = dict(sc.params)
    params["CTL_MODE"] = MODE_NAMES.index(controller)
    mission = Mission(sc.domain, sc.density.amp, sc.density.sigma, sc.density.base)
    node = FirmwareNode(robot + 1, mission, lambda b: None, params)
    for j, (x, y) in enumerate(sc.robots):
        if j != robot:
            node.hear_position(0, j + 1, float(x), float(y))
            node.hear_centroid(0, j + 1, float(x), float(y))
    return node, sc


def control_step_us(controller: str, steps: int = 5000, scenario: str = "9r3i", robot: int = 3) -> float:
    """Median cost of one control task of robot ``robot`` (index) of ``scenario``, µs.

    The intruders move along their paths (so the tracker's velocity estimates are
    non-zero and SCAT computes its density-rate term F_i); the robot and its
    neighbours stay at their initial positions.
    """
    node, sc = timing_node(controller, scenario, robot)
    period = node.period_us
    times = np.empty(steps, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(steps + 200):
        t_us = k * period
        node.set_position(t_us, float(sc.robots[robot, 0]), float(sc.robots[robot, 1]))
        node.set_detections(t_us, np.array([tr.position(t_us * 1e-6) for tr in sc.intruders]))
        for j in range(len(sc.robots)):  # keep the neighbours fresh
            s = node.slot_of(j + 1)
            if s >= 0:
                node.nbr_t_pos[s] = t_us
                node.nbr_t_cen[s] = t_us
        t0 = clock()
        node.control_now(t_us)
        t1 = clock()
        if k >= 200:
            times[k - 200] = t1 - t0
    return float(np.median(times)) / 1000.0


@njit(cache=False)
def _step_loop(n, records, i, pos_ok, t_us):  # pragma: no cover - compiled
    f = 0
    r = records[i]
    for _ in range(n):
        f = control_step(r, pos_ok, t_us)
    return f


def compiled_step_ns(controller: str, scenario: str = "9r3i", robot: int = 3, n: int = 2000, reps: int = 7) -> float:
    """Cost of the compiled control step alone (no Python call overhead), ns per step.

    Robot ``robot`` of ``scenario`` at its initial position, neighbours heard, the
    intruders at their start and moving (so SCAT's F_i term is computed); the median
    over ``reps`` batches of ``n`` steps run inside compiled code.
    """
    nd, sc = timing_node(controller, scenario, robot)
    for k in range(20):  # detections over time: the tracker estimates the intruders' velocities
        t = k * nd.period_us
        nd.set_detections(t, np.array([tr.position(t * 1e-6) for tr in sc.intruders]))
    nd.set_position(t, float(sc.robots[robot, 0]), float(sc.robots[robot, 1]))
    args = (nd.records, nd.index, True, t)
    _step_loop(1, *args)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter_ns()
        _step_loop(n, *args)
        times.append((time.perf_counter_ns() - t0) / n)
    return float(np.median(times))


#: The hot telemetry messages and the node's task that sends each.
TELEMETRY_TASKS = (("LOCAL_POSITION_NED", "position"), ("GLOBAL_POSITION_INT", "global_position"),
                   ("COVERAGE_STATE", "coverage"), ("HEARTBEAT", "heartbeat"))  # fmt: skip


def telemetry_task_us(calls: int = 3000, scenario: str = "9r3i", robot: int = 3) -> dict[str, dict[str, float]]:
    """Median cost of each hot telemetry task of one robot, µs per message, both ways: ``python``
    (pymavlink: ``protocol.codec.Encoder`` or ``heartbeat_send``, the path a signed node
    takes) and ``compiled`` (firmware.txframe's encoder, frame copied out as bytes). Both
    include the task's Python call and the hand-over to the radio (a sink that drops it);
    the two alternate call by call, so load affects them alike."""
    node, sc = timing_node("lloyd", scenario, robot)
    node.set_position(0, float(sc.robots[robot, 0]), float(sc.robots[robot, 1]))
    node.control_now(0)
    tel = node.telemetry
    clock = time.perf_counter_ns
    out: dict[str, dict[str, float]] = {}
    for msg, task in TELEMETRY_TASKS:
        run = getattr(tel, task)
        times = np.empty((2, calls), dtype=np.int64)
        for k in range(calls + 100):
            for way in (0, 1):
                tel.compiled = bool(way)
                t0 = clock()
                run(0)
                t1 = clock()
                if k >= 100:
                    times[way, k - 100] = t1 - t0
        tel.compiled = True
        out[msg] = {"python": float(np.median(times[0])) / 1000.0, "compiled": float(np.median(times[1])) / 1000.0}
    return out


@njit(cache=False)
def _encode_loop(n, which, buf, seqs, x):  # pragma: no cover - compiled
    o = 0
    for k in range(n):
        if which == 0:
            o = T.put_local_position_ned(buf, 0, seqs, 0, 4, 1, k, x, x, x, x, x, x)
        elif which == 1:
            o = T.put_global_position_int(buf, 0, seqs, 0, 4, 1, k, 473977420 + k, 85455940, 488000, 0, 12, -3, 0,
                                          65535)  # fmt: skip
        elif which == 2:
            o = T.put_coverage_state(buf, 0, seqs, 1, 4, 25, k, x, x, x, x, x, x, x, x, x, x, 0, 0, 8, 7, 1, 0)
        else:
            o = T.put_heartbeat(buf, 0, seqs, 0, 4, 1, 10, 8, 136, 0, 4)
    return o


def encoder_ns(n: int = 20000, reps: int = 7) -> dict[str, float]:
    """The compiled encoders alone, called from compiled code (as a compiled tick would): ns per
    frame, the median over ``reps`` batches of ``n`` frames."""
    buf = np.zeros(T.FRAME_MAX, dtype=np.uint8)
    seqs = np.zeros(2, dtype=np.uint8)
    x = np.float32(1.2345)
    out = {}
    for which, (msg, _) in enumerate(TELEMETRY_TASKS):
        _encode_loop(1, which, buf, seqs, x)
        times = []
        for _ in range(reps):
            t0 = time.perf_counter_ns()
            _encode_loop(n, which, buf, seqs, x)
            times.append((time.perf_counter_ns() - t0) / n)
        out[msg] = float(np.median(times))
    return out


def batched_tick_us(controller: str, scenario: str = "9r3i", ticks: int = 100, reps: int = 7) -> float:
    """The batched lockstep's control-rate work per robot-tick, µs: one ``firmware.batch.tick_batch``
    call per base tick over every robot of ``scenario`` (position and detections input, control
    task, velocity command, due hot streams written; the call's boundary included), as
    ``sitl/sim/lockstep.py`` makes it. Every robot's neighbours are heard, the intruders move;
    ``ticks`` consecutive ticks (100: every stream comes due at its rate), the median over
    ``reps`` of their mean, divided by the robots."""
    sc = load(scenario)
    n = len(sc.robots)
    nodes = [timing_node(controller, scenario, i)[0] for i in range(n)]
    records = new_records(nodes[0].records.dtype, n)
    for j, nd in enumerate(nodes):
        nd.adopt_record(records, j)
    robots = np.arange(n, dtype=np.int64)
    z = np.asarray(sc.robots, dtype=np.float32)
    z_ok = np.ones(n, dtype=np.bool_)
    period = nodes[0].period_us
    det = [np.array([[tr.position(k * period * 1e-6) for tr in sc.intruders]], dtype=np.float32)
           for k in range(ticks * (reps + 1))]  # fmt: skip
    u = np.zeros((n, 2), dtype=np.float32)
    tx = TxBuffer(n)
    clock = time.perf_counter_ns
    sums = []
    for rep in range(reps + 1):  # the first: warm-up
        total = 0
        for k in range(rep * ticks, (rep + 1) * ticks):
            t_us = k * period
            records["nbr_t_pos"][:] = records["nbr_t_cen"][:] = t_us  # the neighbours stay fresh
            d = det[k]
            t0 = clock()
            tick_batch(records, robots, t_us, k, z, z_ok, d, d.shape[1], _LIMIT32, u, tx.buf, tx.ends, tx.first,
                       tx.act)  # fmt: skip
            total += clock() - t0
        if rep:
            sums.append(total / (ticks * n))
    return float(np.median(sums)) / 1000.0


def _replay_cpu_s(run: Callable[[int], None], passes: int, reps: int, span_us: int) -> float:
    """Best of ``reps`` process CPU seconds for ``passes`` calls of ``run(offset_us)``, every
    offset later than the last (the receivers' clocks only go forward)."""
    best = float("inf")
    for rep in range(reps):
        t0 = time.process_time()
        for p in range(passes):
            run((1 + rep * passes + p) * span_us)
        best = min(best, time.process_time() - t0)
    return best


def receive_us(scenario: str = "25r4i", duration_s: float = 2.0, passes: int = 20,
               reps: int = 15) -> dict[str, float]:  # fmt: skip
    """What the receive task costs per datagram, µs: the datagrams the robots heard in a batched
    lockstep run of ``scenario``, replayed ``passes`` times into the same robots, best of
    ``reps`` in process CPU time (the machine is shared): ``radio_in_us``, robot 1's through
    FirmwareNode.radio_in, one call each; ``batched_us``, every batched robot's, one
    firmware.rxbatch call per base tick (Python hand-over included), per datagram."""
    sim = Simulation(load(scenario), RunOptions(duration_s=duration_s))
    sim.one_call = False  # every tick's deliveries through due_spans, where they are recorded
    ticks: list[tuple[int, list[tuple[int, bytes]]]] = []
    due_spans, addrs = sim.net.due_spans, sim.net.addrs

    def heard(t_us: int) -> tuple[bytes, np.ndarray] | None:
        spans = due_spans(t_us)
        if spans is not None:
            data, st = spans[0], spans[1].tolist()
            ticks.append((t_us, [(addrs[k], data[st[k] : st[k + 1]]) for k in range(len(addrs))
                                 if st[k + 1] > st[k]]))  # fmt: skip
        return spans

    sim.net.due_spans = heard  # type: ignore[method-assign]
    sim.run()
    records, robots = sim.batches[0]
    row = {i: j for j, i in enumerate(robots.tolist())}
    rx = BatchReceiver(records, [sim.nodes[i] for i in robots.tolist()])
    batched = [(t, [row[d] for d, _ in due if d in row], [x for d, x in due if d in row])
               for t, due in ticks]  # fmt: skip
    batched = [b for b in batched if b[1]]
    own = [(t, x) for t, due in ticks for d, x in due if d == 0]
    node, span = sim.nodes[0], int(duration_s * 1e6) + 1_000_000

    def one_by_one(off: int) -> None:
        for t, data in own:
            node.radio_in(t + off, data)

    def in_batches(off: int) -> None:
        for t, rows, datagrams in batched:
            rx.deliver(t + off, rows, datagrams)

    n_b = sum(len(r) for _, r, _ in batched)
    return {
        "radio_in_us": _replay_cpu_s(one_by_one, passes, reps, span) / (passes * len(own)) * 1e6,
        "radio_in_datagrams": len(own),
        "radio_in_bytes_mean": sum(len(x) for _, x in own) / len(own),
        "batched_us": _replay_cpu_s(in_batches, passes, reps, span) / (passes * n_b) * 1e6,
        "batched_datagrams": n_b,
    }
