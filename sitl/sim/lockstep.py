"""Lockstep SITL: one simulated clock for physics, firmware and radio.

Each base tick (the firmware's control period, 10 ms by default):

1. deliver every frame due at or before the tick (event queue, ordered by
   delivery time, then by send order);
2. hand each robot its sensor readings (noisy own position, noisy intruder
   detections) on the vehicle interface;
3. run each firmware's task table (control step, broadcasts);
4. integrate the vehicles (single integrator, eq. (1), speed limit, disturbance)
   and move the intruders;
5. at the ground station's sample rate, record truth and E_true.

Every random stream is a child of one seed (numpy SeedSequence), so a run is a
pure function of (scenario, controller, seed, options).

Batched (``RunOptions.batch``, the default): the robots whose base tick needs nothing of
Python beyond telemetry (ideal vehicle, no signing, not recorded, no fault, one clock)
keep their state records in one array per record layout, and step 3's position,
detections, control task and hot telemetry streams of all of them is one compiled call
(firmware.batch.tick_batch); only a robot with work for Python that tick (COVERAGE_TIMING,
a parameter list, a wrapped task) then runs the rest of its task table on its own.
Step 1's datagrams for those robots are one compiled call too (firmware.rxbatch: the
receive task of each robot in arrival order); the frames it hands back (PARAM, commands)
reach each robot's service at the place of their datagram in the tick's arrival order.
A control or receive task reads and writes only its own robot's record, and no frame is
delivered within a tick, so the bytes sent are those of the per-robot loop
(tests/sitl/test_batch.py).
"""

from __future__ import annotations
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numba
import numpy as np

from firmware.companion import POS_LIMIT_M
from firmware.batch import TickClock, TxBuffer, tick_batch
from firmware.node import FirmwareNode
from firmware.record import RecordingNode
from firmware.rxbatch import BatchReceiver
from firmware.state import new_records

from .fused import DELIVER, DONE, NEED_DRAWS, NEED_ROOM, O_ALL, O_END, O_ENTRIES, O_FOUND, O_HELD
from .fused import O_LAST, O_STATUS, O_TLOG, OVERFLOW, R_END, R_EVENTS, R_FOUND, R_GA, R_GB
from .fused import R_N, R_NA, R_NEED, R_NEV, R_NPY, R_SENDERS, R_STATUS, R_W, RX_SPECIAL, TICK
from .fused import FusedTick
from .network import GCS
from .worldkernels import integrate, sense32
from .scenario import Scenario
from .world import RunOptions, RunResult, SampleLog, World

__all__ = ["Simulation", "links_on", "load_kernels"]


#: Simulated seconds of the scratch run that loads a run's kernels (:meth:`Simulation.load_kernels`):
#: every compiled path of the loop is taken by then (a sample, the batched tick, deliveries to
#: the robots and the ground station over a link up to this slow).
LOAD_S = 0.25
#: The scratch run's robots at most (its first ones): a kernel's signature does not depend on
#: the swarm's size, and building a 250-robot Simulation again took longer than its loop.
LOAD_ROBOTS = 25
_LOADED: set[tuple] = set()  # the kinds of run whose kernels this process has loaded

_LIMIT = float(POS_LIMIT_M)  # what set_position and set_detections accept (firmware/companion.py)
_LIMIT32 = np.float32(POS_LIMIT_M)


def _frames_of(tx: TxBuffer, n: int, na: int,
               robots: np.ndarray) -> list[tuple[int, bytes, int, list[int], bool]]:  # fmt: skip
    """The robots with work for Python (``tx.act[:na]``) after a tick_batch that wrote ``n`` bytes
    into ``tx``: (robot, the tick's bytes, where its frames start, each frame's end, whether a
    Python task is due), its frames in the order they were written (none: start == ends, empty)."""
    data = tx.buf[:n].tobytes() if n else b""
    first = tx.first.tolist()
    ends = tx.ends[: first[-1]].tolist()
    rob = robots.tolist()
    out = []
    for a in tx.act[:na].tolist():
        j = ~a if a < 0 else a
        f, g = first[j], first[j + 1]
        out.append((rob[j], data, ends[f - 1] if f else 0, ends[f:g], a < 0))
    return out


def _discard(data: bytes) -> None:
    """A vehicle link nobody listens to (lockstep moves the vehicle from ``setpoint``)."""


@dataclass
class _Phases:
    """Wall nanoseconds per phase of the loop, from timers around each phase."""

    tx0: int  # the network's transmit timer at the start
    net: int = 0  # queueing and fan-out
    gcs: int = 0  # E_true samples
    rx: int = 0  # the ground station's receive, inside the delivery span
    fw: int = 0  # radio_in, sensor hand-over, ticks

    def charge(self, ns: dict[str, int]) -> None:
        """Wall nanoseconds spent per phase in one-call ticks (sitl/sim/fused.py)."""
        self.fw += ns["firmware"]
        self.net += ns["network"]
        self.gcs += ns["groundstation"]  # the world's share: what the phases leave

    def seconds(self, transmit_ns: int, wall: float) -> dict[str, float]:
        """``RunResult.phases_s``. The ground station's receive timer ran inside the delivery
        span, the network's transmit timer inside the robots' ticks: each moves to its own phase."""
        tx = transmit_ns - self.tx0
        out = {"firmware": (self.fw - self.rx - tx) * 1e-9, "network": (self.net + tx) * 1e-9,
               "groundstation": (self.gcs + self.rx) * 1e-9}  # fmt: skip
        out["world"] = max(0.0, wall - sum(out.values()))
        return out


def links_on(links: dict[str, object]) -> tuple[tuple[str, bool], ...]:
    """Which of a run's link settings (``RunOptions.links``) are on, not their values: what of
    them decides the kernels a run calls."""
    return tuple(sorted((k, v is not None and v is not False and v != 0) for k, v in links.items()))


def _kernel_kind(sc: Scenario, opt: RunOptions) -> tuple | None:
    """What decides which compiled kernels (and which of their signatures) a run calls: the
    scenario, law, parameters, which link settings are on, signing, faults, recording, batching,
    vehicles and clocks; not the seed, the values of the link settings or the duration. None:
    unknown (a link factory: its models are the caller's)."""
    if opt.link_factory is not None:
        return None
    params = tuple(sorted({**sc.params, **opt.params}.items()))
    signed = opt.signing is not None or sc.signing is not None
    faults = tuple(f.spec() for f in (*sc.faults, *opt.faults))
    clocks = sc.clock_offset_ms > 0 or sc.clock_drift_ppm > 0
    return (sc.name, opt.controller or sc.controller, params, links_on(opt.links), signed, faults,
            opt.batch, opt.record_dir is not None, tuple(sc.autopilots or ()), clocks)  # fmt: skip


def _fewer_robots(sc: Scenario, opt: RunOptions) -> Scenario:
    """``sc`` with its first :data:`LOAD_ROBOTS` robots, for a scratch run; ``sc`` itself when
    it has no more, or when something names robots by sysid (faults, link overrides,
    partitions) or gives each its own vehicle."""
    plan = sc.link_plan
    if (len(sc.robots) <= LOAD_ROBOTS or sc.faults or opt.faults or sc.autopilots or plan.overrides
            or plan.partitions.windows):  # fmt: skip
        return sc
    k = LOAD_ROBOTS
    return replace(sc, robots=sc.robots[:k], link_plan=replace(plan, n_robots=k, _cache={}))


def load_kernels(sc: Scenario, opt: RunOptions | None = None, one_call: bool = True) -> float:
    """Load (or compile) every kernel the loop of a run of ``sc`` with ``opt`` calls, so that its
    loop's wall time is the loop's; returns the wall seconds it took (0.0: loaded already). A
    scratch run does it: another Simulation of the same scenario (its first
    :data:`LOAD_ROBOTS` robots: :func:`_fewer_robots`) and options, without files, over the
    first :data:`LOAD_S` simulated seconds, however short the run (a later, longer run of its
    kind loads nothing); nothing of it reaches the run (its state, streams and files are its
    own). Once per kind of run (:func:`_kernel_kind`, and whether its tick may be one call:
    ``Simulation.one_call``) and process;
    never with a link factory (its links may count their uses) or without JIT (nothing to load)."""
    opt = opt or RunOptions()
    kind = _kernel_kind(sc, opt)
    if kind is None or (kind, one_call) in _LOADED or numba.config.DISABLE_JIT:
        return 0.0
    t0 = time.perf_counter()
    batch = opt.batch and opt.record_dir is None  # a recording node runs on its own path
    scratch = Simulation(_fewer_robots(sc, opt), replace(opt, out_dir=None, record_dir=None, duration_s=LOAD_S,
                                                         batch=batch))  # fmt: skip
    scratch.net.expand_max = 0  # its deliveries by the compiled fan-out, as a big swarm's are
    scratch.one_call = one_call
    scratch._run()  # the loop alone: it loads what it calls
    _LOADED.add((kind, one_call))
    return time.perf_counter() - t0


class Simulation(World):
    """A scenario instantiated for lockstep: the world and N firmware nodes on its radio network."""

    _tx: list[TxBuffer] | None = None  # each batch's transmit buffer (made at the first tick)
    _clock: TickClock | None = None  # the batched robots' tick count (made at the first tick)
    _rx_for: object = None  # the batches the batched receive was planned for (_rx_plan)
    _batched_all = False  # every robot is in a batch (set with _tx)
    one_call = True  # the base tick in one compiled call where the run allows it (sitl/sim/fused.py)
    fused: FusedTick | None = None  # the run's one-call tick (None: the tick in steps)

    def __init__(self, sc: Scenario, opt: RunOptions | None = None) -> None:
        opt = opt or RunOptions()
        super().__init__(sc, opt)
        n, fm = self.n, self.mission
        # Robots with a simulated autopilot talk to it in bytes on their vehicle link: what the
        # node sends collects in veh_out[i] (to the autopilot), what the autopilot sends in ap_out[i].
        self.veh_out: list[list[bytes]] = [[] for _ in range(n)]
        self.ap_out: list[list[bytes]] = [[] for _ in range(n)]
        self.aps = [self.make_autopilot(i, self.ap_out[i].append) for i in range(n)]
        vouts = [_discard if ap is None else self.veh_out[i].append for i, ap in enumerate(self.aps)]
        self.faults = self._fault_plan(opt)
        if opt.record_dir is not None:
            opt.record_dir.mkdir(parents=True, exist_ok=True)
            meta = {"scenario": sc.name, "seed": self.seed}
            # The setpoint stream is recorded and replayed too; a signed recording holds the
            # signing parameters and a key fingerprint, never the key.
            self.nodes = [RecordingNode(opt.record_dir / f"robot-{i + 1}.swcrec", i + 1, fm, self._sender(i),
                                        self.node_params(i), boot_us=self.clock_offset_us[i], vehicle_out=vouts[i], meta=meta,
                                        signing=self.signing_for(i + 1))
                          for i in range(n)]  # fmt: skip
        else:
            # Not warmed one by one: load_kernels loads what the loop calls (a batched robot
            # never calls the per-robot kernels).
            self.nodes = [FirmwareNode(i + 1, fm, self._sender(i), self.node_params(i),
                                       boot_us=self.clock_offset_us[i],
                                       signing=self.signing_for(i + 1),
                                       vehicle_out=None if self.aps[i] is None else vouts[i], warm=False)
                          for i in range(n)]  # fmt: skip
        assert self.nodes[0].period_us == self.period_us
        self._batch_on = opt.batch
        self._opt = opt
        self.kernel_load_s = 0.0  # set by run(): load_kernels' wall time
        self.batches: list[tuple[np.ndarray, np.ndarray]] = []  # set when the run starts (_batch)
        self.batched = np.zeros(n, dtype=bool)

    def load_kernels(self) -> float:
        """:func:`load_kernels` of this run (its scenario and options)."""
        return load_kernels(self.sc, self._opt, self.one_call)

    def _batch(self) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
        """Move the state records of the robots the batched step can take into one array per
        record layout: [(records, robot index of each row)], and which robots those are. Done
        when the run starts, so a control task wrapped before (FirmwareNode.wrap_task) is seen.
        A swarm with simulated autopilots runs robot by robot (their byte exchange orders the tick)."""
        batched = np.zeros(self.n, dtype=bool)
        if (not self._batch_on or any(self.clock_offset_us) or any(self.clock_drift_ppm)
                or any(ap is not None for ap in self.aps)):  # fmt: skip
            return [], batched
        fp = self.faults
        groups: dict[np.dtype, list[int]] = {}
        for i, node in enumerate(self.nodes):
            if (type(node) is FirmwareNode and node.batchable and self.aps[i] is None and node.ticks == 0
                    and (fp is None or not fp.touches_robot(i))):  # fmt: skip
                groups.setdefault(node.records.dtype, []).append(i)
        batches = []
        for dtype, robots in groups.items():
            records = new_records(dtype, len(robots))
            for j, i in enumerate(robots):
                self.nodes[i].adopt_record(records, j)
            batches.append((records, np.array(robots, dtype=np.int64)))
            batched[robots] = True
        return batches, batched

    def _sender(self, i: int) -> Callable[[bytes], None]:
        """Robot i's radio transmitter; with faults, silent while it is dead or its radio is."""
        send = self.net.sender(i)
        fp = self.faults
        if fp is None or not fp.touches_robot(i):
            return send
        net = self.net

        def gated(frame: bytes) -> None:
            t = net.now_us
            if fp.alive(i, t) and fp.radio_ok(i, t):
                send(frame)

        return gated

    def _faulted_tick(self, i: int, node: FirmwareNode, t_us: int, x: float, y: float, det: np.ndarray,
                      local: Callable[[int, int], int] | None) -> np.ndarray:  # fmt: skip
        """One base tick of an ideal-vehicle robot a fault touches: a dead (or not yet booted)
        robot neither ticks nor moves; without GPS it gets no position, without its detector
        no detections. Returns its velocity command."""
        fp = self.faults
        if not fp.alive(i, t_us):
            if local is not None:  # its clock runs on: it boots at the tick due now, not all missed ticks
                node.ticks = (local(i, t_us) - self.clock_offset_us[i]) // self.period_us + 1
            return np.zeros(2)
        gps, seen = fp.gps_ok(i, t_us), fp.detect_ok(i, t_us)
        no_det = det[:0]
        ticks = [t_us]
        if local is not None:
            ticks = []
            while (node.ticks + len(ticks)) * self.period_us <= local(i, t_us) - self.clock_offset_us[i]:
                ticks.append(self.clock_offset_us[i] + (node.ticks + len(ticks)) * self.period_us)
        for t in ticks:
            if gps:
                node.set_position(t, x, y)
            node.set_detections(t, det if seen else no_det)
            node.tick(t)
        return node.setpoint

    def _apply_autopilot_faults(self, t_us: int) -> None:
        """``autopilot`` and ``gps`` faults of robots with a simulated autopilot, as its own faults."""
        fp = self.faults
        for i, ap in enumerate(self.aps):
            if ap is not None and fp.touches_robot(i):
                ap.set_fault("silent", not fp.autopilot_ok(i, t_us))
                ap.set_fault("gps", not fp.gps_ok(i, t_us))

    def _local(self, i: int, t: int) -> int:
        """Robot i's clock (us) at world time t: boot offset plus a rate error in ppm."""
        return self.clock_offset_us[i] + t + int(round(t * self.clock_drift_ppm[i] * 1e-6))

    def run(self, progress: Callable[[float], None] | None = None) -> RunResult:
        """Run the scenario to its end, one base tick at a time (the module's steps 1 to 5),
        its kernels loaded first (:meth:`load_kernels`, ``RunResult.kernel_load_s``); the
        result's ``wall_s`` is the loop's."""
        self.kernel_load_s = self.load_kernels()
        return self._run(progress)

    def _run(self, progress: Callable[[float], None] | None = None) -> RunResult:
        net, fp, clock = self.net, self.faults, time.perf_counter_ns
        n_ticks = int(round(self.duration_s / self.dt))
        rec = SampleLog(n_ticks // self.sample_div + 1, self.n, len(self.sc.intruders))
        ph = _Phases(tx0=net.transmit_ns)
        clocks = any(self.clock_offset_us) or any(self.clock_drift_ppm)
        local = self._local if clocks else None
        aps_any = any(ap is not None for ap in self.aps)
        z = self.z
        self.batches, self.batched = self._batch()
        self._batched = self.batched.tolist()
        period_us, div, intruders, deliver = self.period_us, self.sample_div, self.intruder_arrays, self._deliver
        self._wind2 = self.wind[None]
        fz = self.fused = self._fused() if fp is None and local is None and not aps_any else None
        step = self._fused_step
        # Runs of base ticks between two samples in one call, where no input of theirs is drawn
        # (noise, gusts) and no sink takes each tick's frames
        runs = fz is not None and self.noise_m == 0.0 and self.detect_noise_m == 0.0 \
            and self.disturbance_mps == 0.0  # fmt: skip
        skip_to = 0
        wall0 = time.perf_counter()
        for k in range(n_ticks + 1):
            if k < skip_to:
                continue
            t_us = k * period_us
            t_s = t_us * 1e-6
            net.now_us = t_us
            if fz is None:
                deliver(t_us, local, ph)
                xy = intruders(t_s)
            else:  # deliver, tick and move in one call, but around a sample (it sees before the tick)
                xy = intruders(t_s)
                z_next = step(fz, t_us, k, z, xy, True, k < n_ticks and k % div != 0, ph)
            if k % div == 0 and (fp is None or fp.gcs_ok(t_us)):
                g0 = clock()
                intr = xy[0]  # intruders_at(t_s)
                rec.add(t_s, self.gcs.sample(t_s, z if fp is None else z[fp.alive_mask(t_us)], intr), z, intr)
                ph.gcs += clock() - g0  # E over live robots
                if progress is not None:
                    progress(t_s / self.duration_s)
            if k == n_ticks:
                break
            if fz is not None:
                if k % div == 0:
                    if runs and self.gcs.sink is None and net.idle:  # to the next sample, in one call
                        z, skip_to = self._fused_run(fz, k, min(k + div, n_ticks), z, ph)
                        net.positions = z
                        continue
                    z_next = step(fz, t_us, k, z, xy, False, True, ph)
                z = net.positions = z_next
                continue
            zm, det = self._sense(z, xy)
            c0 = clock()
            if aps_any:
                if fp is not None:
                    self._apply_autopilot_faults(t_us)
                z = self._step_autopilots(t_us, z, zm, det, local)
                ph.fw += clock() - c0
            else:
                u = self._tick_robots(t_us, zm, det, local)
                ph.fw += clock() - c0
                z = self._move(z, u)
            net.positions = z
        wall = time.perf_counter() - wall0
        self.z = z
        if fz is not None:
            ph.charge(fz.charge())
        return self._finish(rec, n_ticks * self.dt, wall, ph)

    def _fused(self) -> FusedTick | None:
        """The one-call tick of this run (sitl/sim/fused.py), or None when its tick needs more:
        the run has one batch of every robot, links that pass frames through
        (RadioNetwork.passes_through) and a ground station that hears in its compiled pass;
        faults, clocks and autopilots were ruled out by the caller. Off without JIT (nothing to
        compile) or when :attr:`one_call` is False."""
        if (not self.one_call or numba.config.DISABLE_JIT or len(self.batches) != 1
                or not self.batched.all() or not self.gcs.hears_compiled):  # fmt: skip
            return None
        banked = None if self.net.passes_through else self.net.banked_through
        if banked is None and not self.net.passes_through:
            return None
        self._tick_setup(0)
        self._rx_plan()
        if len(self._rx) != 1 or self._rx_rest != [self.n]:  # a robot takes datagrams in Python
            return None
        records, robots = self.batches[0]
        return FusedTick(records, robots, self._tx[0], self._rx[0], self.net, self.gcs,  # type: ignore[index]
                         _LIMIT, _LIMIT32, self.vmax, self.dt, banked, self.sample_div)  # fmt: skip

    def _fused_step(self, fz: FusedTick, t_us: int, k: int, z: np.ndarray, xy: tuple[np.ndarray, np.ndarray],
                    deliver: bool, tick: bool, ph: _Phases) -> np.ndarray:  # fmt: skip
        """Base tick ``k`` (time ``t_us``) in :func:`~sitl.sim.fused.fused_tick`: with
        ``deliver`` the deliveries (the frames ``fz`` holds, else the network's on the per-step
        path), with ``tick`` the robots' tick and the vehicles' move from ``z``; returns the
        positions moved to (``z`` without ``tick``). What the call hands back is finished here
        as the per-step path does it (module docstring of sitl/sim/fused.py)."""
        stage = TICK if tick else 0
        if deliver:
            if fz.held:
                stage |= DELIVER
            else:
                self._deliver(t_us, None, ph)  # what the network holds (nothing, or Python's)
        if tick:
            zm, det = self._sense(z, xy)
            d = self._wind2 if self.disturbance_mps == 0.0 else np.ascontiguousarray(self.disturbance())
            z_next = np.empty_like(z)
        else:
            zm, det, d, z_next = z, fz.det0, self._wind2, z
        self._fused_calls(fz, stage, t_us, k, zm, det, z, d, z_next, ph)
        return z_next

    def _fused_calls(self, fz: FusedTick, stage: int, t_us: int, k: int, zm: np.ndarray,
                     det: np.ndarray, z: np.ndarray, d: np.ndarray, z_next: np.ndarray, ph: _Phases,
                     r: list[int] | None = None) -> None:  # fmt: skip
        """The calls of base tick ``k``'s ``stage`` (:meth:`_fused_step`), and what each hands
        back; ``r``: the results of a first call made already (by :func:`~sitl.sim.fused.fused_ticks`)."""
        clock, gcs = time.perf_counter_ns, self.gcs
        res, kernel = fz.res, fz.kernel
        fz.refresh()
        while stage:
            if r is None:
                c0 = clock()
                kernel(stage, t_us, k, fz.held, (gcs.tlog_epoch_us + t_us) & ~3, 0, zm, det, z, d,
                       z_next, *fz.args)  # fmt: skip
                fz.wall_ns += clock() - c0
                r = res.tolist()
            st = r[R_STATUS]
            if st == NEED_ROOM:
                fz.grow(r[R_NEED])
                r = None
                continue
            if st == NEED_DRAWS:  # the lossy links' next uniforms, from their own generators
                fz.bank.refill(r[R_NEED])  # type: ignore[union-attr]
                r = None
                continue
            if st == OVERFLOW:
                raise RuntimeError("transmit buffer too small for the batch's frames")
            if stage & DELIVER:
                fz.held = 0
                c0 = clock()
                if fz.bank is not None:  # the queue entries the lossy frames made
                    self.net.count_block(r[R_EVENTS])
                if st != DONE:  # the rest of the deliveries on the per-step path, then the tick
                    data = fz.fo_out[: r[R_END]].tobytes()
                    starts = fz.fo_starts.tolist()
                    if st == RX_SPECIAL:
                        self._hand_backs(t_us, data, starts, None, ph)
                    else:  # GCS_LATER: longer than the station's scratch
                        self._deliver_one(t_us, GCS, data[starts[-2] : starts[-1]], None, ph)
                    ph.fw += clock() - c0
                    fz.refresh()
                    stage &= ~DELIVER
                    r = None
                    continue
                a, b = r[R_GA], r[R_GB]
                if b > a:
                    gcs.accounted(t_us, r[R_W], r[R_NEV], r[R_SENDERS])
                    gcs.heard(t_us, lambda: fz.fo_out[a:b].tobytes(), r[R_FOUND])
                ph.gcs += clock() - c0
            if stage & TICK:
                self._ticked(fz, r, t_us, k, ph)
            break

    def _ticked(self, fz: FusedTick, r: list[int], t_us: int, k: int, ph: _Phases) -> None:
        """After base tick ``k``'s one-call tick (results ``r``): its frames held for the next
        call, or handed to the network (a Python task due, something on the air already)."""
        na = r[R_NA]
        if na:
            npy = r[R_NPY]
            if npy or not self.net.idle:  # after what is on the air, or Python's turn
                c0 = time.perf_counter_ns()
                self._hand_on(t_us, r[R_N], na, npy)
                ph.fw += time.perf_counter_ns() - c0
            else:
                fz.held = na
                if fz.bank is None:  # one block's entry (lossy ones: on delivery)
                    self.net.count_block()
        self._clock.ticks = k + 1  # type: ignore[union-attr]

    def _fused_run(self, fz: FusedTick, k0: int, kend: int, z: np.ndarray,
                   ph: _Phases) -> tuple[np.ndarray, int]:  # fmt: skip
        """Base ticks ``k0`` (its deliveries and sample done) to ``kend`` - 1 in one call
        (:func:`~sitl.sim.fused.fused_ticks`; their intruders from one compiled call,
        World.intruder_detections), on a run without noise, disturbance or sink. A tick the
        call stopped at is finished as :meth:`_fused_calls` finishes its own. Returns the
        positions at the first tick not run, and that tick."""
        clock, gcs, period, n_t = time.perf_counter_ns, self.gcs, self.period_us, kend - k0
        dets = self.intruder_detections(k0, n_t)  # each tick's (1, m, 2), as _sense hands it over
        zs, out, res = fz.zs, fz.out, fz.res
        zs[0] = z
        fz.refresh()
        c0 = clock()
        fz.run_kernel(n_t, k0, period, gcs.tlog_epoch_us, fz.held, fz.senders(), zs, dets,
                      self._wind2, out, res, *fz.run_args)  # fmt: skip
        fz.wall_ns += clock() - c0
        o = out.tolist()
        end, i = o[O_END], o[O_LAST]
        k = k0 + i  # the last tick called
        t_us = k * period
        g0 = clock()
        gcs.accounted(t_us, o[O_TLOG], 0, fz.senders(), fz.tlog_run_view)  # the ticks' tlog records
        gcs.heard(t_us, b"", o[O_FOUND])
        ph.gcs += clock() - g0
        self.net.count_block(o[O_ENTRIES])
        fz.held = o[O_HELD]
        if end == O_ALL:
            self._clock.ticks = kend  # type: ignore[union-attr]
            return zs[n_t].copy(), kend
        # The tick it stopped at, finished here at its own time
        self.net.now_us = t_us
        r = res.tolist()
        self._clock.ticks = k  # type: ignore[union-attr]
        stage = TICK | (DELIVER if fz.held and i else 0)
        z_next = zs[i + 1].copy()
        if end == O_STATUS:
            self._fused_calls(fz, stage, t_us, k, zs[i], dets[i], zs[i], self._wind2, z_next, ph, r)
            return z_next, k + 1
        if stage & DELIVER:  # its ground station's changes (its tlog records are written)
            fz.held = 0
            gcs.accounted(t_us, 0, r[R_NEV], r[R_SENDERS])
            if fz.bank is not None:
                self.net.count_block(r[R_EVENTS])
        self._ticked(fz, r, t_us, k, ph)
        return z_next, k + 1

    def _deliver(self, t_us: int, local: Callable[[int, int], int] | None, ph: _Phases) -> None:
        """Step 1: each receiver takes the datagrams due this tick in one pass, in arrival order.
        The batched robots' datagrams go to the compiled receive task in one call per batch
        (:meth:`_deliver_batched`); the ground station and the other robots take theirs here."""
        net, clock = self.net, time.perf_counter_ns
        c0 = clock()
        spans = net.due_spans(t_us)
        c1 = clock()
        ph.net += c1 - c0
        if spans is None:
            return
        if self._rx_for is not self.batches:
            self._rx_plan()
        data, starts = spans
        st = starts.tolist()
        addrs = net.addrs
        if not (self._rx and self._deliver_batched(t_us, data, starts, st, local, ph)):
            for k in self._rx_rest:
                a, b = st[k], st[k + 1]
                if b > a:
                    self._deliver_one(t_us, addrs[k], data[a:b], local, ph)
        ph.fw += clock() - c1

    def _deliver_one(self, t_us: int, dst: int, data: bytes,
                     local: Callable[[int, int], int] | None, ph: _Phases) -> None:  # fmt: skip
        """One datagram to the ground station or to a robot on its own path."""
        fp = self.faults
        if dst == GCS:
            if fp is None or fp.gcs_ok(t_us):
                g0 = time.perf_counter_ns()
                self.gcs.hear(t_us, data)
                ph.rx += time.perf_counter_ns() - g0
        elif fp is None or fp.alive(dst, t_us):
            self.nodes[dst].radio_in(t_us if local is None else local(dst, t_us), data)

    def _rx_plan(self) -> None:
        """Which robots the batched receive takes (a batched robot whose radio_in is the node's
        own: FirmwareNode.rx_batchable), one firmware.rxbatch.BatchReceiver per batch.
        ``_rx_slot[dst]`` is (batch, row) or None; it has one more entry, None, which GCS (-1)
        indexes. ``_rx_rest``: the other receivers' indices (the network's: robot i is i, the
        ground station N), in address order."""
        self._rx_for = self.batches
        self._rx: list[BatchReceiver] = []
        self._rx_batches: list[tuple[np.ndarray, np.ndarray]] = []
        self._rx_slot: list[tuple[int, int] | None] = [None] * (self.n + 1)
        for records, robots in self.batches:
            nodes = [self.nodes[i] for i in robots.tolist()]
            nodes = [nd if nd.rx_batchable else None for nd in nodes]
            if not any(nodes):
                continue
            for j, i in enumerate(robots.tolist()):
                if nodes[j] is not None:
                    self._rx_slot[i] = (len(self._rx), j)
            self._rx.append(BatchReceiver(records, nodes))
            self._rx_batches.append((records, robots))
        self._rx_rest = [k for k, a in enumerate(self.net.addrs) if self._rx_slot[a] is None]

    def _deliver_batched(self, t_us: int, data: bytes, starts: np.ndarray, st: list[int],
                         local: Callable[[int, int], int] | None, ph: _Phases) -> bool:  # fmt: skip
        """The batched robots' datagrams of the tick's deliveries (receiver k's at
        ``data[st[k]:st[k + 1]]``; ``starts`` the same offsets as an array), one compiled call
        per batch (comms.rx_spans: each robot's datagram, what its radio_in would do). No other
        delivery reads or writes a batched robot's record, so only the Python side effects
        need their order: when a robot's datagram handed frames back (PARAM, commands), every
        delivery of the tick runs here in arrival order, those frames handled (and, after
        them, its later datagrams delivered) at the place of their datagram; returns True then
        (the tick's deliveries are done), False if the others are still to be delivered."""
        special = 0
        for rx, (_, robots) in zip(self._rx, self._rx_batches, strict=True):
            special += rx.deliver_spans(t_us, data, starts, robots)
        if not special:
            return False
        self._hand_backs(t_us, data, st, local, ph)
        return True

    def _hand_backs(self, t_us: int, data: bytes, st: list[int],
                    local: Callable[[int, int], int] | None, ph: _Phases) -> None:  # fmt: skip
        """The rest of a tick's deliveries (:meth:`_deliver_batched`) after a batched receive
        handed frames back: in arrival order, each datagram's frames handed on (and a robot's
        later datagrams delivered) at the place of their datagram, the other receivers'
        datagrams delivered on their path."""
        slots, rxs, addrs = self._rx_slot, self._rx, self.net.addrs
        seen = [0] * len(rxs)
        for k in range(len(st) - 1):
            a, b = st[k], st[k + 1]
            if b == a:
                continue
            dst = addrs[k]
            s = slots[dst]
            if s is None:
                self._deliver_one(t_us, dst, data[a:b], local, ph)
                continue
            e = seen[s[0]]
            seen[s[0]] = e + 1
            rxs[s[0]].hand_back(t_us, e, data[a:b])  # nothing owed unless n_pend[e] != 0

    def _sense(self, z: np.ndarray, xy: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Step 2: each robot's noisy own position ((N, 2) float64) and its detections
        (float32, (N, m, 2), or (1, m, 2) shared by all without detection noise) of the
        intruders at ``xy`` (:meth:`intruder_arrays`: float64 truth, the sensors' float32)."""
        zm = z + self.rng_pos.normal(0.0, self.noise_m, z.shape) if self.noise_m > 0 else z
        if self.detect_noise_m > 0:  # every robot's detector has its own noise
            intr = xy[0]
            det = (intr + self.rng_det.normal(0.0, self.detect_noise_m, (self.n, *intr.shape))).astype(np.float32)
        else:  # the sensors' float32, converted once (as intruders_at(t).astype(np.float32))
            det = xy[1]
        return zm, det

    def _per_robot(self, zm: np.ndarray, det: np.ndarray) -> tuple[list, np.ndarray | tuple]:
        """The sensor readings as the per-robot path hands them over: a list of (x, y), one
        detection array per robot."""
        return zm.tolist(), det if len(det) == self.n else (det[0],) * self.n

    def _tick_robots(self, t_us: int, zm: np.ndarray, det: np.ndarray,
                     local: Callable[[int, int], int] | None) -> np.ndarray:  # fmt: skip
        """Step 3 with ideal vehicles: every firmware's task table; returns the velocity commands.
        The batched robots' position, detections, control task, velocity command and hot streams
        first, in one compiled call each batch (firmware.batch.tick_batch); then, in sysid order,
        a batched robot with frames hands them to the network and one with a Python task due runs
        the rest of its table, and the others tick robot by robot. With one batch of every robot,
        the frames of consecutive robots go to the network in one call
        (RadioNetwork.transmit_block), cut after a robot that runs Python (:meth:`_tick_all`)."""
        u = np.empty((self.n, 2), dtype=np.float32)  # the firmware's commands, float32 as they are
        txs = self._tx
        if self.batches and (txs is None or len(txs) != len(self.batches)):
            self._tick_setup(t_us)
        nodes, k1, clock = self.nodes, t_us // self.period_us + 1, self._clock
        if self._batched_all and len(self.batches) == 1:
            self._tick_all(t_us, zm, det, u)
            clock.ticks = k1
            return u.astype(np.float64)
        work = self._tick_batches(t_us, zm, det, u) if self.batches else []
        send = self.net.transmit_frames  # a batched robot's radio: the network (_sender, no fault)
        if self._batched_all:
            for i, data, start, ends, py in work:
                if ends:
                    send(i, data, start, ends)
                if py:
                    nodes[i].tick_after_control(t_us)
            clock.ticks = k1
            return u.astype(np.float64)
        fp, batched = self.faults, self._batched
        zm, det = self._per_robot(zm, det)
        todo = {w[0]: w for w in work}
        for i, node in enumerate(nodes):
            if batched[i]:
                w = todo.get(i)
                if w is not None:
                    if w[3]:
                        send(i, w[1], w[2], w[3])
                    if w[4]:
                        node.tick_after_control(t_us)
                continue
            x, y = zm[i]
            if fp is not None and fp.touches_robot(i):
                u[i] = self._faulted_tick(i, node, t_us, x, y, det[i], local)
                continue
            if local is None:
                node.set_position(t_us, x, y)
                node.set_detections(t_us, det[i])
                node.tick(t_us)
            else:  # the robot's own clock: 0, 1 or 2 of its ticks fall in this world tick
                while node.ticks * self.period_us <= local(i, t_us) - self.clock_offset_us[i]:
                    t_loc = self.clock_offset_us[i] + node.ticks * self.period_us
                    node.set_position(t_loc, x, y)
                    node.set_detections(t_loc, det[i])
                    node.tick(t_loc)
            u[i] = node.setpoint
        if clock is not None:
            clock.ticks = k1
        return u.astype(np.float64)

    def _tick_setup(self, t_us: int) -> None:
        """At the first batched tick (time ``t_us``): each batch's transmit buffer, the sensor
        arrays, the batched robots' one tick clock."""
        self._tx = [TxBuffer(len(records)) for records, _ in self.batches]
        self._batched_all = bool(self.batched.all())
        self._rob = [robots.tolist() for _, robots in self.batches]
        self._z32 = np.zeros((self.n, 2), dtype=np.float32)
        self._z_ok = np.zeros(self.n, dtype=np.bool_)
        self._clock = TickClock(t_us // self.period_us)  # every batched robot's tick count
        for i in np.flatnonzero(self.batched).tolist():
            self.nodes[i].follow_clock(self._clock)

    def _sensed(self, zm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The batched tick's positions: float32, and whether each passes set_position's check
        (in float64; NaN: not), in arrays made once."""
        sense32(zm, _LIMIT, self._z32, self._z_ok)
        return self._z32, self._z_ok

    def _tick_all(self, t_us: int, zm: np.ndarray, det: np.ndarray, u: np.ndarray) -> None:
        """Step 3 when one batch holds every robot: its compiled tick, then in row (sysid) order
        the frames of each run of robots in one network call (RadioNetwork.transmit_block), a run
        ending with the hot frames of a robot with a Python task due, whose table's rest
        (FirmwareNode.tick_after_control) then runs."""
        (records, robots), tx = self.batches[0], self._tx[0]  # type: ignore[index]
        z32, z_ok = self._sensed(zm)
        n, na, npy = tick_batch(records, robots, t_us, t_us // self.period_us, z32, z_ok, det,
                                det.shape[1], _LIMIT32, u, tx.buf, tx.ends, tx.first,
                                tx.act)  # fmt: skip
        if n < 0:
            raise RuntimeError("transmit buffer too small for the batch's frames")
        if na:
            self._hand_on(t_us, n, na, npy)

    def _hand_on(self, t_us: int, n: int, na: int, npy: int) -> None:
        """After the one batch's tick (:meth:`_tick_all`) wrote ``n`` bytes and ``na`` rows of
        work, ``npy`` of them with a Python task due: in row order, the frames of each run of
        robots in one network call, a run ending with the hot frames of a robot with a Python
        task due, whose table's rest then runs."""
        tx = self._tx[0]  # type: ignore[index]
        act = tx.act[:na].tolist()
        first = tx.first.tolist()
        ends = tx.ends[: first[-1]].tolist()
        data = tx.buf[:n].tobytes()
        rob = self._rob[0]
        block = self.net.transmit_block
        if not npy:  # every row in act has frames and nothing else
            f = first[act[0]]
            block([rob[j] for j in act], data, ends[f - 1] if f else 0, ends,
                  [first[j] for j in act] + [first[act[-1] + 1]])  # fmt: skip
            return
        nodes = self.nodes
        run: list[int] = []
        for a in act:
            if a >= 0:
                run.append(a)
                continue
            j = ~a
            if first[j + 1] > first[j]:  # its hot frames close the run, its Python tasks' follow
                run.append(j)
            if run:
                f = first[run[0]]
                block([rob[j] for j in run], data, ends[f - 1] if f else 0, ends,
                      [first[j] for j in run] + [first[run[-1] + 1]])  # fmt: skip
                run = []
            nodes[rob[j]].tick_after_control(t_us)
        if run:
            f = first[run[0]]
            block([rob[j] for j in run], data, ends[f - 1] if f else 0, ends,
                  [first[j] for j in run] + [first[run[-1] + 1]])  # fmt: skip

    def _tick_batches(self, t_us: int, zm: np.ndarray, det: np.ndarray,
                      u: np.ndarray) -> list[tuple[int, bytes, int, list[int], bool]]:  # fmt: skip
        """The batches' compiled tick (writes the batched robots' rows of ``u``, float32); returns the
        robots with work for Python this tick, in sysid order, each with its frames in order
        (:func:`_frames_of`)."""
        tick = t_us // self.period_us
        z32, z_ok = self._sensed(zm)
        work: list[tuple[int, bytes, int, list[int], bool]] = []
        txs: list[TxBuffer] = self._tx  # type: ignore[assignment]
        for (records, robots), tx in zip(self.batches, txs, strict=True):
            n, na, _ = tick_batch(records, robots, t_us, tick, z32, z_ok, det, det.shape[1],
                                  _LIMIT32, u, tx.buf, tx.ends, tx.first, tx.act)  # fmt: skip
            if n < 0:
                raise RuntimeError("transmit buffer too small for the batch's frames")
            if na:
                work += _frames_of(tx, n, na, robots)
        if len(self.batches) > 1:
            work.sort(key=lambda w: w[0])
        return work

    def _move(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Step 4, ideal vehicles: single integrator (eq. (1)) with the vehicle's own speed limit."""
        d = self._wind2 if self.disturbance_mps == 0.0 else self.disturbance()  # (1, 2): the wind alone
        return integrate(z, u, d, self.vmax, self.dt)

    def _finish(self, rec: SampleLog, duration_s: float, wall: float, ph: _Phases) -> RunResult:
        """Close the ground station's files and the recordings; the run's result."""
        gcs, fp = self.gcs, self.faults
        gcs.close()
        for node in self.nodes:
            if isinstance(node, RecordingNode):
                node.close()
        return RunResult(
            scenario=self.sc.name, controller=self.controller, seed=self.seed, duration_s=duration_s,
            **rec.series(), wall_s=wall, link=gcs.link_summary(), nodes=self.nodes, signing=gcs.signing_summary(),
            phases_s=ph.seconds(self.net.transmit_ns, wall), kernel_load_s=self.kernel_load_s,
            flight=gcs.flight_summary(), faults=[] if fp is None else fp.faults,
        )  # fmt: skip

    def _step_autopilots(self, t_us: int, z: np.ndarray, zm: np.ndarray, det: np.ndarray,
                         local: Callable[[int, int], int] | None) -> np.ndarray:  # fmt: skip
        """One base tick with simulated autopilots (CONTRACT order): the node hears what its
        autopilot sent since the last tick, ticks, the autopilot hears what the node sent and
        flies. Ideal robots in a mixed swarm move as in :meth:`run` (eq. (1))."""
        nodes, aps, vmax, dt = self.nodes, self.aps, self.vmax, self.dt
        zm, det = self._per_robot(zm, det)
        dist = self.disturbance()
        per_robot = dist.ndim == 2
        z = z.copy()
        fp = self.faults
        for i, node in enumerate(nodes):
            ap = aps[i]
            touched = fp is not None and fp.touches_robot(i)
            if ap is None:
                x, y = zm[i]
                if touched:
                    u = self._faulted_tick(i, node, t_us, x, y, det[i], local).astype(float)
                elif local is None:
                    node.set_position(t_us, x, y)
                    node.set_detections(t_us, det[i])
                    node.tick(t_us)
                else:
                    while node.ticks * self.period_us <= local(i, t_us) - self.clock_offset_us[i]:
                        t_loc = self.clock_offset_us[i] + node.ticks * self.period_us
                        node.set_position(t_loc, x, y)
                        node.set_detections(t_loc, det[i])
                        node.tick(t_loc)
                if not touched:
                    u = node.setpoint.astype(float)
                sp = math.hypot(u[0], u[1])
                if sp > vmax:
                    u *= vmax / sp
                z[i] = z[i] + (u + (dist[i] if per_robot else dist)) * dt  # eq. (1)
                continue
            vin = self.ap_out[i]
            d_i = det[i]
            if touched:
                if not fp.alive(i, t_us):  # dead or not booted yet: the node, its autopilot and
                    vin.clear()  # the airframe stand still and silent (the radio is gated too)
                    self.veh_out[i].clear()
                    if local is not None:  # its clock runs on: it boots at the tick due now
                        node.ticks = (local(i, t_us) - self.clock_offset_us[i]) // self.period_us + 1
                    continue
                if not fp.detect_ok(i, t_us):
                    d_i = d_i[:0]  # the camera sees nothing: no detection reaches the companion
            if local is None:
                if vin:
                    node.vehicle_in(t_us, b"".join(vin))
                    vin.clear()
                node.set_detections(t_us, d_i)
                node.tick(t_us)
            else:
                while node.ticks * self.period_us <= local(i, t_us) - self.clock_offset_us[i]:
                    t_loc = self.clock_offset_us[i] + node.ticks * self.period_us
                    if vin:
                        node.vehicle_in(t_loc, b"".join(vin))
                        vin.clear()
                    node.set_detections(t_loc, d_i)
                    node.tick(t_loc)
            vout = self.veh_out[i]
            if vout:
                ap.receive(t_us, b"".join(vout))
                vout.clear()
            ap.step(t_us, dt, dist[i] if per_robot else dist)
            z[i] = ap.pos
        return z
