"""Lockstep SITL: one simulated clock for physics, firmware and radio.

Each base tick (the firmware's control period, 10 ms by default):

1. deliver every frame due at or before the tick (event queue, ordered by
   delivery time, then by send order);
2. hand each robot its sensor readings (noisy own position, noisy intruder
   detections) on the vehicle interface;
3. run each firmware's task table (control step, broadcasts);
4. integrate the vehicles (single integrator, eq. 1, speed limit, disturbance)
   and move the intruders;
5. at the ground station's sample rate, record truth and E_true.

Every random stream is a child of one seed (numpy SeedSequence), so a run is a
pure function of (scenario, controller, seed, options).
"""

from __future__ import annotations
import math
import time
from collections.abc import Callable

import numpy as np

from firmware.node import FirmwareNode
from firmware.record import RecordingNode

from .network import GCS
from .scenario import Scenario
from .world import RunOptions, RunResult, World

__all__ = ["Simulation"]


def _discard(data: bytes) -> None:
    """A vehicle link nobody listens to (lockstep moves the vehicle from ``setpoint``)."""


class Simulation(World):
    """A scenario instantiated for lockstep: the world and N firmware nodes on its radio network."""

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
            self.nodes = [FirmwareNode(i + 1, fm, self._sender(i), self.node_params(i),
                                       boot_us=self.clock_offset_us[i],
                                       signing=self.signing_for(i + 1),
                                       vehicle_out=None if self.aps[i] is None else vouts[i])
                          for i in range(n)]  # fmt: skip
        assert self.nodes[0].period_us == self.period_us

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

    def run(self, progress: Callable[[float], None] | None = None) -> RunResult:
        n, nodes, net, gcs = self.n, self.nodes, self.net, self.gcs
        n_ticks = int(round(self.duration_s / self.dt))
        m = len(self.sc.intruders)
        T = n_ticks // self.sample_div + 1
        robot_xy = np.zeros((T, n, 2))
        intr_xy = np.zeros((T, m, 2))
        ts = np.zeros(T)
        Et = np.zeros(T)
        Er = np.zeros(T)
        z = self.z
        vmax = self.vmax
        clocks = any(self.clock_offset_us) or any(self.clock_drift_ppm)
        offs, drifts = self.clock_offset_us, self.clock_drift_ppm

        def local(i: int, t: int) -> int:
            """Robot i's clock (us) at world time t: boot offset plus a rate error in ppm."""
            return offs[i] + t + int(round(t * drifts[i] * 1e-6))

        aps_any = any(ap is not None for ap in self.aps)
        fp = self.faults
        clock = time.perf_counter_ns
        ns_net = ns_gcs = ns_rx = ns_fw = 0  # phase timers (the network's transmit time counts itself)
        tx0 = net.transmit_ns
        wall0 = time.perf_counter()
        k_sample = 0
        for k in range(n_ticks + 1):
            t_us = k * self.period_us
            t_s = t_us * 1e-6
            net.now_us = t_us
            # Each receiver takes the datagrams due this tick in one pass, in arrival order.
            c0 = clock()
            due = net.due_joined(t_us)
            c1 = clock()
            ns_net += c1 - c0
            for dst, data in due:
                if dst == GCS:
                    if fp is None or fp.gcs_ok(t_us):
                        g0 = clock()
                        gcs.receive(t_us, data)
                        ns_rx -= g0 - clock()
                elif fp is None or fp.alive(dst, t_us):
                    nodes[dst].radio_in(local(dst, t_us) if clocks else t_us, data)
            c2 = clock()
            ns_fw += c2 - c1
            intr = self.intruders_at(t_s)
            if k % self.sample_div == 0 and (fp is None or fp.gcs_ok(t_us)):
                g0 = clock()
                s = gcs.sample(t_s, z if fp is None else z[fp.alive_mask(t_us)], intr)  # E over live robots
                ns_gcs -= g0 - clock()
                ts[k_sample], Et[k_sample], Er[k_sample] = t_s, s.E_true, s.E_reported
                robot_xy[k_sample] = z
                intr_xy[k_sample] = intr
                k_sample += 1
                if progress is not None:
                    progress(t_s / self.duration_s)
            if k == n_ticks:
                break
            zm = (z + self.rng_pos.normal(0.0, self.noise_m, z.shape) if self.noise_m > 0 else z).tolist()
            if self.detect_noise_m > 0:  # every robot's detector has its own noise
                det = (intr + self.rng_det.normal(0.0, self.detect_noise_m, (n, *intr.shape))).astype(np.float32)
            else:
                det = (intr.astype(np.float32),) * n  # the sensors' float32, converted once
            if aps_any:
                c0 = clock()
                if fp is not None:
                    self._apply_autopilot_faults(t_us)
                z = self._step_autopilots(t_us, z, zm, det, local if clocks else None)
                ns_fw += clock() - c0
                net.positions = z
                continue
            c0 = clock()
            u = np.empty((n, 2))
            for i, node in enumerate(nodes):
                x, y = zm[i]
                if fp is not None and fp.touches_robot(i):
                    u[i] = self._faulted_tick(i, node, t_us, x, y, det[i], local if clocks else None)
                    continue
                if not clocks:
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
            ns_fw += clock() - c0
            # Vehicle: single integrator (eq. 1) with the vehicle's own speed limit.
            sp = np.hypot(u[:, 0], u[:, 1])
            over = sp > vmax
            if over.any():
                u[over] *= (vmax / sp[over])[:, None]
            z = z + (u + self.disturbance()) * self.dt
            net.positions = z
        wall = time.perf_counter() - wall0
        self.z = z
        gcs.close()
        for node in nodes:
            if isinstance(node, RecordingNode):
                node.close()
        # The ground station's receive timer ran inside the delivery span, the network's
        # transmit timer inside the robots' ticks: each is moved to its own phase.
        ns_tx = net.transmit_ns - tx0
        phases = {"firmware": (ns_fw - ns_rx - ns_tx) * 1e-9, "network": (ns_net + ns_tx) * 1e-9,
                  "groundstation": (ns_gcs + ns_rx) * 1e-9}  # fmt: skip
        phases["world"] = max(0.0, wall - sum(phases.values()))
        return RunResult(
            scenario=self.sc.name, controller=self.controller, seed=self.seed,
            duration_s=n_ticks * self.dt, t_s=ts[:k_sample], E_true=Et[:k_sample], E_reported=Er[:k_sample],
            robot_xy=robot_xy[:k_sample], intruder_xy=intr_xy[:k_sample], wall_s=wall,
            link=gcs.link_summary(), nodes=nodes, signing=gcs.signing_summary(), phases_s=phases,
            flight=gcs.flight_summary(), faults=[] if fp is None else fp.faults,
        )  # fmt: skip

    def _step_autopilots(self, t_us: int, z: np.ndarray, zm: list, det, local: Callable[[int, int], int] | None
                         ) -> np.ndarray:  # fmt: skip
        """One base tick with simulated autopilots (CONTRACT order): the node hears what its
        autopilot sent since the last tick, ticks, the autopilot hears what the node sent and
        flies. Ideal robots in a mixed swarm move as in :meth:`run` (eq. 1)."""
        nodes, aps, vmax, dt = self.nodes, self.aps, self.vmax, self.dt
        dist = self.disturbance()
        per_robot = dist.ndim == 2
        z = z.copy()
        for i, node in enumerate(nodes):
            ap = aps[i]
            if ap is None:
                x, y = zm[i]
                if local is None:
                    node.set_position(t_us, x, y)
                    node.set_detections(t_us, det[i])
                    node.tick(t_us)
                else:
                    while node.ticks * self.period_us <= local(i, t_us) - self.clock_offset_us[i]:
                        t_loc = self.clock_offset_us[i] + node.ticks * self.period_us
                        node.set_position(t_loc, x, y)
                        node.set_detections(t_loc, det[i])
                        node.tick(t_loc)
                u = node.setpoint.astype(float)
                sp = math.hypot(u[0], u[1])
                if sp > vmax:
                    u *= vmax / sp
                z[i] = z[i] + (u + (dist[i] if per_robot else dist)) * dt
                continue
            vin = self.ap_out[i]
            if local is None:
                if vin:
                    node.vehicle_in(t_us, b"".join(vin))
                    vin.clear()
                node.set_detections(t_us, det[i])
                node.tick(t_us)
            else:
                while node.ticks * self.period_us <= local(i, t_us) - self.clock_offset_us[i]:
                    t_loc = self.clock_offset_us[i] + node.ticks * self.period_us
                    if vin:
                        node.vehicle_in(t_loc, b"".join(vin))
                        vin.clear()
                    node.set_detections(t_loc, det[i])
                    node.tick(t_loc)
            vout = self.veh_out[i]
            if vout:
                ap.receive(t_us, b"".join(vout))
                vout.clear()
            ap.step(t_us, dt, dist[i] if per_robot else dist)
            z[i] = ap.pos
        return z
