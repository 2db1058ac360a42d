"""The real-time loop of one robot: the lockstep firmware on the wall clock and real links.

Per base period (``CTL_RATE_HZ``) the loop

1. reads every datagram waiting on the radio link (``radio_in``) and the vehicle link
   (``vehicle_in``), all stamped with this tick's firmware time;
2. hands the node its scheduler counters (slips, overruns) and runs its task table
   (``tick``): the control step, broadcasts, and the velocity setpoint to the vehicle.

Firmware time is the integer tick count times the period (microseconds since boot),
exactly as in lockstep; the wall clock (``time.monotonic_ns``, integer microseconds)
only decides *when* a tick runs. A tick that starts more than one period after its
deadline is a slip; a tick whose tasks take longer than ``budget_us`` is an overrun.
Both are counted (ArduPilot ``AP_Scheduler`` style) and published in COVERAGE_TIMING.
A loop that falls more than ``resync_periods`` behind (a suspended process) drops
the backlog instead of bursting through it.

With a ``signing`` configuration both links are signed and verified (the radio with
the configuration's link id, the vehicle link with ``COMPANION_LINK_ID``). Signing
timestamps follow the wall clock: the configuration's epoch is set, when the
runtime is built, to the wall clock's signing timestamp at firmware time 0, and a
frame's timestamp is that epoch plus its tick's firmware time. A tick never runs
before its deadline, so the timestamps never run ahead of the wall clock, and a
restarted firmware starts above everything it sent before. A recording stores the
epoch (not the key), so a replay with the key reproduces every signed byte.
"""

from __future__ import annotations

import pathlib
import time
from collections.abc import Callable
from dataclasses import dataclass

from protocol.signing import SigningConfig
from protocol.transport import Link

from .node import FirmwareNode, Mission
from .record import RecordingNode


def monotonic_us() -> int:
    return time.monotonic_ns() // 1000


@dataclass
class LoopStats:
    ticks: int = 0
    slips: int = 0
    overruns: int = 0
    resyncs: int = 0
    max_late_us: int = 0
    max_tick_us: int = 0
    sum_tick_us: int = 0

    def as_dict(self) -> dict[str, float]:
        mean = self.sum_tick_us / self.ticks if self.ticks else 0.0
        return {"ticks": self.ticks, "slips": self.slips, "overruns": self.overruns, "resyncs": self.resyncs,
                "max_late_us": self.max_late_us, "max_tick_us": self.max_tick_us,
                "mean_tick_us": round(mean, 1)}  # fmt: skip


class FirmwareRuntime:
    """One robot on real links. :meth:`run` owns the loop; a host that schedules many
    robots in one thread calls :meth:`start` once and :meth:`step` when :attr:`deadline_us`
    is reached."""

    def __init__(
        self,
        sysid: int,
        mission: Mission,
        vehicle: Link,
        radio: Link,
        params: dict[str, float] | None = None,
        record: pathlib.Path | None = None,
        budget_us: int | None = None,
        resync_periods: int = 100,
        clock: Callable[[], int] = monotonic_us,
        signing: SigningConfig | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.radio = radio
        self.signing = signing = None if signing is None else signing.on_wall_clock()
        if record is not None:
            self.node = RecordingNode(record, sysid, mission, radio.send, params, vehicle_out=vehicle.send,
                                      meta={"radio": radio.url, "vehicle": vehicle.url}, signing=signing)  # fmt: skip
        else:
            self.node = FirmwareNode(sysid, mission, radio.send, params, signing=signing, vehicle_out=vehicle.send)
        self.sysid = sysid
        self.period_us = self.node.period_us
        self.budget_us = self.period_us // 2 if budget_us is None else budget_us
        self.resync_periods = resync_periods
        self.clock = clock
        self.stats = LoopStats()
        self._t0 = 0
        self._k = 0

    @property
    def deadline_us(self) -> int:
        """Wall-clock time (the loop's clock, us) the next tick is due."""
        return self._t0 + self._k * self.period_us

    def start(self, now_us: int | None = None) -> None:
        self._t0 = self.clock() if now_us is None else now_us
        self._k = 0

    def step(self) -> None:
        """Run the tick that is due (call at or after :attr:`deadline_us`)."""
        st, node, period = self.stats, self.node, self.period_us
        late = self.clock() - self.deadline_us
        if late > period:
            st.slips += 1
        st.max_late_us = max(st.max_late_us, late)
        t_us = self._k * period  # firmware time: ticks x period, never the wall clock
        for data in self.radio.recv_all():
            node.radio_in(t_us, data)
        for data in self.vehicle.recv_all():
            node.vehicle_in(t_us, data)
        node.slips, node.overruns = st.slips, st.overruns
        t_a = self.clock()
        node.tick(t_us)
        dt = self.clock() - t_a
        if dt > self.budget_us:
            st.overruns += 1
        st.max_tick_us = max(st.max_tick_us, dt)
        st.sum_tick_us += dt
        st.ticks += 1
        self._k += 1
        if late > self.resync_periods * period:  # far behind: start the schedule again from now
            st.resyncs += 1
            self._t0 = self.clock() - self._k * period

    def run(self, duration_s: float | None = None, stop: Callable[[], bool] | None = None) -> LoopStats:
        """Tick on the wall clock until ``duration_s`` has passed or ``stop()`` is true."""
        self.start()
        end = None if duration_s is None else self._t0 + round(duration_s * 1e6)
        while not (stop is not None and stop()):
            due = self.deadline_us
            if end is not None and due >= end:
                break
            wait = due - self.clock()
            if wait > 0:
                time.sleep(wait * 1e-6)
            self.step()
        return self.stats

    def signing_counters(self) -> dict[str, dict[str, int]] | None:
        """The radio and vehicle verifiers' counters, or None unsigned."""
        node = self.node
        if node.verifier is None:
            return None
        return {"radio": node.verifier.counters(), "vehicle": node.vverifier.counters()}

    def close(self) -> None:
        close = getattr(self.node, "close", None)
        if close is not None:
            close()
        self.vehicle.close()
        self.radio.close()
