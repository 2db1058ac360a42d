"""The node's task table: which task runs on which base tick, and the rates of its streams.

ArduPilot's ``AP_Scheduler`` shape: a table of tasks, each run every ``div`` base ticks on
ticks with ``tick % div == phase``. The table is turned into a per-tick list once (at init
and on a rate change, never in a tick), so a tick is one list look-up and the calls.

The telemetry tasks are the robot's streams (:data:`STREAMS`, the telemetry service,
https://mavlink.io/en/services/telemetry.html): each starts at its rate parameter and a
ground station may change it at run time (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM), by the
base-rate rule: a rate divides CTL_RATE_HZ.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from protocol import mavlink_swarmcov as mavlink

from .params import ParamError, ParamTable
from .state import HOT_STREAMS


@dataclass
class Task:
    """One entry of the task table."""

    name: str
    div: int  # runs every ``div`` base ticks; 0: not scheduled (a stream turned off)
    phase: int  # ... on ticks with ``tick % div == phase``
    run: Callable[[int], None]  # called with the tick's time, µs


@dataclass(frozen=True)
class StreamDef:
    """One telemetry message the robot streams on its own: its rate parameter gives the default
    rate; ``swarm``: neighbours read it, so a ground station may make it faster, never
    slower than the parameter; ``fixed``: not changeable at run time (HEARTBEAT)."""

    msgid: int
    task: str
    param: str
    data_stream: int  # its REQUEST_DATA_STREAM group (MAV_DATA_STREAM), ArduPilot style
    swarm: bool = False
    fixed: bool = False


STREAMS: tuple[StreamDef, ...] = (
    StreamDef(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "position", "COM_POS_HZ", mavlink.MAV_DATA_STREAM_POSITION,
              swarm=True),
    StreamDef(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "global_position", "COM_GPOS_HZ",
              mavlink.MAV_DATA_STREAM_POSITION),
    StreamDef(mavlink.MAVLINK_MSG_ID_COVERAGE_STATE, "coverage", "COM_COV_HZ", mavlink.MAV_DATA_STREAM_EXTRA3,
              swarm=True),  # SCAT reads C_j
    StreamDef(mavlink.MAVLINK_MSG_ID_HEARTBEAT, "heartbeat", "COM_HB_HZ", -1, fixed=True),
    StreamDef(mavlink.MAVLINK_MSG_ID_COVERAGE_TIMING, "timing", "COM_HB_HZ", mavlink.MAV_DATA_STREAM_EXTRA3),
)  # fmt: skip
STREAM_OF = {d.msgid: d for d in STREAMS}
# The streams compiled telemetry writes come first in every tick's order (a batched tick writes
# them before the Python tasks run: firmware/batch.py).
assert tuple(d.task for d in STREAMS[: len(HOT_STREAMS)]) == HOT_STREAMS


class Scheduler:
    """The task table of one robot, at base rate ``base_hz``.

    Add tasks in the order they run within a tick (:meth:`add`, :meth:`add_stream`), then
    :meth:`reschedule`. :attr:`schedule` is the per-tick list of lists; it is changed in
    place, so a holder of the list sees every rate change.
    """

    def __init__(self, sysid: int, base_hz: int) -> None:
        self.sysid = sysid
        self.base_hz = base_hz
        self.period_us = 1_000_000 // base_hz
        self.tasks: list[Task] = []
        self.schedule: list[list[Task]] = []
        self._by_name: dict[str, Task] = {}
        self._stream_task: dict[int, Task] = {}
        self._stream_default: dict[int, int] = {}  # msgid -> div at the parameter's rate
        #: Tasks a batched caller runs in compiled code instead (:meth:`set_compiled`), and per
        #: tick the rest: :attr:`schedule` without them (changed in place, like it).
        self.compiled: frozenset[str] = frozenset()
        self.py_schedule: list[list[Task]] = []
        self._mirror: tuple[tuple[str, ...], np.ndarray, np.ndarray] | None = None

    def rate_div(self, params: ParamTable, name: str) -> int:
        """The divider of the rate parameter ``name`` (Hz); it must divide the base rate."""
        hz = params.get(name)
        if self.base_hz % hz:
            raise ParamError(
                f"{name}: {hz} Hz does not divide the base rate CTL_RATE_HZ={self.base_hz}"
            )
        return self.base_hz // hz

    def add(self, name: str, div: int, run: Callable[[int], None], phase: int = 0) -> Task:
        """Append a task run every ``div`` ticks (on ``tick % div == phase``)."""
        t = Task(name, div, phase, run)
        self.tasks.append(t)
        self._by_name[name] = t
        return t

    def add_stream(self, d: StreamDef, div: int, run: Callable[[int], None]) -> Task:
        """Append the task of stream ``d``, every ``div`` ticks, phased by sysid so robots do
        not all talk at once; ``div`` becomes the stream's default."""
        t = self.add(d.task, div, run, self.sysid % div)
        self._stream_task[d.msgid] = t
        self._stream_default[d.msgid] = div
        return t

    def task(self, name: str) -> Task:
        """The task called ``name`` (KeyError if there is none)."""
        return self._by_name[name]

    def stream_task(self, msgid: int) -> Task | None:
        """The task that streams ``msgid``, or None."""
        return self._stream_task.get(msgid)

    def reschedule(self) -> None:
        """Precompute which tasks run on each tick of the schedule's period, lcm(div) ticks
        (every div divides the base rate, so at most CTL_RATE_HZ lists). Runs at init and on a
        rate change, never in a tick."""
        live = [t for t in self.tasks if t.div > 0]
        period = math.lcm(*(t.div for t in live))
        sched: list[list[Task]] = [[] for _ in range(period)]
        py: list[list[Task]] = [[] for _ in range(period)]
        cset = self.compiled
        for t in live:  # in table order: each tick's list is the tasks due on it, in that order
            if 0 <= t.phase < t.div:  # (k % div == phase for no k otherwise)
                for k in range(t.phase, period, t.div):
                    sched[k].append(t)
                    if t.name not in cset:
                        py[k].append(t)
        self.schedule[:] = sched
        self.py_schedule[:] = py
        self._write_mirror()

    def _write_mirror(self) -> None:
        if self._mirror is not None:
            names, div, phase = self._mirror
            for k, name in enumerate(names):
                t = self._by_name[name]
                div[k], phase[k] = t.div, t.phase

    def set_compiled(self, names: tuple[str, ...]) -> None:
        """Name the tasks a batched caller runs in compiled code (the control task and the hot
        streams); :attr:`py_schedule` is the table without them."""
        self.compiled = frozenset(names)
        self.reschedule()

    def mirror(self, names: tuple[str, ...], div: np.ndarray, phase: np.ndarray) -> None:
        """Keep the divider and phase of the tasks ``names`` in ``div[k]`` and ``phase[k]``
        (the state record's ``tx_div``, ``tx_phase``: what compiled telemetry schedules by),
        now and on every rate change."""
        self._mirror = (names, div, phase)
        self._write_mirror()

    # ------------------------------------------------------- stream rates
    def stream_interval_us(self, msgid: int) -> int:
        """The interval of one of the robot's streams, as MESSAGE_INTERVAL reports it:
        > 0 µs, -1 turned off, 0 not a stream of this robot."""
        t = self._stream_task.get(msgid)
        if t is None:
            return 0
        return t.div * self.period_us if t.div > 0 else -1

    def stream_div_for(self, msgid: int, interval_us: int) -> tuple[int, str | None]:
        """The task divider for ``interval_us`` (SET_MESSAGE_INTERVAL's param2: 0 default,
        -1 off), or (-1, why not). The base-rate rule: the rate must divide CTL_RATE_HZ, i.e.
        the interval is a whole number of base periods that divides the base rate; a swarm
        message may not become slower than its parameter's rate."""
        d = STREAM_OF.get(msgid)
        name = (
            mavlink.mavlink_map[msgid].msgname
            if msgid in mavlink.mavlink_map
            else f"message {msgid}"
        )
        if d is None:
            return -1, f"{name} is not streamed by this robot"
        if d.fixed:
            return -1, f"{name} rate is fixed ({d.param})"
        default = self._stream_default[msgid]
        if interval_us == 0:
            return default, None
        if interval_us == -1:
            div = 0
        elif interval_us < -1:
            return -1, f"{name}: interval {interval_us} us is not valid"
        elif interval_us % self.period_us or self.base_hz % (interval_us // self.period_us):
            return -1, (f"{name}: {interval_us} us is not a base period times a divisor of "
                        f"CTL_RATE_HZ={self.base_hz}")  # fmt: skip
        else:
            div = interval_us // self.period_us
        if d.swarm and (div == 0 or div > default):
            hz = self.base_hz // default
            return -1, f"{name}: min {hz} Hz, neighbours read it"  # fits STATUSTEXT
        return div, None

    def set_stream_divs(self, divs: dict[int, int]) -> None:
        """Run the stream of each ``msgid`` every ``div`` base ticks (0: off), phased by sysid;
        one reschedule for all of them."""
        for msgid, div in divs.items():
            t = self._stream_task[msgid]
            t.div = div
            t.phase = self.sysid % div if div > 0 else 0
        if divs:
            self.reschedule()
