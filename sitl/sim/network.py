"""The simulated radio network: every directed link's model, shared radios, partitions,
and an event queue of deliveries, built to cost what the neighbours cost, not N².

A broadcast frame conceptually travels on one directed link per receiver. Three
things keep that cheap without changing a single delivered byte:

* **Shared deliveries.** Receivers whose links cannot tell frames apart (perfect
  links, or links with one and the same fixed delay; none of them draws a random
  number or holds state) share one queue entry per frame: the frame is enqueued once
  with the array of its receivers, and fanned out when it is due. In lockstep the
  fan-out of a tick with many (frame, receiver) pairs is one compiled pass that copies
  each receiver's frames, in arrival order, into one buffer (:func:`_fan_out`). The batched
  lockstep's robots that send in a row (:meth:`RadioNetwork.transmit_block`) share one queue
  entry per delivery time for all their frames of the tick, where each of their links would
  hand the frames on unchanged.
* **A grid and neighbour lists.** Links with a range (``range_m``) deliver only within
  it, so each sender keeps the list of robots that may be in range (Verlet lists: range
  plus a skin of min(0.5 m, range / 4)), kept while no robot has moved half the skin and
  rebuilt from a spatial grid (cells at least range + skin wide: a sender's candidates
  are the robots in its cell and the 8 around it, so a rebuild costs the neighbours, not
  N²). Robots nearer than range − skin are in range for certain; those within the skin
  of the edge are measured once per tick (one compiled pass for every sender, a distance
  within 1e-12 of the range decided by the same float64 ``math.hypot`` as ever), and the
  robots in range share one queue entry per frame. Robots outside the list are out of
  range for certain, and their links would have dropped the frame before any random
  draw, so skipping them changes nothing. A broadcast then costs its neighbours, not N.
* **Per-link state stays per link.** Every other link model is called per receiver,
  in send order, with its own seeded generator; the neighbour lists and the shared entries
  only decide *which* links see a frame, never the order of one link's draws, so a run
  stays a pure function of its seed.

Delivery order for one receiver is (delivery time, send order), as before; the order
in which different receivers are handed their data does not matter (each has its own
state), and :meth:`RadioNetwork.due` hands them over by address.
"""

from __future__ import annotations

import functools
import heapq
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numba import njit

from protocol.link import LinkModel, PerfectLink
from protocol.netem import LossBank, NetemConfig, NetemLink, PartitionSchedule

from .links import sysid_of
from .scenario import Scenario

GCS = -1  # network address of the ground station
_clock = time.perf_counter_ns
_SHARED = -2  # queue entries whose data is a _Shared delivery
_MULTI = -3  # queue entries whose data is a _Multi delivery
_BLOCK = -4  # queue entries whose data is a _Block delivery
_NO_IDX = np.zeros(0, dtype=np.int64)  # no receivers
# Ranged groups measured one by one after the robots moved, before all are measured at once
# (RadioNetwork._ranged_members): a few senders per tick cost less alone.
_SOLO_MAX = 4
_BCACHE_MAX = 4096  # sets of senders whose block receivers are kept (RadioNetwork._block)


class RadioSerializer:
    """A sending radio's transmit queue: each frame is on the air once, for all its receivers.

    netem's rate stage (``rate_bps``, ``limit_frames``) belongs to one directed link.
    A broadcast radio serialises a frame once, whoever hears it, so with a shared
    radio the network runs the rate stage here, once per transmitted frame, and the
    per-receiver links (rate removed) see the frame when its last bit is on the air.
    A frame tail-dropped here reaches nobody. This is a rate-only
    :class:`~protocol.netem.NetemLink`, which draws no random numbers. With
    ``[links] radio = "channel"`` one serialiser serves every sender (one shared
    channel); ``"per_link"`` leaves the rate stage on each directed link.
    """

    __slots__ = ("_link", "drops", "rate_bps")

    def __init__(self, rate_bps: int, limit_frames: int) -> None:
        self.rate_bps = rate_bps
        self._link = NetemLink(NetemConfig(rate_bps=rate_bps, limit_frames=limit_frames),
                               np.random.default_rng(0))  # fmt: skip
        self.drops = 0

    def send(self, t_us: int, frame: bytes) -> int | None:
        """Time the frame's last bit leaves the radio, or None if the queue was full."""
        out = self._link.transmit(t_us, frame, 0.0)
        if not out:
            self.drops += 1
            return None
        return out[0][0]


class _Shared:
    """One frame for every address but ``skip`` (which always holds the sender); ``idx``:
    the receivers it reaches as receiver indices (robot i is i, the ground station N)."""

    __slots__ = ("frame", "idx", "skip")

    def __init__(self, frame: bytes, skip: frozenset[int], idx: np.ndarray) -> None:
        self.frame = frame
        self.skip = skip
        self.idx = idx


class _Multi:
    """One frame for the receivers ``idx`` (receiver indices: robot i is i, the ground
    station N; e.g. the robots in range of the sender), an int64 array nobody writes to."""

    __slots__ = ("frame", "idx")

    def __init__(self, frame: bytes, idx: np.ndarray) -> None:
        self.frame = frame
        self.idx = idx


class _Block:
    """Several senders' frames of one tick at one delivery time
    (:meth:`RadioNetwork.transmit_block`): ``data`` holds sender k's bytes back to back,
    ``lens[k]`` long, for the ``mlen[k]`` receivers (an int64 array) that follow in ``idx``
    (receiver indices: robot i is i, the ground station N; none: 0). Nobody writes to the
    arrays (a block's receivers may be shared by later blocks of the same senders)."""

    __slots__ = ("data", "idx", "lens", "mlen")

    def __init__(self, data: bytes, lens: list[int], mlen: np.ndarray, idx: np.ndarray) -> None:
        self.data = data
        self.lens = lens
        self.mlen = mlen
        self.idx = idx


@functools.lru_cache(maxsize=1024)
def _config_kind(c: NetemConfig) -> tuple[int | None, float | None]:
    """(the constant delay in µs of a config that delivers every frame once, unchanged, after
    it (perfect: 0), or None; the range of a config that is perfect within it, or None).
    Either kind draws no random number and holds no state. Cached: a swarm has few configs."""
    if c.is_perfect:
        return 0, None
    if c.delay_ms and NetemConfig(delay_ms=c.delay_ms, limit_frames=c.limit_frames) == c:
        return round(c.delay_ms * 1000.0), None  # what NetemLink's fixed-delay path adds
    if c.range_m is not None and c.range_loss_exponent is None:
        if NetemConfig(range_m=c.range_m, limit_frames=c.limit_frames) == c:
            return None, c.range_m
    return None, None


_LO, _HI = 1.0 - 1e-12, 1.0 + 1e-12  # margins far beyond float64 rounding of a distance


@njit(cache=True)
def _grid_cells(x, y, side):  # pragma: no cover - compiled
    """Bin the robots at finite positions (x, y) into square cells of at least ``side`` (at
    most about 4 N cells: the side grows with the spread of the swarm). Returns (cell of each
    robot, -1 for a non-finite position; cells per column; CSR start of each cell; robots
    by cell, ascending within a cell)."""
    n = x.shape[0]
    x0 = y0 = np.inf
    x1 = y1 = -np.inf
    nf = 0
    for i in range(n):
        if math.isfinite(x[i]) and math.isfinite(y[i]):
            nf += 1
            x0, x1 = min(x0, x[i]), max(x1, x[i])
            y0, y1 = min(y0, y[i]), max(y1, y[i])
    g = max(1, int(2.0 * math.sqrt(nf)))
    span = max(x1 - x0, y1 - y0) if nf else 0.0
    if span / g > side:
        side = span / g * (1.0 + 1e-9)
    nx = ny = 1
    if math.isfinite(side) and nf:  # else (an infinite side or span) one cell holds all
        nx = min(g, int((x1 - x0) / side)) + 1
        ny = min(g, int((y1 - y0) / side)) + 1
    cell = np.full(n, -1, dtype=np.int64)
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(n):
        if math.isfinite(x[i]) and math.isfinite(y[i]):
            cx = cy = 0
            if nx > 1:
                cx = min(nx - 1, int((x[i] - x0) / side))
            if ny > 1:
                cy = min(ny - 1, int((y[i] - y0) / side))
            cell[i] = cx * ny + cy
            start[cell[i] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    items = np.empty(nf, dtype=np.int64)
    fill = start[:-1].copy()
    for i in range(n):  # ascending robot order within each cell
        c = cell[i]
        if c >= 0:
            items[fill[c]] = i
            fill[c] += 1
    return cell, ny, start, items


@njit(cache=True)
def _classify(x, y, gsrc, r, reach, skin, sure_ok, sure_dst, sure_off, near_dst, near_off):  # pragma: no cover
    """Sort the ranged pairs of each group g (sender gsrc[g], receivers b with a finite r[g, b],
    their range) by distance at positions (x, y): surely in range (d + skin < r, with
    ``sure_ok``) into sure_dst, else possibly in range (d - skin <= r) into near_dst, else out;
    group g's run starts at sure_off[g] / near_off[g], receivers in grid order (the order
    changes nothing: each receiver has its own link and its own arrivals). Candidates come
    from a grid of cells of side ``reach`` (at least every range plus the skin), the sender's
    cell and the 8 around it, so a group costs its neighbours, not N. A NaN or infinite
    distance is out (heard by nobody), as a non-finite position is in no cell. Returns the
    number of candidate pairs measured."""
    n = x.shape[0]
    ng = gsrc.shape[0]
    cell, ny, start, items = _grid_cells(x, y, reach * (1.0 + 1e-9))
    nc = start.shape[0] - 1
    nx = nc // ny
    cand = np.empty(n, dtype=np.int64)
    ns = nn = measured = 0
    for g in range(ng):
        sure_off[g] = ns
        near_off[g] = nn
        a = gsrc[g]
        c = cell[a]
        if c < 0:
            continue
        cx, cy = c // ny, c % ny
        m = 0
        for gx in range(max(0, cx - 1), min(nx, cx + 2)):
            for gy in range(max(0, cy - 1), min(ny, cy + 2)):
                k = gx * ny + gy
                for t in range(start[k], start[k + 1]):
                    b = items[t]
                    if b != a and not math.isnan(r[g, b]):
                        cand[m] = b
                        m += 1
        measured += m
        xa, ya = x[a], y[a]
        for t in range(m):
            b = cand[t]
            rb = r[g, b]
            dx, dy = xa - x[b], ya - y[b]
            d = math.sqrt(dx * dx + dy * dy)  # within 1e-15 of math.hypot: far inside the margins
            if sure_ok and d + skin < rb * _LO:
                sure_dst[ns] = b
                ns += 1
            elif d - skin <= rb * _HI:
                near_dst[nn] = b
                nn += 1
    sure_off[ng] = ns
    near_off[ng] = nn
    return measured


@njit(cache=True)
def _in_range(x, y, gsrc, sure_dst, sure_off, near_dst, near_r, near_off, mem, mem_off):  # pragma: no cover
    """Each group's receivers in range at positions (x, y): its sure ones, then those near the
    edge within their range, into mem (group g's at mem_off[g]:mem_off[g + 1]). Returns the
    number of distances within 1e-12 of their range (the caller decides those pairs with the
    simulator's own float64 distance), 0 when every decision here is certain."""
    m = 0
    unsure = 0
    for g in range(gsrc.shape[0]):
        mem_off[g] = m
        for t in range(sure_off[g], sure_off[g + 1]):
            mem[m] = sure_dst[t]
            m += 1
        a = gsrc[g]
        xa, ya = x[a], y[a]
        for t in range(near_off[g], near_off[g + 1]):
            b = near_dst[t]
            r = near_r[t]
            dx, dy = xa - x[b], ya - y[b]
            d = math.sqrt(dx * dx + dy * dy)  # within 1e-15 of math.hypot: inside the margin
            if d * _HI < r:
                mem[m] = b
                m += 1
            elif d * _LO <= r:
                unsure += 1
    mem_off[gsrc.shape[0]] = m
    return unsure


@njit(cache=True)
def _within(x, y, src, off, dst, r, inside):  # pragma: no cover - compiled
    """inside[t]: receiver dst[t] of slot k (t in off[k]:off[k + 1], sender src[k]) within its
    range r[t] at positions (x, y). Returns how many distances are within 1e-12 of their
    range (or NaN): those the caller decides with the links' own float64 distance."""
    unsure = 0
    for k in range(src.shape[0]):
        a = src[k]
        xa, ya = x[a], y[a]
        for t in range(off[k], off[k + 1]):
            dx, dy = xa - x[dst[t]], ya - y[dst[t]]
            d = math.sqrt(dx * dx + dy * dy)  # within 1e-15 of math.hypot: inside the margin
            if d * _HI < r[t]:
                inside[t] = True
            elif d * _LO > r[t]:
                inside[t] = False
            else:
                inside[t] = False
                unsure += 1
    return unsure


@njit(cache=True)
def _gather(srcs, off, idx, rk, r_off, r_mem, ranged, out, mlen):  # pragma: no cover - compiled
    """Sender k (``srcs[k]``)'s receivers, one sender after the other, into ``out``, their number
    into ``mlen[k]``: ``idx[off[a]:off[a + 1]]`` for sender a, then (with ``ranged``) its ranged
    group's receivers in range, ``r_mem[r_off[g]:r_off[g + 1]]`` for g = ``rk[a]`` >= 0. Returns
    how many receivers in all."""
    m = 0
    for k in range(srcs.shape[0]):
        a = srcs[k]
        c = m
        m = _copy_into(idx, off[a], off[a + 1], out, m)
        g = rk[a]
        if ranged and g >= 0:
            m = _copy_into(r_mem, r_off[g], r_off[g + 1], out, m)
        mlen[k] = m - c
    return m


@njit(cache=True)
def _copy_into(src, lo, hi, out, m):  # pragma: no cover - compiled
    """``src[lo:hi]`` into ``out`` from ``m`` on; returns the new end."""
    for q in range(lo, hi):
        out[m] = src[q]
        m += 1
    return m


@njit(cache=True)
def _members_into(x, y, a, g, sure, sure_off, near, near_r, near_off, out,
                  m):  # pragma: no cover - compiled  # fmt: skip
    """Ranged group g's (sender a's) receivers in range at positions (x, y), as :func:`_in_range`
    decides them (its sure ones, then those near the edge within their range), into ``out``
    from ``m`` on. Returns the new end, or -1 if a distance is within 1e-12 of its range (the
    caller decides those pairs with math.hypot)."""
    m = _copy_into(sure, sure_off[g], sure_off[g + 1], out, m)
    xa, ya = x[a], y[a]
    for q in range(near_off[g], near_off[g + 1]):
        b = near[q]
        r = near_r[q]
        dx, dy = xa - x[b], ya - y[b]
        d = math.sqrt(dx * dx + dy * dy)  # as _in_range computes it
        if d * _HI < r:
            out[m] = b
            m += 1
        elif d * _LO <= r:
            return -1
    return m


@njit(cache=True)
def _gather_near(srcs, off, idx, rk, x, y, sure, sure_off, near, near_r, near_off, out,
                 mlen):  # pragma: no cover - compiled  # fmt: skip
    """:func:`_gather` with each ranged group's receivers in range decided here
    (:func:`_members_into`), for the senders ``srcs`` only. Returns -1, with nothing decided,
    if a distance is within 1e-12 of its range."""
    m = 0
    for k in range(srcs.shape[0]):
        a = srcs[k]
        c = m
        m = _copy_into(idx, off[a], off[a + 1], out, m)
        g = rk[a]
        if g >= 0:
            m = _members_into(x, y, a, g, sure, sure_off, near, near_r, near_off, out, m)
            if m < 0:
                return -1
        mlen[k] = m - c
    return m


@njit(cache=True)
def _moved_within(p, ref, lim):  # pragma: no cover - compiled
    """Whether every robot's squared float64 displacement from ``ref`` is at most ``lim`` (a
    NaN or infinite one is not): the positions setter's test of the neighbour lists."""
    for i in range(p.shape[0]):
        dx = p[i, 0] - ref[i, 0]
        dy = p[i, 1] - ref[i, 1]
        if not dx * dx + dy * dy <= lim:
            return False
    return True


@njit(cache=True)
def _split_xy(p, x, y):  # pragma: no cover - compiled
    """The columns of the (N, 2) positions ``p`` into ``x`` and ``y``."""
    for i in range(p.shape[0]):
        x[i] = p[i, 0]
        y[i] = p[i, 1]


def _loss_banks(links: dict[tuple[int, int], LinkModel]) -> list[LossBank]:
    """Links that draw only in their loss stage run it in batches: one LossBank per
    configuration (each link keeps its own generator and stream)."""
    fresh: dict[NetemConfig, list[NetemLink]] = {}
    seen: set[int] = set()
    for link in links.values():
        if type(link) is NetemLink and id(link) not in seen and link._bank is None \
                and LossBank.accepts(link.config) and not link._u:  # fmt: skip
            seen.add(id(link))
            fresh.setdefault(link.config, []).append(link)
    return [LossBank(cfg, group) for cfg, group in fresh.items()]


def _fixed_delay_us(link: LinkModel) -> int | None:
    """The constant delay of a link that delivers every frame once, unchanged, after it
    (perfect: 0), drawing nothing and holding no state; None for any other link."""
    if type(link) is PerfectLink:
        return 0
    if type(link) is not NetemLink:
        return None
    return _config_kind(link.config)[0]


def _range_only(link: LinkModel) -> float | None:
    """The range of a link that is perfect within it (no other stage), else None."""
    if type(link) is not NetemLink:
        return None
    return _config_kind(link.config)[1]


class _Group:
    """One sender's receivers behind one radio serialiser (or none), sorted by how their
    links are served: shared (by fixed delay), personal in-range only, or per-link."""

    __slots__ = ("banked", "cand", "cand_banked", "k", "members", "members_at", "others", "radio",
                 "ranged", "ranged_perfect", "shared", "targets")  # fmt: skip

    def __init__(self, radio: RadioSerializer | None) -> None:
        self.radio = radio
        self.targets: list[tuple[int, LinkModel, int, bool]] = []  # every receiver, in order
        # (delay, skip, members, their receiver indices or None for one) of each shared delivery
        self.shared: list[tuple[int, frozenset[int], tuple[int, ...], np.ndarray | None]] = []
        self.ranged_perfect: dict[int, float] = {}  # robot receiver -> range (perfect within)
        self.ranged: dict[int, LinkModel] = {}  # robot receiver -> ranged link with other stages
        self.others: list[tuple[int, LinkModel]] = []  # everything else, called per frame
        # Links whose loss stage runs in a LossBank, one batch per bank and frame: (bank, its
        # rows, their receivers, scratch for the outcome), and the ranged ones that may be in
        # range, per bank: (bank, [(receiver, row, range)]).
        self.banked: list[tuple[LossBank, np.ndarray, np.ndarray, np.ndarray]] = []
        self.cand_banked: list[tuple[LossBank, int]] = []  # (bank, network's slot)
        # Neighbour lists (rebuilt when a robot has moved half the skin): the ranged links that
        # may be in range (the ranged_perfect receivers' lists are the network's, row k).
        self.k = -1  # this group's row among the network's ranged groups
        self.cand: list[tuple[int, LinkModel]] = []
        # The ranged_perfect receivers in range at the positions of version ``members_at``
        # (robot indices): a sender's frames of one tick share it.
        self.members: np.ndarray = _NO_IDX
        self.members_at = -1


class RadioNetwork:
    """Broadcast radio: every transmitted frame goes through one directed link per receiver.

    Addresses are robot indices 0..N-1 and :data:`GCS`. Deliveries are kept in
    a heap ordered by (time, sequence number), so ties resolve in send order.

    ``partitions`` (sysids: robot i is i + 1, the ground station 255) stop a frame
    before its link sees it. ``radios`` maps a directed link to the
    :class:`RadioSerializer` of its sender's radio; links sharing one serialiser
    share its air time (the frame is serialised once, then handed to each link).
    ``positions`` (N, 2) are the robots' true positions, for links with a range.
    """

    def __init__(
        self,
        n: int,
        links: dict[tuple[int, int], LinkModel],
        partitions: PartitionSchedule | None = None,
        radios: dict[tuple[int, int], RadioSerializer] | None = None,
    ) -> None:
        self.n = n
        self.links = links
        self.now_us = 0
        self._heap: list[tuple[int, int, int, object]] = []
        # Deliveries due at their send time skip the heap: they are appended in send
        # order, which is also (time, count) order.
        self._instant: list[tuple[int, int, int, object]] = []
        self._count = 0
        self.partitions = partitions if partitions is not None and partitions.windows else None
        # Partition windows in integer µs, as PartitionSchedule.blocked times them.
        windows = self.partitions.windows if self.partitions else ()
        self._windows = tuple((round(w.start_s * 1_000_000), round(w.end_s * 1_000_000))
                              for w in windows)  # fmt: skip
        self.radios = radios or {}
        self.blocked = 0  # (frame, receiver) pairs stopped by a partition
        self.transmit_ns = 0  # wall time spent in transmit (the simulator's phase timers)
        # due_spans expands the due frames into per-receiver lists up to this many (frame,
        # receiver) pairs per call, and copies them in one compiled pass above it (same bytes;
        # measured: the two cost the same near 220 pairs).
        self.expand_max = 256
        self._addrs = self.addrs = (*range(n), GCS)  # receiver k's address (k = N: the station)
        self._all = frozenset(self._addrs)
        self.banks = _loss_banks(links)
        ranges: list[float] = []
        self._groups: dict[int, list[_Group]] = {}
        for src in self._addrs:
            groups: dict[int, _Group] = {}
            for dst in self._addrs:
                if dst == src:
                    continue
                radio = self.radios.get((src, dst))
                g = groups.get(id(radio))
                if g is None:
                    g = groups[id(radio)] = _Group(radio)
                link = links[(src, dst)]
                g.targets.append((dst, link, sysid_of(dst), type(link) is PerfectLink))
            for g in groups.values():
                self._sort_receivers(src, g, ranges)
            self._groups[src] = list(groups.values())
        # Neighbour lists with a skin (Verlet lists): valid while no robot has moved more than
        # half the skin since they were built, so a pair's distance has changed by less than
        # the skin. Pairs farther than range + skin are out, nearer than range - skin surely
        # in; only the pairs between are measured, once per tick (when the robots have moved).
        self._ranged = [(src, g) for src in range(n) for g in self._groups[src]
                        if g.ranged_perfect or g.ranged]  # fmt: skip
        self._skin = min(0.5, min(ranges) / 4.0) if ranges else 0.0
        self._flatten_ranged()
        # The senders whose every link hands a frame on unchanged, to receivers fixed for the
        # tick, at a time the frame does not change (no radio serialiser, no stage that draws
        # or queues per frame): transmit_frames puts a tick's frames of one on the air as one.
        self._whole = [all(g.radio is None and not g.others and not g.banked and not g.ranged
                           for g in self._groups[src]) for src in range(n)]  # fmt: skip
        self._deliv = [self._deliveries(src) if self._whole[src] else None for src in range(n)]
        self._block_tables()
        self._ref: np.ndarray | None = None  # positions the lists were built at (None: rebuild)
        self._xy: list[list[float]] | None = None
        self._positions = np.zeros((n, 2))
        self._version = 0  # bumped whenever the positions are set
        self._xy_at = -1  # the positions version of _xy_xy (_xy_now)
        self._solo_at = self._solo_n = -1  # groups measured alone at positions version _solo_at
        self._xy_xy = (np.zeros(0), np.zeros(0))
        self._xy_buf = (np.zeros(n), np.zeros(n))
        self.rebuilds = 0  # neighbour-list rebuilds so far
        self.pairs_measured = 0  # (sender, receiver) distances the rebuilds measured (the grid's)

    def _deliveries(self, src: int) -> tuple[list[tuple[int, np.ndarray]], _Group | None]:
        """A sender whose links all hand frames on unchanged, for transmit_block: (delay,
        receiver indices) of its shared entries merged by delay, and its group with
        ranged_perfect receivers (or None), whose receivers in range hear it at once."""
        by_delay: dict[int, list[np.ndarray]] = {}
        ranged = None
        for g in self._groups[src]:
            for delay, _, members, idx in g.shared:
                idx = self._index_of(members) if idx is None else idx
                by_delay.setdefault(delay, []).append(idx)
            if g.ranged_perfect:
                ranged = g
        return [(d, np.concatenate(v)) for d, v in by_delay.items()], ranged

    def _block_tables(self) -> None:
        """The whole senders' deliveries as transmit_block's compiled gather reads them: per
        delay (``_bdelay``), sender a's receivers at it are ``_bidx[d][_boff[d][a]:_boff[d][a +
        1]]``; ``_brk[a]``: its row among the ranged groups (receivers in range at time 0), or
        -1."""
        n = self.n
        self._bdelay = sorted({d for x in self._deliv if x is not None for d, _ in x[0]})
        self._boff: list[np.ndarray] = []
        self._bidx: list[np.ndarray] = []
        for d in self._bdelay:
            parts = []
            for x in self._deliv:
                got = None if x is None else dict(x[0]).get(d)
                parts.append(_NO_IDX if got is None else got)
            self._boff.append(np.cumsum([0, *map(len, parts)]).astype(np.int64))
            self._bidx.append(np.concatenate(parts) if parts else _NO_IDX)
        self._brk = np.array([-1 if x is None or x[1] is None else x[1].k for x in self._deliv],
                             dtype=np.int64)  # fmt: skip
        self._branged = bool((self._brk >= 0).any())
        if 0 not in self._bdelay and self._branged:
            self._bdelay.insert(0, 0)
            self._boff.insert(0, np.zeros(n + 1, dtype=np.int64))
            self._bidx.insert(0, _NO_IDX)
        self._neg = np.full(self.n + 1, -1, dtype=np.int64)  # a block's codes (_fan_out)
        self._bcache: dict[tuple[int, ...], list[tuple[int, np.ndarray, np.ndarray]]] = {}

    def _sort_receivers(self, src: int, g: _Group, ranges: list[float]) -> None:
        """Sort the receivers of ``src``'s group ``g`` by how their links are served (shared,
        ranged, banked or per link); the ranges met go to ``ranges``."""
        by_delay: dict[int, list[int]] = {}
        banked: dict[int, tuple[LossBank, list[tuple[int, int]]]] = {}
        for dst, link, _, _ in g.targets:
            robots = src != GCS and dst != GCS
            rng_m = _range_only(link)
            delay = _fixed_delay_us(link)
            if rng_m is not None and not robots:
                delay = 0  # the ground station is at distance 0: always in range
            if delay is not None:
                by_delay.setdefault(delay, []).append(dst)
            elif rng_m is not None:
                g.ranged_perfect[dst] = rng_m
                ranges.append(rng_m)
            elif type(link) is NetemLink and link.uses_distance and robots:
                g.ranged[dst] = link
                ranges.append(link.config.range_m)
            elif getattr(link, "_bank", None) is not None:
                banked.setdefault(id(link._bank), (link._bank, []))[1].append((link._row, dst))
            else:
                g.others.append((dst, link))
        for bank, entries in banked.values():
            g.banked.append((bank, np.array([r for r, _ in entries], dtype=np.int64),
                             self._index_of([d for _, d in entries]),
                             np.zeros(len(entries), dtype=np.bool_)))  # fmt: skip
        for delay, members in by_delay.items():
            skip = self._all - frozenset(members)
            if 4 * len(members) < len(skip):  # a few members: cheaper one by one
                g.shared.extend((delay, frozenset(), (m,), None) for m in members)
            else:
                g.shared.append((delay, skip, tuple(members), self._index_of(members)))

    def _index_of(self, addrs: Sequence[int]) -> np.ndarray:
        """Receiver indices (robot i is i, the ground station N) of the addresses ``addrs``."""
        n = self.n
        return np.array([n if a == GCS else a for a in addrs], dtype=np.int64)

    def _flatten_ranged(self) -> None:
        """Every ranged pair in one row per (sender, group), in self._ranged order, so a rebuild
        classifies all of them in one compiled pass: the ranges of the ranged_perfect pairs and
        of the ranged links with other stages (NaN: no such pair) and those links."""
        n, ng = self.n, len(self._ranged)
        self._gsrc = np.array([src for src, _ in self._ranged], dtype=np.int64)
        self._rp_r = np.full((ng, n), np.nan)
        self._cd_r = np.full((ng, n), np.nan)
        self._cd_link: list[dict[int, NetemLink]] = []
        # of those links: the LossBank (index into self._cd_banks; -1: none) and its row
        self._cd_bank = np.full((ng, n), -1, dtype=np.int64)
        self._cd_row = np.zeros((ng, n), dtype=np.int64)
        self._cd_banks: list[LossBank] = []
        bank_ix: dict[int, int] = {}
        for k, (_, g) in enumerate(self._ranged):
            g.k = k
            for dst, r in g.ranged_perfect.items():
                self._rp_r[k, dst] = r
            for dst, link in g.ranged.items():
                self._cd_r[k, dst] = link.config.range_m
                if link._bank is not None:
                    b = bank_ix.setdefault(id(link._bank), len(self._cd_banks))
                    if b == len(self._cd_banks):
                        self._cd_banks.append(link._bank)
                    self._cd_bank[k, dst], self._cd_row[k, dst] = b, link._row
            self._cd_link.append(g.ranged)
        self._any_rp = any(g.ranged_perfect for _, g in self._ranged)
        self._any_cd = any(g.ranged for _, g in self._ranged)
        r_all = [r for _, g in self._ranged for r in (*g.ranged_perfect.values(),
                 *(link.config.range_m for link in g.ranged.values()))]  # fmt: skip
        # the side of the grid's cells: any pair that may be in range is in adjacent cells
        self._reach = max(r_all) * _HI + self._skin if r_all else 0.0
        # the ranged_perfect lists of the last rebuild (receivers surely in range, near the
        # edge with their range), and the receivers in range at positions version _mem_at
        self._sure = self._near = self._near_r = _NO_IDX
        self._sure_off = self._near_off = np.zeros(ng + 1, dtype=np.int64)
        self._mem = _NO_IDX
        self._mem_off: list[int] = [0] * (ng + 1)
        self._mem_off_a = np.zeros(ng + 1, dtype=np.int64)  # the same offsets, as an array
        self._mem_at = -1

    # ------------------------------------------------------------------ positions and neighbours

    @property
    def positions(self) -> np.ndarray:
        """True robot positions (N, 2), m; set them whenever the robots move."""
        return self._positions

    @positions.setter
    def positions(self, value: np.ndarray) -> None:
        self._positions = value
        self._xy = None
        self._version += 1
        ref = self._ref
        if ref is not None:
            lim = 0.25 * self._skin * self._skin
            if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == ref.shape:
                if not _moved_within(value, ref, lim):  # one compiled pass, the same test
                    self._ref = None
                return
            d = value - ref
            moved = float((d * d).sum(axis=1).max()) if len(d) else 0.0
            if not moved <= lim:  # also when non-finite
                self._ref = None

    def _xy_now(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_xy_arrays`, made once per positions version (float64 positions: copied into
        two arrays made once, in one compiled pass)."""
        if self._xy_at != self._version:
            p = self._positions
            if type(p) is np.ndarray and p.dtype == np.float64 and p.shape == (self.n, 2):
                x, y = self._xy_buf
                _split_xy(p, x, y)
                self._xy_xy = (x, y)
            else:
                self._xy_xy = self._xy_arrays()
            self._xy_at = self._version
        return self._xy_xy

    def _xy_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        p = np.array(self._positions, dtype=float)
        return np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])

    def _rebuild(self) -> None:
        """Classify every ranged pair by its distance now (one compiled pass over the pairs
        in the cells around each sender)."""
        x, y = self._xy_arrays()
        ng, n = len(self._ranged), self.n
        if self._any_rp:
            sure, near = np.empty(ng * n, dtype=np.int64), np.empty(ng * n, dtype=np.int64)
            so, no = np.empty(ng + 1, dtype=np.int64), np.empty(ng + 1, dtype=np.int64)
            self.pairs_measured += _classify(
                x, y, self._gsrc, self._rp_r, self._reach, self._skin, True, sure, so, near, no
            )
            self._sure, self._near = sure[: so[-1]], near[: no[-1]]
            self._sure_off, self._near_off = so, no
            rows = np.repeat(np.arange(ng), np.diff(no))
            self._near_r = self._rp_r[rows, self._near]
            self._mem_at = -1
        if self._any_cd:
            near = np.empty(ng * n, dtype=np.int64)
            so, no = np.empty(ng + 1, dtype=np.int64), np.empty(ng + 1, dtype=np.int64)
            self.pairs_measured += _classify(
                x, y, self._gsrc, self._cd_r, self._reach, self._skin, False, near, so, near, no
            )
            self._sort_candidates(no.tolist(), near)
        self._ref = np.array(self._positions, dtype=float)
        self.rebuilds += 1

    def _sort_candidates(self, co: list[int], near: np.ndarray) -> None:
        """The ranged links with other stages that may be in range (group k's receivers are
        near[co[k]:co[k + 1]]): each group's per-link ones in ``cand``; the banked ones as one
        slot per (group, bank) in flat arrays (sender, receivers, bank rows, ranges), so one
        compiled pass per tick finds those in range (:meth:`_banked_now`)."""
        ng = len(self._ranged)
        dst = near[: co[-1]]
        grp = np.repeat(np.arange(ng), np.diff(np.asarray(co)))
        bank = self._cd_bank[grp, dst]
        per_link = bank < 0
        for _, g in self._ranged:
            g.cand, g.cand_banked = [], []
        if per_link.any():
            for k, d in zip(grp[per_link].tolist(), dst[per_link].tolist(), strict=True):
                self._ranged[k][1].cand.append((d, self._cd_link[k][d]))
        banked = ~per_link
        nb = max(1, len(self._cd_banks))
        key = grp[banked] * nb + bank[banked]  # slot order: by group, then bank
        order = np.argsort(key, kind="stable")
        key = key[order]
        self._cb_dst = dst[banked][order]
        self._cb_row = self._cd_row[grp[banked], dst[banked]][order]
        self._cb_r = self._cd_r[grp[banked], dst[banked]][order]
        keys, first = np.unique(key, return_index=True)
        self._cb_src = self._gsrc[keys // nb]
        self._cb_off = [*first.tolist(), len(key)]
        for slot, kb in enumerate(keys.tolist()):
            self._ranged[kb // nb][1].cand_banked.append((self._cd_banks[kb % nb], slot))
        self._cb_in = np.zeros(len(key), dtype=np.bool_)
        self._cb_at = -1  # the positions version _cb_in is for
        self._cb_now: list[tuple[int, np.ndarray, np.ndarray] | None] = [None] * len(keys)

    def _banked_now(self) -> None:
        """Which banked candidates are in range at the positions now (NetemLink's range stage:
        a link drops a frame farther than its range before any draw), one compiled pass; a
        distance within 1e-12 of the range is decided by math.hypot, as the link's own."""
        x, y = self._xy_arrays()
        src, dst, r, off, inside = self._cb_src, self._cb_dst, self._cb_r, self._cb_off, self._cb_in
        if _within(x, y, src, np.array(off, dtype=np.int64), dst, r, inside):
            xs, ys, ds, rs = x.tolist(), y.tolist(), dst.tolist(), r.tolist()
            for k, a in enumerate(src.tolist()):
                for t in range(off[k], off[k + 1]):
                    b = ds[t]
                    inside[t] = not math.hypot(xs[a] - xs[b], ys[a] - ys[b]) > rs[t]
        self._cb_at = self._version

    def _banked_in_range(self, k: int) -> tuple[int, np.ndarray, np.ndarray]:
        """(version, bank rows, receivers) of slot k's candidates in range now."""
        now = self._cb_now[k]
        if now is None or now[0] != self._version:
            if self._cb_at != self._version:
                self._banked_now()
            a, b = self._cb_off[k], self._cb_off[k + 1]
            sel = self._cb_in[a:b]
            now = self._cb_now[k] = (self._version, self._cb_row[a:b][sel], self._cb_dst[a:b][sel])
        return now

    def _members_now(self) -> None:
        """Every ranged_perfect group's receivers in range at the positions now (one compiled
        pass over the lists' pairs near the edge); a pair within 1e-12 of its range is
        decided by the float64 distance every per-link path uses (math.hypot)."""
        x, y = self._xy_now()
        mem = np.empty(len(self._sure) + len(self._near), dtype=np.int64)
        off = np.empty(len(self._ranged) + 1, dtype=np.int64)
        so, no, near, near_r = self._sure_off, self._near_off, self._near, self._near_r
        if _in_range(x, y, self._gsrc, self._sure, so, near, near_r, no, mem, off):
            xs, ys = x.tolist(), y.tolist()
            parts = []
            for k, a in enumerate(self._gsrc.tolist()):
                parts.append(self._sure[so[k] : so[k + 1]])
                edge = zip(near[no[k] : no[k + 1]].tolist(), near_r[no[k] : no[k + 1]].tolist())
                ok = [b for b, r in edge if math.hypot(xs[a] - xs[b], ys[a] - ys[b]) <= r]
                parts.append(np.array(ok, dtype=np.int64))
            lens = [len(parts[2 * k]) + len(parts[2 * k + 1]) for k in range(len(self._ranged))]
            mem = np.concatenate(parts) if parts else _NO_IDX
            off = np.cumsum([0, *lens])
        self._mem, self._mem_off, self._mem_off_a = mem, off.tolist(), np.asarray(off, dtype=np.int64)
        self._mem_at = self._version

    def _partition_open(self, t_us: int) -> bool:
        for start, end in self._windows:
            if start <= t_us < end:
                return True
        return False

    def _distance(self, a: int, b: int) -> float:
        if a == GCS or b == GCS:
            return 0.0
        d = self._positions[a] - self._positions[b]
        return math.hypot(d[0], d[1])

    # ------------------------------------------------------------------ sending

    def sender(self, src: int) -> Callable[[bytes], None]:
        def send(frame: bytes) -> None:
            self.transmit(src, frame)

        return send

    def transmit(self, src: int, frame: bytes) -> None:
        """Put ``frame`` from address ``src`` on the air at :attr:`now_us`."""
        t0 = _clock()
        self._transmit(src, frame)
        self.transmit_ns += _clock() - t0

    def transmit_frames(self, src: int, data: bytes, start: int, ends: Sequence[int]) -> None:
        """Put robot ``src``'s frames ``data[start:ends[0]]``, ``data[ends[0]:ends[1]]``, ...
        on the air at :attr:`now_us`, in order: the deliveries :meth:`due_spans` gives are
        those of one :meth:`transmit` per frame. Where each of the sender's links hands every
        frame on unchanged at one time to receivers fixed for the tick (perfect, fixed-delay
        and ranged-perfect links, no radio serialiser) and no partition window is open, the
        frames travel as one delivery of their bytes back to back: no other frame is sent
        between them, so each receiver's arrive back to back anyway, and due_spans joins a
        receiver's deliveries. Otherwise each frame goes on its own."""
        t0 = _clock()
        if self._whole[src] and (self.partitions is None or not self._partition_open(self.now_us)):
            self._transmit(src, data[start : ends[-1]])
        else:
            for e in ends:
                self._transmit(src, data[start:e])
                start = e
        self.transmit_ns += _clock() - t0

    def transmit_block(self, srcs: Sequence[int], data: bytes, start: int, ends: Sequence[int],
                       first: Sequence[int]) -> None:  # fmt: skip
        """Robots ``srcs[0]``, ``srcs[1]``, ... each put their frames of this tick on the air at
        :attr:`now_us`, one sender after the other: sender k's frames (at least one) end at
        ``ends[first[k]:first[k + 1]]``, the first of sender 0's at ``start``, each frame starting
        where the one before ends. The deliveries are those of :meth:`transmit_frames` per sender,
        in this order. The frames of consecutive senders that :meth:`transmit_frames` would put on
        the air as one (every link hands frames on unchanged to receivers fixed for the tick, no
        partition window open) travel as one queue entry per delivery time: no other frame is
        sent between theirs, so each receiver's arrive in the senders' order anyway, back to back;
        each receiver gets the bytes of the senders whose links reach it at that time."""
        t0 = _clock()
        whole = self._whole
        if self.partitions is not None and self._partition_open(self.now_us):
            whole = [False] * self.n
        bnd = [start, *(ends[f - 1] for f in first[1 : len(srcs) + 1])]  # k's: bnd[k]:bnd[k + 1]
        k, m = 0, len(srcs)
        while k < m:
            e = k
            while e < m and whole[srcs[e]]:
                e += 1
            if e - k >= 2:
                self._block(srcs[k:e], data, bnd[k : e + 1])
                k = e
                continue
            src = srcs[k]
            if whole[src]:
                self._transmit(src, data[bnd[k] : bnd[k + 1]])
            else:
                a = bnd[k]
                for b in ends[first[k] : first[k + 1]]:
                    self._transmit(src, data[a:b])
                    a = b
            k += 1
        self.transmit_ns += _clock() - t0

    @property
    def passes_through(self) -> bool:
        """Whether every robot's frames reach receivers fixed for the run, unchanged and at no
        delay: every robot's links whole (:meth:`transmit_block`), none ranged, no partition.
        Then :attr:`receivers_at0` are every robot's receivers, and a caller may fan a tick's
        frames out itself (sitl/sim/fused.py) while :attr:`idle`, counting each tick's frames
        as one queue entry (:meth:`count_block`)."""
        return (self.partitions is None and all(self._whole) and self._bdelay == [0]
                and not self._branged)  # fmt: skip

    @property
    def receivers_at0(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(off, idx, ranged row) of the whole senders' receivers at delay 0, as the gather of
        :meth:`transmit_block` reads them: sender a's are ``idx[off[a]:off[a + 1]]``."""
        return self._boff[0], self._bidx[0], self._brk

    @property
    def banked_through(self) -> tuple[tuple[np.ndarray, ...], LossBank] | None:
        """When every robot's links hand frames on at no delay, unchanged, to receivers fixed for
        the run, but for a loss stage that one LossBank runs (no radio serialiser, range,
        partition or other stage): per robot a, its perfect receivers ``s_idx[s_off[a]:s_off[a +
        1]]`` in ``s_nent[a]`` queue entries and its rows of the bank ``b_rows[b_off[a]:b_off[a +
        1]]`` with their receivers ``b_dsts`` (the same slice), as :meth:`_transmit` serves them:
        ((s_off, s_idx, s_nent, b_off, b_rows, b_dsts), bank). None otherwise (and when no link
        is lossy: :attr:`passes_through`)."""
        if self.partitions is not None:
            return None
        bank = None
        s_idx: list[int] = []
        b_rows: list[int] = []
        b_dsts: list[int] = []
        s_off, s_nent, b_off = [0], [], [0]
        for a in range(self.n):
            groups = self._groups[a]
            if len(groups) != 1:
                return None
            g = groups[0]
            if g.radio is not None or g.others or g.ranged or g.ranged_perfect or len(g.banked) > 1:
                return None
            for delay, _, members, idx in g.shared:
                if delay != 0:
                    return None
                s_idx += (self._index_of(members) if idx is None else idx).tolist()
            s_off.append(len(s_idx))
            s_nent.append(len(g.shared))
            for bk, rows, dsts, _ in g.banked:
                bank = bk if bank is None else bank
                if bk is not bank or bk.delay_us != 0:
                    return None
                b_rows += rows.tolist()
                b_dsts += dsts.tolist()
            b_off.append(len(b_rows))
        if bank is None:
            return None
        arrays = (s_off, s_idx, s_nent, b_off, b_rows, b_dsts)
        return tuple(np.array(x, dtype=np.int64) for x in arrays), bank

    @property
    def idle(self) -> bool:
        """Nothing is on the air: no delivery is queued."""
        return not self._heap and not self._instant

    def count_block(self, entries: int = 1) -> None:
        """A block of frames a caller delivers itself went on the air: the queue's send count
        moves as :meth:`transmit_block` (or :meth:`_transmit`, ``entries`` queue entries) would
        move it (it orders deliveries of one time)."""
        self._count += entries

    def _block(self, srcs: Sequence[int], data: bytes, bnd: list[int]) -> None:
        """The frames of whole senders ``srcs`` (sender k's at ``data[bnd[k]:bnd[k + 1]]``), one
        :class:`_Block` per delivery time; each sender's receivers at each delay gathered in one
        compiled pass (:func:`_gather`; at delay 0 with its ranged receivers in range now, found
        for these senders alone by :func:`_gather_near` unless the tick's are known already).
        Without ranged receivers they depend on the senders alone: kept per set of senders."""
        t = self.now_us
        lens = [bnd[k + 1] - bnd[k] for k in range(len(srcs))]
        piece = data[bnd[0] : bnd[-1]]
        if self._branged:
            got = self._receivers(srcs)
        else:
            key = tuple(srcs)
            got = self._bcache.get(key)
            if got is None:
                if len(self._bcache) >= _BCACHE_MAX:
                    self._bcache.clear()
                got = self._bcache[key] = self._receivers(srcs)
        for delay, mlen, idx in got:
            self._count += 1
            ev = (t + delay, self._count, _BLOCK, _Block(piece, lens, mlen, idx))
            if delay == 0:
                self._instant.append(ev)
            else:
                heapq.heappush(self._heap, ev)

    def _receivers(self, srcs: Sequence[int]) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """(delay, each sender's number of receivers, the receivers) of whole senders ``srcs``
        at each delay they reach someone at (:meth:`_block`)."""
        m = len(srcs)
        sa = np.array(srcs, dtype=np.int64)
        if self._branged and self._ref is None:
            self._rebuild()
        cap = m * (self.n + 1)
        got = []
        for q, delay in enumerate(self._bdelay):
            out = np.empty(cap, dtype=np.int64)
            mlen = np.empty(m, dtype=np.int64)
            tot = -1
            if delay == 0 and self._branged and self._mem_at != self._version:
                x, y = self._xy_now()
                tot = _gather_near(sa, self._boff[q], self._bidx[q], self._brk, x, y, self._sure,
                                   self._sure_off, self._near, self._near_r, self._near_off, out,
                                   mlen)  # fmt: skip
                if tot < 0:  # a distance at the edge: every group's members, as _members_now
                    self._members_now()
            if tot < 0:
                tot = _gather(sa, self._boff[q], self._bidx[q], self._brk, self._mem_off_a,
                              self._mem, delay == 0 and self._branged, out, mlen)  # fmt: skip
            if tot:
                got.append((delay, mlen, out[:tot]))
        return got

    def _ranged_members(self, g: _Group) -> np.ndarray:
        """The ranged_perfect receivers of group ``g`` in range at the positions now: the first
        few groups asked after the robots moved are measured on their own (one compiled call
        each, :func:`_members_into`), then every group's at once (:meth:`_members_now`)."""
        if self._ref is None:
            self._rebuild()
        v = self._version
        if g.members_at != v:
            if self._mem_at != v:
                if self._solo_at != v:
                    self._solo_at, self._solo_n = v, 0
                if self._solo_n < _SOLO_MAX:
                    self._solo_n += 1
                    x, y = self._xy_now()
                    out = np.empty(self.n, dtype=np.int64)
                    m = _members_into(x, y, int(self._gsrc[g.k]), g.k, self._sure, self._sure_off,
                                      self._near, self._near_r, self._near_off, out, 0)  # fmt: skip
                    if m >= 0:
                        g.members, g.members_at = out[:m], v
                        return g.members
                self._members_now()  # the first ranged frame since the robots moved
            k, off = g.k, self._mem_off
            g.members = self._mem[off[k] : off[k + 1]]
            g.members_at = v
        return g.members

    def _transmit(self, src: int, frame: bytes) -> None:
        t = self.now_us
        part = self.partitions
        if part is not None and self._partition_open(t):
            self._transmit_partitioned(src, frame, t, part)
            return
        heap = self._heap
        instant = self._instant
        for g in self._groups[src]:
            t_air = t
            if g.radio is not None:
                t_air = g.radio.send(t, frame)
                if t_air is None:
                    continue
            for delay, skip, members, idx in g.shared:
                if len(members) == 1:
                    self._count += 1
                    ev = (t_air + delay, self._count, members[0], frame)
                else:
                    self._count += 1
                    ev = (t_air + delay, self._count, _SHARED, _Shared(frame, skip, idx))
                if delay == 0 and t_air == t:
                    instant.append(ev)
                else:
                    heapq.heappush(heap, ev)
            if g.ranged_perfect or g.ranged:
                self._transmit_ranged(src, frame, t, t_air, g)
            for dst, link in g.others:
                dist = self._distance(src, dst) if link.uses_distance else 0.0
                for t_del, data in link.transmit(t_air, frame, dist):
                    self._count += 1
                    heapq.heappush(heap, (t_del, self._count, dst, data))
            for bank, rows, dsts, keep in g.banked:
                bank.keep(rows, keep)
                self._push_kept(t_air + bank.delay_us, frame, dsts, keep)

    def _transmit_ranged(self, src: int, frame: bytes, t: int, t_air: int, g: _Group) -> None:
        if self._ref is None:
            self._rebuild()
        heap = self._heap
        members = self._ranged_members(g) if g.ranged_perfect else _NO_IDX
        if len(members):
            self._count += 1
            data = frame if len(members) == 1 else _Multi(frame, members)
            ev = (t_air, self._count, int(members[0]) if len(members) == 1 else _MULTI, data)
            if t_air == t:
                self._instant.append(ev)
            else:
                heapq.heappush(heap, ev)
        if g.cand:
            self._transmit_per_link(src, frame, t_air, g.cand)
        for bank, k in g.cand_banked:
            _, rows, dsts = self._banked_in_range(k)  # the same for the sender's frames this tick
            if len(rows):
                keep = np.empty(len(rows), dtype=np.bool_)
                bank.keep(rows, keep)
                self._push_kept(t_air + bank.delay_us, frame, dsts, keep)

    def _transmit_per_link(self, src: int, frame: bytes, t_air: int,
                           cand: list[tuple[int, LinkModel]]) -> None:  # fmt: skip
        """``frame`` through each ranged link of ``cand`` that has other stages, with its
        distance (the link's range stage drops it beyond the range, before any draw)."""
        xy = self._xy
        if xy is None:
            xy = self._xy = self._positions.tolist()
        x, y = xy[src]
        heap = self._heap
        for dst, link in cand:
            p = xy[dst]
            for t_del, out in link.transmit(t_air, frame, math.hypot(x - p[0], y - p[1])):
                self._count += 1
                heapq.heappush(heap, (t_del, self._count, dst, out))

    def _push_kept(self, t_del: int, frame: bytes, dsts: np.ndarray, keep: np.ndarray) -> None:
        """One queue entry for the receivers ``dsts`` (receiver indices) whose loss stage kept
        ``frame`` (they all get it at ``t_del``; each receiver's arrival order is as with one
        entry each)."""
        members = dsts[keep[: len(dsts)]]
        if not len(members):
            return
        self._count += 1
        if len(members) == 1:
            m = int(members[0])
            heapq.heappush(self._heap, (t_del, self._count, GCS if m == self.n else m, frame))
        else:
            heapq.heappush(self._heap, (t_del, self._count, _MULTI, _Multi(frame, members)))

    def _transmit_partitioned(
        self, src: int, frame: bytes, t: int, part: PartitionSchedule
    ) -> None:
        """A partition window is open: check every receiver on its own (the general path)."""
        heap = self._heap
        s_sys = sysid_of(src)
        for g in self._groups[src]:
            t_air = t
            if g.radio is not None:
                t_air = g.radio.send(t, frame)
                if t_air is None:
                    continue
            for dst, link, d_sys, perfect in g.targets:
                if part.blocked(t, s_sys, d_sys):
                    self.blocked += 1
                    continue
                if perfect and t_air == t:
                    self._count += 1
                    self._instant.append((t, self._count, dst, frame))
                    continue
                dist = self._distance(src, dst) if link.uses_distance else 0.0
                for t_del, data in link.transmit(t_air, frame, dist):
                    self._count += 1
                    heapq.heappush(heap, (t_del, self._count, dst, data))

    # ------------------------------------------------------------------ receiving

    def next_due_us(self) -> int | None:
        """Time of the earliest delivery still pending (None: nothing in flight)."""
        heap, inst = self._heap, self._instant
        if inst:
            return min(inst[0][0], heap[0][0]) if heap else inst[0][0]
        return heap[0][0] if heap else None

    def _pop_due(self, t_us: int) -> list[tuple[int, object]]:
        """The deliveries due at or before ``t_us``: (destination, data) in (time, count) order."""
        heap = self._heap
        inst = self._instant
        if not heap or heap[0][0] > t_us:  # only instant deliveries due: already in order
            out = [(ev[2], ev[3]) for ev in inst]
            inst.clear()
            return out
        out = []
        i = 0
        n_inst = len(inst)
        while True:  # merge the heap and the instant list in (time, count) order
            take_heap = heap and heap[0][0] <= t_us
            take_inst = i < n_inst and inst[i][0] <= t_us
            if take_heap and take_inst:
                take_inst = inst[i][:2] < heap[0][:2]
                take_heap = not take_inst
            if take_inst:
                ev = inst[i]
                i += 1
            elif take_heap:
                ev = heapq.heappop(heap)
            else:
                break
            out.append((ev[2], ev[3]))
        del inst[:i]
        return out

    def due(self, t_us: int) -> dict[int, list[bytes]]:
        """Pop the deliveries due at or before ``t_us``: destination -> datagrams in arrival
        order (one datagram per delivered frame, or per :meth:`transmit_frames` it delivered
        as one)."""
        recv = self._expand(self._pop_due(t_us))
        return {a: got for a in self._addrs if (got := recv[a]) is not None}

    def _expand(self, events: list[tuple[int, object]]) -> list[list[bytes] | None]:
        """Each receiver's frames of ``events``, in arrival order, indexed by address (the
        ground station, -1, is the last); None for a receiver that gets nothing."""
        recv: list[list[bytes] | None] = [None] * (self.n + 1)
        addrs = self._addrs
        for dst, data in events:
            if dst == _SHARED:
                frame, skip = data.frame, data.skip  # type: ignore[attr-defined]
                for a in addrs:
                    if a not in skip:
                        got = recv[a]
                        if got is None:
                            recv[a] = [frame]
                        else:
                            got.append(frame)
            elif dst == _MULTI:
                frame = data.frame  # type: ignore[attr-defined]
                for a in data.idx.tolist():  # type: ignore[attr-defined]  # index N is recv[-1]
                    got = recv[a]
                    if got is None:
                        recv[a] = [frame]
                    else:
                        got.append(frame)
            elif dst == _BLOCK:  # each sender's bytes, one datagram, to its receivers
                whole, idx = data.data, data.idx.tolist()  # type: ignore[attr-defined]
                off = m = 0
                for ln, ml in zip(data.lens, data.mlen.tolist()):  # type: ignore[attr-defined]
                    frame = whole[off : off + ln]
                    for a in idx[m : m + ml]:
                        got = recv[a]
                        if got is None:
                            recv[a] = [frame]
                        else:
                            got.append(frame)
                    off += ln
                    m += ml
            else:
                got = recv[dst]
                if got is None:
                    recv[dst] = [data]  # type: ignore[list-item]
                else:
                    got.append(data)  # type: ignore[arg-type]
        return recv

    def due_joined(self, t_us: int) -> list[tuple[int, bytes]]:
        """:meth:`due_spans` as a list, for tests and tools: (destination, its deliveries due at
        or before ``t_us`` joined in arrival order) by address, receivers with nothing left out.
        The same bytes as joining :meth:`due`'s lists."""
        spans = self.due_spans(t_us)
        if spans is None:
            return []
        data, starts = spans
        st = starts.tolist()
        return [(a, data[st[k] : st[k + 1]]) for k, a in enumerate(self._addrs)
                if st[k + 1] > st[k]]  # fmt: skip

    def due_spans(self, t_us: int) -> tuple[bytes, np.ndarray] | None:
        """The deliveries due at or before ``t_us`` in one buffer: receiver k's (robot index k,
        the ground station N) joined in arrival order at ``data[starts[k]:starts[k + 1]]``
        (int64 ``starts``, N + 2 long); None when nothing is due. Up to :attr:`expand_max`
        (frame, receiver) pairs through one Python list per receiver, above it (or when the only
        entry due is a :class:`_Block`) in one compiled pass (:func:`_fan_out`); the same bytes."""
        events = self._pop_due(t_us)
        if not events:
            return None
        if len(events) == 1 and events[0][0] == _BLOCK:  # the batched lockstep's usual tick
            blk: _Block = events[0][1]  # type: ignore[assignment]
            starts = np.empty(self.n + 2, dtype=np.int64)
            out = _fan_out(self._neg[: len(blk.lens)], np.array(blk.lens, dtype=np.int64),
                           np.frombuffer(blk.data, dtype=np.uint8), blk.idx, blk.mlen, starts)  # fmt: skip
            return out.tobytes(), starts
        pairs = 0
        for dst, data in events:
            pairs += len(data.idx) if dst < GCS else 1  # type: ignore[attr-defined]
        if pairs > self.expand_max:
            return self._fan_out(events)
        recv = self._expand(events)  # recv[-1]: the ground station, receiver N
        parts: list[bytes] = []
        starts = [0]
        acc = 0
        for got in recv:
            if got is not None:
                parts += got
                for f in got:
                    acc += len(f)
            starts.append(acc)
        return b"".join(parts), np.array(starts, dtype=np.int64)

    def _fan_out(self, events: list[tuple[int, object]]) -> tuple[bytes, np.ndarray]:
        """Every receiver's frames of ``events`` copied in arrival order into one buffer,
        receiver k's at ``starts[k]:starts[k + 1]`` (k: robot index, N the ground station): one
        compiled pass over the (frame, receiver) pairs."""
        n = self.n
        frames: list[bytes] = []
        codes: list[int] = []
        lens: list[int] = []
        parts: list[np.ndarray] = []
        mlen: list[int] = []
        for dst, data in events:
            if dst == _BLOCK:  # one piece per sender, each to its receivers
                frames.append(data.data)  # type: ignore[attr-defined]
                parts.append(data.idx)  # type: ignore[attr-defined]
                codes += [-1] * len(data.lens)  # type: ignore[attr-defined]
                lens += data.lens  # type: ignore[attr-defined]
                mlen += data.mlen.tolist()  # type: ignore[attr-defined]
            elif dst < GCS:  # _SHARED or _MULTI: its receivers' indices
                frames.append(data.frame)  # type: ignore[attr-defined]
                parts.append(data.idx)  # type: ignore[attr-defined]
                codes.append(-1)
                lens.append(len(data.frame))  # type: ignore[attr-defined]
                mlen.append(len(data.idx))  # type: ignore[attr-defined]
            else:
                frames.append(data)  # type: ignore[arg-type]
                codes.append(n if dst == GCS else dst)
                lens.append(len(data))  # type: ignore[arg-type]
        whole = b"".join(frames)
        mem = np.concatenate(parts) if parts else _NO_IDX
        starts = np.empty(n + 2, dtype=np.int64)
        out = _fan_out(np.array(codes, dtype=np.int64), np.array(lens, dtype=np.int64),
                       np.frombuffer(whole, dtype=np.uint8), mem, np.array(mlen, dtype=np.int64),
                       starts)  # fmt: skip
        return out.tobytes(), starts


@njit(cache=True)
def _fan_out(codes, lens, whole, mem, mlen, starts):  # pragma: no cover - compiled
    """Frame e (``whole``'s bytes, ``lens[e]`` long, in order) goes to receiver ``codes[e]``,
    or (code -1) to the next ``mlen[j]`` receivers of ``mem``. Returns each receiver's frames
    in order, receiver k's at ``starts[k]:starts[k + 1]`` (``starts``: receivers + 1 long)."""
    nr = starts.shape[0] - 1
    acc = fan_sizes(codes, lens, mem, mlen, starts, np.zeros(nr, dtype=np.int64))
    out = np.empty(acc, dtype=np.uint8)
    fan_copy(codes, lens, whole, mem, mlen, starts, out, np.empty(nr, dtype=np.int64))
    return out


@njit(cache=True)
def fan_sizes(codes, lens, mem, mlen, starts, size):  # pragma: no cover - compiled
    """The first pass of :func:`_fan_out`: each receiver's offset into ``starts`` (``size``: a
    zeroed scratch, one per receiver); returns the bytes of all receivers."""
    nr = starts.shape[0] - 1
    m = 0
    j = 0
    for e in range(codes.shape[0]):
        c = codes[e]
        if c >= 0:
            size[c] += lens[e]
        else:
            for q in range(m, m + mlen[j]):
                size[mem[q]] += lens[e]
            m += mlen[j]
            j += 1
    acc = 0
    for k in range(nr):
        starts[k] = acc
        acc += size[k]
    starts[nr] = acc
    return acc


@njit(cache=True)
def fan_copy(codes, lens, whole, mem, mlen, starts, out, pos):  # pragma: no cover - compiled
    """The second pass of :func:`_fan_out`: the frames into ``out`` at the offsets
    :func:`fan_sizes` put in ``starts`` (``pos``: a scratch, one per receiver)."""
    nr = starts.shape[0] - 1
    for k in range(nr):
        pos[k] = starts[k]
    m = 0
    j = 0
    off = 0
    for e in range(codes.shape[0]):
        c = codes[e]
        ln = lens[e]
        src = whole[off : off + ln]
        if c >= 0:
            p = pos[c]
            dst = out[p : p + ln]
            for i in range(ln):  # element by element through views: 2.5x a slice assignment
                dst[i] = src[i]
            pos[c] = p + ln
        else:
            for q in range(m, m + mlen[j]):
                k = mem[q]
                p = pos[k]
                dst = out[p : p + ln]
                for i in range(ln):
                    dst[i] = src[i]
                pos[k] = p + ln
            m += mlen[j]
            j += 1
        off += ln


def build_network(
    sc: Scenario, opt: Any, n: int, link_seed: np.random.SeedSequence
) -> tuple[RadioNetwork, dict[tuple[int, int], NetemConfig]]:
    """The radio network of ``n`` robots and the ground station, from the scenario's [links]
    and the run's overrides ``opt`` (a :class:`~sitl.sim.world.RunOptions`: ``opt.links``, or
    ``opt.link_factory``); every directed link draws from its own child of ``link_seed``.
    Also returns each link's configuration (empty with a factory)."""
    addrs = [*range(n), GCS]
    # Child k of link_seed, exactly as link_seed.spawn(len(addrs) ** 2)[k] would make it, built
    # only for the links that draw (spawning 63,000 children for 250 robots takes seconds).
    # Nothing else spawns from link_seed.
    base = link_seed.n_children_spawned

    def child(k: int) -> np.random.SeedSequence:
        return np.random.SeedSequence(link_seed.entropy, spawn_key=(*link_seed.spawn_key, base + k),
                                      pool_size=link_seed.pool_size)  # fmt: skip

    plan = sc.link_plan
    links: dict[tuple[int, int], LinkModel] = {}
    radios: dict[tuple[int, int], RadioSerializer] = {}
    shared: dict[tuple[int | None, int, int], RadioSerializer] = {}
    stripped: dict[NetemConfig, NetemConfig] = {}
    link_configs: dict[tuple[int, int], NetemConfig] = {}
    perfect = PerfectLink()  # stateless: one instance serves every perfect link
    # Links that draw nothing and hold no state (a fixed delay, a range and nothing else)
    # are shared too, one instance per configuration: they have no stream to keep apart.
    stateless: dict[NetemConfig, NetemLink] = {}
    for a_i, a in enumerate(addrs):
        for b_i, b in enumerate(addrs):
            if a == b:
                continue
            k = a_i * len(addrs) + b_i
            if opt.link_factory is not None:
                links[(a, b)] = opt.link_factory(a, b, np.random.default_rng(child(k)))
                continue
            cfg = plan.config(sysid_of(a), sysid_of(b), opt.links)
            link_configs[(a, b)] = cfg
            if plan.radio != "per_link" and cfg.rate_bps is not None:
                # per_sender: one transmit queue per sending radio; channel: one for all
                key = (a if plan.radio == "per_sender" else None, cfg.rate_bps, cfg.limit_frames)
                if key not in shared:
                    shared[key] = RadioSerializer(cfg.rate_bps, cfg.limit_frames)
                radios[(a, b)] = shared[key]
                if cfg not in stripped:
                    stripped[cfg] = NetemConfig.from_mapping(
                        {k: v for k, v in cfg.to_mapping().items()
                         if k not in ("rate_bps", "limit_frames")},  # fmt: skip
                        "link",
                    )
                cfg = stripped[cfg]
            # A perfect link draws nothing: its generator is never built (a child seed is a
            # pure function of its position, so the other links' streams do not move).
            if cfg.is_perfect:
                links[(a, b)] = perfect
            elif _config_kind(cfg) != (None, None):
                link = stateless.get(cfg)
                if link is None:
                    link = stateless[cfg] = NetemLink(cfg, np.random.default_rng(child(k)))
                links[(a, b)] = link
            else:
                links[(a, b)] = NetemLink(cfg, np.random.default_rng(child(k)))
    return RadioNetwork(n, links, plan.partitions, radios), link_configs
