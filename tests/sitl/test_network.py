"""The radio network: shared deliveries and the range grid change cost, never bytes."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

from protocol.link import PerfectLink
from protocol.netem import NetemConfig, NetemLink, PartitionSchedule, PartitionWindow
from sitl.sim.links import sysid_of
from sitl.sim.network import GCS, RadioNetwork, RadioSerializer


class _Reference:
    """Every frame through one directed link per receiver, one heap entry per delivery:
    the network as the netem vocabulary defines it, with no sharing and no grid."""

    def __init__(self, n, links, partitions, radios):
        self.n, self.links, self.part, self.radios = n, links, partitions, radios
        self.heap: list = []
        self.count = 0
        self.positions = np.zeros((n, 2))

    def transmit(self, t, src, frame):
        addrs = [*range(self.n), GCS]
        sent: dict[int, int | None] = {}
        for dst in addrs:
            if dst == src:
                continue
            radio = self.radios.get((src, dst))
            if id(radio) not in sent:
                sent[id(radio)] = t if radio is None else radio.send(t, frame)
            t_air = sent[id(radio)]
            if t_air is None:
                continue
            if self.part is not None and self.part.blocked(t, sysid_of(src), sysid_of(dst)):
                continue
            d = 0.0
            if src != GCS and dst != GCS:
                v = self.positions[src] - self.positions[dst]
                d = math.hypot(v[0], v[1])
            for t_del, data in self.links[(src, dst)].transmit(t_air, frame, d):
                self.count += 1
                heapq.heappush(self.heap, (t_del, self.count, dst, data))

    def due(self, t):
        out: dict[int, list[bytes]] = {}
        while self.heap and self.heap[0][0] <= t:
            _, _, dst, data = heapq.heappop(self.heap)
            out.setdefault(dst, []).append(data)
        return {a: b"".join(v) for a, v in out.items()}


CONFIGS = [
    NetemConfig(),
    NetemConfig(delay_ms=20.0),
    NetemConfig(delay_ms=20.0),  # identical to the one above: shares its deliveries
    NetemConfig(range_m=4.0),
    NetemConfig(range_m=6.0, loss=0.2),
    NetemConfig(range_m=5.0, range_loss_exponent=2.0),
    NetemConfig(loss=0.3, delay_ms=5.0, jitter_ms=4.0),
    NetemConfig(duplicate=0.2, corrupt=0.1, delay_ms=3.0, reorder=0.3),
    NetemConfig(ge=(0.1, 0.3, 1.0, 0.0)),
    # loss stage only (a LossBank runs it for a batch of receivers): 9..12
    NetemConfig(loss=0.25, delay_ms=5.0),
    NetemConfig(ge=(0.05, 0.3, 0.8, 0.1), delay_ms=2.0),
    NetemConfig(range_m=6.0, ge=(0.1, 0.4, 1.0, 0.0)),
    NetemConfig(loss=1.0),  # certain loss: still one draw per frame
]


def _links(n, pick, seed):
    """Two identical sets of link models (same configs, same seeds), one per network."""
    ss = np.random.SeedSequence(seed).spawn((n + 1) ** 2)
    addrs = [*range(n), GCS]
    a, b = {}, {}
    k = 0
    for s in addrs:
        for d in addrs:
            k += 1
            if s == d:
                continue
            cfg = CONFIGS[pick(s, d)]
            if cfg.is_perfect:
                a[(s, d)] = b[(s, d)] = PerfectLink()
            else:
                a[(s, d)] = NetemLink(cfg, np.random.default_rng(ss[k]))
                b[(s, d)] = NetemLink(cfg, np.random.default_rng(ss[k]))
    return a, b


#: Link mixes: which CONFIGS entry serves each directed link.
MIXES = {
    "perfect": lambda s, d: 0,
    "fixed_delay": lambda s, d: 1 + (s + d) % 2,
    "mixed": lambda s, d: (3 * s + d) % len(CONFIGS),
    "ranged": lambda s, d: 3 + (s * d) % 3 if GCS not in (s, d) else 0,
    "ranged_walk": lambda s, d: 3 + (s * d) % 3 if GCS not in (s, d) else 0,
    "ranged_perfect": lambda s, d: 3 if GCS not in (s, d) else 0,
    "radios_and_partition": lambda s, d: (s + 2 * d) % 3,
    "lossy": lambda s, d: 9 + (s + d) % 4,
    "lossy_ranged_walk": lambda s, d: (4, 11)[(s + d) % 2] if GCS not in (s, d) else 9,
    "lossy_radios_and_partition": lambda s, d: (9, 10, 12)[(s + 2 * d) % 3],
    # a sender's frames reach some receivers at once and the others 20 ms later
    "two_delays": lambda s, d: (0, 1)[(s + d) % 2],
    # robots 0-3 on perfect links, 4-7 ranged-perfect (the ground station at once), 8-11 lossy
    "some_whole": lambda s, d: 0 if s < 4 or s == GCS else (3 if d != GCS else 0) if s < 8 else 9,
}


def _mix(n, mix):
    """Two identical sets of links for ``mix`` (MIXES), its partition schedule (or None) and
    two identical sets of radio serialisers."""
    links_a, links_b = _links(n, MIXES[mix], 9)
    part = None
    radios_a: dict = {}
    radios_b: dict = {}
    if mix.endswith("radios_and_partition"):
        part = PartitionSchedule([PartitionWindow(0.05, 0.15, ((1, 2, 3, 4), (5, 6, 7)))])
        for s in range(n):  # robots 0..5 on a shared 30 kbit/s radio each
            if s < 6:
                ra, rb = RadioSerializer(30000, 8), RadioSerializer(30000, 8)
                for d in [*range(n), GCS]:
                    if d != s:
                        radios_a[(s, d)], radios_b[(s, d)] = ra, rb
    return links_a, links_b, part, radios_a, radios_b


@pytest.mark.parametrize("expand_max", [0, 100_000], ids=["compiled", "expanded"])
@pytest.mark.parametrize("mix", ["perfect", "fixed_delay", "mixed", "ranged", "ranged_walk", "radios_and_partition",
                                 "lossy", "lossy_ranged_walk", "lossy_radios_and_partition"])
def test_every_receiver_gets_the_bytes_of_one_link_per_receiver(mix, expand_max):
    # Given 12 robots moving at random and a link mix, in the network and in a reference
    # that pushes every (frame, receiver) pair through its own link
    n = 12
    rng = np.random.default_rng(5)
    links_a, links_b, part, radios_a, radios_b = _mix(n, mix)
    net = RadioNetwork(n, links_a, part, radios_a)
    net.expand_max = expand_max  # 0: every tick through the compiled fan-out
    ref = _Reference(n, links_b, part, radios_b)
    frames = [bytes([0xFD, k % 40, *rng.integers(0, 256, 10 + k % 40).tolist()]) for k in range(64)]
    got_all: list = []
    want_all: list = []
    # When 30 ticks of traffic go out (several frames per sender per tick, ground station too)
    pos = rng.uniform(-6.0, 6.0, (n, 2))
    for tick in range(30):
        t = tick * 10_000
        if mix.endswith("ranged_walk"):  # a few cm per tick: the neighbour lists are reused
            pos = pos + rng.normal(0.0, 0.05, (n, 2))
        else:
            pos = rng.uniform(-6.0, 6.0, (n, 2))
        net.positions = pos
        ref.positions = pos
        got = dict(net.due_joined(t))
        want = ref.due(t)
        got_all.append(got)
        want_all.append(want)
        net.now_us = t
        for src in [*range(n), GCS]:
            for _ in range(int(rng.integers(0, 3))):
                f = frames[int(rng.integers(0, len(frames)))]
                net.transmit(src, f)
                ref.transmit(t, src, f)
    # Then every receiver got the same bytes in every tick
    assert got_all == want_all
    if mix.endswith("ranged_walk"):
        assert 1 <= net.rebuilds < 15
    if mix.startswith("lossy"):  # the loss stages ran in batches
        assert net.banks
    assert sum(len(v) for w in want_all for v in w.values()) > 10_000


def _spans_joined(net, t):
    """due_spans as due_joined's (address, bytes) list."""
    spans = net.due_spans(t)
    if spans is None:
        return []
    data, starts = spans
    assert starts.dtype == np.int64 and len(starts) == net.n + 2 and starts[0] == 0
    st = starts.tolist()
    return [(a, data[st[k] : st[k + 1]]) for k, a in enumerate(net.addrs) if st[k + 1] > st[k]]


@pytest.mark.parametrize("expand_max", [0, 100_000], ids=["compiled", "expanded"])
@pytest.mark.parametrize("mix", sorted(MIXES))
def test_one_call_per_robot_tick_and_one_buffer_deliver_what_per_frame_calls_do(mix, expand_max):
    # Given two identical networks of 12 robots moving at random on a link mix
    n = 12
    rng = np.random.default_rng(11)
    links_a, links_b, part, radios_a, radios_b = _mix(n, mix)
    per_frame = RadioNetwork(n, links_a, part, radios_a)
    per_tick = RadioNetwork(n, links_b, part, radios_b)
    per_tick.expand_max = per_frame.expand_max = expand_max
    frames = [bytes([0xFD, k % 40, *rng.integers(0, 256, 10 + k % 40).tolist()]) for k in range(64)]
    got_all: list = []
    want_all: list = []
    pos = rng.uniform(-6.0, 6.0, (n, 2))
    for tick in range(30):
        t = tick * 10_000
        pos = pos + rng.normal(0.0, 0.05 if mix.endswith("walk") else 2.0, (n, 2))
        per_frame.positions = per_tick.positions = pos
        want_all.append(per_frame.due_joined(t))
        got_all.append(_spans_joined(per_tick, t))
        per_frame.now_us = per_tick.now_us = t
        # When each robot sends 0 to 4 frames a tick: one transmit each on one network, all
        # of the robot-tick's frames (back to back in one buffer) in one call on the other
        for src in [*range(n), GCS]:
            k = int(rng.integers(0, 5))
            picked = [frames[int(rng.integers(0, len(frames)))] for _ in range(k)]
            for f in picked:
                per_frame.transmit(src, f)
            if src == GCS:
                for f in picked:
                    per_tick.transmit(src, f)
            elif picked:
                pad = bytes(int(rng.integers(0, 7)))  # the frames sit inside a longer buffer
                data = pad + b"".join(picked) + b"\xff" * 3
                ends = np.cumsum([len(pad), *map(len, picked)]).tolist()[1:]
                per_tick.transmit_frames(src, data, len(pad), ends)
    # Then every receiver got the same bytes in every tick, in the same order (read from the
    # one buffer with offsets the lockstep hands the batched receive)
    assert got_all == want_all
    assert sum(len(b) for w in want_all for _, b in w) > 20_000
    # and a sender whose links hand frames on unchanged put a tick's frames on the air as one
    if mix in ("perfect", "fixed_delay", "ranged_perfect"):
        assert per_tick._count < per_frame._count / 2
    if mix.startswith("lossy"):
        assert per_tick._count == per_frame._count


def _tick_buffer(rng, senders, frames):
    """One tick's frames of ``senders`` back to back in one buffer, as the batched tick writes
    them: (picked frames per sender, buffer, where the first starts, each frame's end, sender
    k's frames at ends[first[k]:first[k + 1]])."""
    picked = [[frames[int(rng.integers(0, len(frames)))] for _ in range(int(rng.integers(1, 5)))]
              for _ in senders]  # fmt: skip
    pad = bytes(int(rng.integers(0, 7)))
    flat = [f for p in picked for f in p]
    data = pad + b"".join(flat) + b"\xff" * 3
    ends = np.cumsum([len(pad), *map(len, flat)]).tolist()[1:]
    first = np.cumsum([0, *map(len, picked)]).tolist()
    return picked, data, len(pad), ends, first


@pytest.mark.parametrize("expand_max", [0, 100_000], ids=["compiled", "expanded"])
@pytest.mark.parametrize("mix", sorted(MIXES))
def test_a_block_of_senders_delivers_what_one_call_per_sender_does(mix, expand_max):
    # Given two identical networks of 12 robots moving at random on a link mix
    n = 12
    rng = np.random.default_rng(17)
    links_a, links_b, part, radios_a, radios_b = _mix(n, mix)
    per_sender = RadioNetwork(n, links_a, part, radios_a)
    per_block = RadioNetwork(n, links_b, part, radios_b)
    per_sender.expand_max = per_block.expand_max = expand_max
    frames = [bytes([0xFD, k % 40, *rng.integers(0, 256, 10 + k % 40).tolist()]) for k in range(64)]
    got_all: list = []
    want_all: list = []
    lists_a: list = []
    lists_b: list = []
    pos = rng.uniform(-6.0, 6.0, (n, 2))
    for tick in range(30):
        t = tick * 10_000
        pos = pos + rng.normal(0.0, 0.05 if mix.endswith("walk") else 2.0, (n, 2))
        per_sender.positions = per_block.positions = pos
        if tick % 3 == 2:  # now and then drained per datagram, as in real time
            lists_a.append(per_sender.due(t))
            lists_b.append(per_block.due(t))
        else:
            want_all.append(per_sender.due_joined(t))
            got_all.append(_spans_joined(per_block, t))
        per_sender.now_us = per_block.now_us = t
        # When a random half of the robots send 1 to 4 frames, written back to back in one
        # buffer in sysid order: one transmit_frames per sender on one network, one
        # transmit_block per run of senders (cut at random, the ground station sending at a
        # cut) on the other
        senders = sorted(rng.choice(n, int(rng.integers(0, n + 1)), replace=False).tolist())
        picked, data, start, ends, first = _tick_buffer(rng, senders, frames)
        cuts = sorted({0, len(senders), *rng.integers(0, len(senders) + 1, 2).tolist()})
        for a, b in zip(cuts, cuts[1:]):
            for k in range(a, b):
                f = first[k]
                per_sender.transmit_frames(senders[k], data, ends[f - 1] if f else start,
                                           ends[f : first[k + 1]])  # fmt: skip
            f = first[a]
            per_block.transmit_block(senders[a:b], data, ends[f - 1] if f else start, ends,
                                     first[a : b + 1])  # fmt: skip
            gcs_frame = frames[int(rng.integers(0, len(frames)))]
            per_sender.transmit(GCS, gcs_frame)
            per_block.transmit(GCS, gcs_frame)
    # Then every receiver got the same bytes in every tick, in the same order, and the same
    # datagrams when drained one by one
    assert got_all == want_all
    assert lists_a == lists_b
    assert sum(len(b) for w in want_all for _, b in w) > 20_000
    # and where senders' links all hand frames on unchanged, a run of them was one entry
    if mix in ("perfect", "fixed_delay", "ranged_perfect", "two_delays"):
        assert per_block._count < per_sender._count * 0.6
    if mix.startswith("lossy"):
        assert per_block._count == per_sender._count


def test_due_lists_join_to_due_joined():
    # Given two identical networks of perfect and delayed links carrying the same frames
    n = 6
    a, _ = _links(n, lambda s, d: (s + d) % 3, 1)
    b, _ = _links(n, lambda s, d: (s + d) % 3, 1)
    na, nb = RadioNetwork(n, a), RadioNetwork(n, b)
    for tick in range(10):
        t = tick * 10_000
        # When one is drained per datagram (real time) and the other joined (lockstep)
        lists = na.due(t)
        joined = dict(nb.due_joined(t))
        # Then the datagrams, joined per receiver, are the joined buffers
        assert {k: b"".join(v) for k, v in lists.items()} == joined
        for net in (na, nb):
            net.now_us = t
            for s in [*range(n), GCS]:
                net.transmit(s, bytes([s & 0xFF, tick]) * 5)


@pytest.mark.parametrize("cfg", [NetemConfig(range_m=5.0, duplicate=1e-9), NetemConfig(range_m=5.0, loss=1e-9)],
                         ids=["per_link", "loss_bank"])
def test_a_ranged_broadcast_costs_its_neighbours_not_the_swarm(monkeypatch, cfg):
    # Given 250 robots in a 100 m square on links with a 5 m range and another stage (one
    # per link; or the loss stage alone, which a LossBank runs for a batch of receivers)
    n = 250
    rng = np.random.default_rng(3)
    links = {}
    for s in [*range(n), GCS]:
        for d in [*range(n), GCS]:
            if s != d:
                links[(s, d)] = NetemLink(cfg, np.random.default_rng(len(links)))
    net = RadioNetwork(n, links)
    pos = rng.uniform(-50.0, 50.0, (n, 2))
    net.positions = pos
    calls = []
    orig = NetemLink.transmit

    def counting(self, t_us, frame, distance_m):
        calls.append(distance_m)
        return orig(self, t_us, frame, distance_m)

    monkeypatch.setattr(NetemLink, "transmit", counting)
    batched = []
    orig_cand = RadioNetwork._transmit_ranged

    def candidates(self, src, frame, t, t_air, g):
        orig_cand(self, src, frame, t, t_air, g)  # builds the lists on its first call
        off = self._cb_off  # the banked candidates: one slot per (sender, bank)
        batched.extend(float(np.hypot(*(pos[src] - pos[d])))
                       for _, k in g.cand_banked for d in self._cb_dst[off[k] : off[k + 1]].tolist())  # fmt: skip

    monkeypatch.setattr(RadioNetwork, "_transmit_ranged", candidates)
    # When every robot broadcasts once
    for src in range(n):
        net.transmit(src, b"\xfd" + bytes([src]))
    got = dict(net.due_joined(0))
    # Then each robot heard exactly the robots within 5 m ...
    for dst in range(n):
        d = np.hypot(*(pos - pos[dst]).T)
        near = sorted(int(s) for s in np.flatnonzero(d <= 5.0) if s != dst)
        heard = sorted(got.get(dst, b"")[1::2])
        assert heard == near
    # ... the ground station heard everyone, and the links asked were a few per sender
    assert sorted(got[GCS][1::2]) == list(range(n))
    robot_calls = [c for c in calls if c > 0.0] + batched  # the links whose range was measured
    assert len(robot_calls) < n * 12  # 9 cells of 5 m at 0.025 robots/m²: ~6 candidates each
    assert max(robot_calls) <= 2 * 5.0 * math.sqrt(2)  # never beyond the 3 x 3 cells


def test_a_robot_leaving_range_stops_hearing_on_the_tick_it_crosses():
    # Given a 6 m radio and a robot 5.4 m from the sender (surely in range: its link is not
    # checked per frame until the lists are rebuilt), walking away 1 cm per tick
    links = {(s, d): (NetemLink(NetemConfig(range_m=6.0), np.random.default_rng(0)) if GCS not in (s, d)
                      else PerfectLink()) for s in (0, 1, GCS) for d in (0, 1, GCS) if s != d}  # fmt: skip
    net = RadioNetwork(2, links)
    heard = []
    for tick in range(100):
        x = 5.4 + 0.01 * tick
        net.positions = np.array([[0.0, 0.0], [x, 0.0]])
        net.now_us = tick * 10_000
        # When the other robot broadcasts
        net.transmit(0, b"\xfd\x01")
        heard.append(dict(net.due_joined(net.now_us)).get(1) is not None)
    # Then it is heard exactly while the distance is at most 6 m (ticks 0..60), though the
    # neighbour lists are rebuilt only every 25 ticks or so
    want = [5.4 + 0.01 * k <= 6.0 for k in range(100)]
    assert heard == want and sum(want) == 61
    assert net.rebuilds <= 5


def _ranged_net(n, r_of, seed=0, cfg=None):
    """A network of n robots whose robot-to-robot links are perfect within r_of(s, d) m (or
    have the configuration ``cfg``, each its own stream)."""
    links = {}
    for s in [*range(n), GCS]:
        for d in [*range(n), GCS]:
            if GCS in (s, d):
                if s != d:
                    links[(s, d)] = PerfectLink()
            elif s != d:
                c = NetemConfig(range_m=r_of(s, d)) if cfg is None else cfg
                links[(s, d)] = NetemLink(c, np.random.default_rng(seed + len(links)))
    return RadioNetwork(n, links)


def _heard(net, pos, t, block=False):
    """Who heard whom when every robot broadcasts its index once at time t (``block``: all in
    one transmit_block)."""
    net.positions = pos
    net.now_us = t
    if block:
        data = b"".join(bytes([0xFD, s]) for s in range(net.n))
        ends = list(range(2, 2 * net.n + 1, 2))
        net.transmit_block(list(range(net.n)), data, 0, ends, list(range(net.n + 1)))
    for s in range(net.n if not block else 0):
        net.transmit(s, bytes([0xFD, s]))
    got = dict(net.due_joined(t))
    return {d: sorted(got.get(d, b"")[1::2]) for d in range(net.n)}


def _in_range(pos, r_of):
    """The brute force: every pair measured with the float64 distance the links see."""
    n = len(pos)
    xy = np.asarray(pos, dtype=float).tolist()
    return {d: [s for s in range(n) if s != d
                and math.hypot(xy[s][0] - xy[d][0], xy[s][1] - xy[d][1]) <= r_of(s, d)]
            for d in range(n)}  # fmt: skip


@pytest.mark.parametrize("layout", ["lattice_at_range", "lattice_at_cell", "walk_across_cells",
                                    "outlier", "non_finite", "coincident"])
@pytest.mark.parametrize("ranges", ["one", "per_pair", "loss_bank"])
@pytest.mark.parametrize("block", [False, True], ids=["per_robot", "block"])
def test_the_grid_yields_exactly_the_robots_in_range(layout, ranges, block):
    # Given robots on a lattice whose spacing is the range (pairs at exactly the range, on
    # the grid's cell borders), or the cell side, or walking across cells, or one far outlier
    # (the cells grow), or at NaN / infinite positions, or on top of one another
    rng = np.random.default_rng(11)
    cfg = NetemConfig(range_m=2.0, loss=1e-12) if ranges == "loss_bank" else None  # banked
    if ranges != "per_pair":
        r_of = lambda s, d: 2.0  # noqa: E731
    else:  # 1.5 to 2.25 m, different each way
        r_of = lambda s, d: 1.5 + ((s * 7 + d * 3) % 4) * 0.25  # noqa: E731
    r_max = 2.0
    if layout.startswith("lattice"):
        # 2.5 m: the grid's cell side (range + skin); every other lattice line on a cell border
        side = r_max if layout == "lattice_at_range" else (r_max * (1 + 1e-12) + 0.5) / 2
        pos = np.array([[i * side, j * side] for i in range(7) for j in range(6)], dtype=float)
    elif layout == "outlier":
        pos = rng.uniform(0.0, 10.0, (40, 2))
        pos[7] = (1e7, -3e6)
    else:
        pos = rng.uniform(0.0, 12.0, (40, 2))
    if layout == "non_finite":
        pos[3] = (np.nan, 1.0)
        pos[5] = (np.inf, np.inf)
        pos[9] = (-np.inf, 2.0)
    if layout == "coincident":
        pos[10:15] = pos[2]
    net = _ranged_net(len(pos), r_of, cfg=cfg)
    steps = 60 if layout == "walk_across_cells" else 1
    for k in range(steps):
        if k:  # a drift of 5 cm per tick and jitter: every robot crosses cells (3 m in all),
            pos = pos + (0.05, 0.03) + rng.normal(0.0, 0.01, pos.shape)  # lists kept and rebuilt
        # When every robot broadcasts once (one call each, or all in one transmit_block)
        heard = _heard(net, pos, k * 10_000, block)
        # Then each robot heard exactly the robots within range (brute force over all pairs)
        assert heard == _in_range(pos, r_of)
    assert sum(len(v) for v in heard.values()) > len(pos)
    if layout == "walk_across_cells":
        assert 5 <= net.rebuilds < steps / 2


@pytest.mark.parametrize("cfg", [None, NetemConfig(range_m=5.0, loss=1e-12)], ids=["range_only", "loss_bank"])
def test_a_robot_at_exactly_the_range_is_heard_and_one_ulp_beyond_is_not(cfg):
    # Given robots at exactly 5 m (a 3-4-5 triangle) and one float64 step beyond it, on
    # links perfect within 5 m, or with a loss stage too (run in a LossBank)
    far = np.nextafter(4.0, 5.0)
    pos = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, -5.0], [-3.0, -far]])
    net = _ranged_net(4, lambda s, d: 5.0, cfg=cfg)
    assert bool(net.banks) == (cfg is not None)
    # When every robot broadcasts (the distances within 1e-12 of the range are decided by
    # math.hypot, the links' own distance), one frame each, then all in one block
    heard = _heard(net, pos, 0)
    in_block = _heard(net, pos + 1.0, 10_000, block=True)  # moved: the block decides the range
    # Then robot 0 hears the two at 5 m and not the one beyond, either way
    assert heard[0] == [1, 2] and in_block[0] == [1, 2]
    assert heard == in_block == _in_range(pos, lambda s, d: 5.0)


def test_a_rebuild_measures_the_neighbours_not_every_pair():
    # Given 250 robots spread over a 160 m square with a 5 m range (under 1 robot per cell)
    n = 250
    pos = np.random.default_rng(4).uniform(-80.0, 80.0, (n, 2))
    net = _ranged_net(n, lambda s, d: 5.0)
    # When the lists are built
    heard = _heard(net, pos, 0)
    # Then the robots heard are those in range, and the rebuild measured a few pairs per
    # sender (its 3 x 3 cells of 5.5 m hold ~3 robots at this density), not n - 1
    assert heard == _in_range(pos, lambda s, d: 5.0)
    assert net.rebuilds == 1
    assert net.pairs_measured < n * 10


@pytest.mark.parametrize("moved", ["within_half_skin", "beyond", "nan", "inf"])
def test_the_neighbour_lists_are_rebuilt_when_a_robot_moves_half_the_skin_or_is_lost(moved):
    # Given 12 robots on 4-m radios (skin 0.5 m ... range/4 = 1 m: 0.5 m) whose lists are built
    rng = np.random.default_rng(2)
    pos = rng.uniform(0.0, 10.0, (12, 2))
    net = _ranged_net(12, lambda s, d: 4.0)
    _heard(net, pos, 0)
    assert net.rebuilds == 1
    # When robot 5 moves 0.2 m (under half the skin, 0.25 m), 0.3 m, or to NaN or infinity
    new = pos.copy()
    step = {"within_half_skin": 0.2, "beyond": 0.3, "nan": np.nan, "inf": np.inf}[moved]
    new[5] += step / np.sqrt(2)
    heard = _heard(net, new, 10_000)
    # Then the lists are kept only in the first case, and every robot hears exactly its
    # neighbours in range either way
    assert net.rebuilds == (1 if moved == "within_half_skin" else 2)
    assert heard == _in_range(new, lambda s, d: 4.0)
