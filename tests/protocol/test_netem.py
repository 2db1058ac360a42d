"""netem link models against their analytic expectations.

Every statistical tolerance is derived from the sample size (5 standard errors of
the estimator under the model), so a test fails when the model is wrong, not when
the seed is unlucky, and tightens automatically if n is raised.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from protocol.netem import NetemConfig, NetemLink, PartitionSchedule, PartitionWindow

Z = 5.0  # standard errors allowed for every statistical check
DT_US = 1000  # frame spacing used by the streams below


def binomial_tol(p: float, n: int) -> float:
    return Z * math.sqrt(p * (1.0 - p) / n)


def link(seed: int = 1, **kw: object) -> NetemLink:
    return NetemLink(NetemConfig(**kw), np.random.default_rng(seed))


def stream(
    lnk: NetemLink, n: int, nbytes: int = 40, distance_m: float = 0.0
) -> list[list[tuple[int, bytes]]]:
    """Send n frames, DT_US apart, and return the deliveries of each."""
    frame = bytes(nbytes)
    return [lnk.transmit(k * DT_US, frame, distance_m) for k in range(n)]


def delays(lnk: NetemLink, n: int) -> np.ndarray:
    out = stream(lnk, n)
    assert all(len(d) == 1 for d in out)
    return np.array([d[0][0] - k * DT_US for k, d in enumerate(out)], dtype=float)


# --------------------------------------------------------------------------- identity


def test_default_config_is_a_perfect_link() -> None:
    cfg = NetemConfig()
    assert cfg.is_perfect
    lnk = NetemLink(cfg, np.random.default_rng(0))
    frame = b"\xfd" + bytes(range(30))
    for t in (0, 7, 10**9):
        assert lnk.transmit(t, frame, 1e6) == [(t, frame)]
    assert not NetemConfig(delay_ms=1).is_perfect
    assert not NetemConfig(outages=[(1, 2)]).is_perfect


# --------------------------------------------------------------------------- loss


def test_random_loss_rate() -> None:
    # Given a random-loss link at p = 0.5 and enough frames that the tolerance (5 standard
    # errors) is under half of a 4 % error in the rate (0.02): a rate off by 4 % fails
    n, p = 80_000, 0.5
    assert binomial_tol(p, n) < 0.5 * 0.04 * p
    # When n frames are sent
    got = stream(link(loss=p), n)
    lost = sum(1 for d in got if not d)
    # Then each is delivered at most once and the lost fraction is p within the tolerance
    assert all(len(d) <= 1 for d in got)
    assert abs(lost / n - p) <= binomial_tol(p, n)


def gilbert_elliott_mean_tol(p: float, r: float, one_h: float, one_k: float, n: int) -> float:
    """5 standard errors of the loss fraction of a Gilbert-Elliott chain.

    Loss indicators are conditionally independent given the state, and the state
    correlation decays as lam**k with lam = 1 - p - r, so
    n Var(mean) = l(1 - l) + 2 (dq)^2 piG piB lam / (1 - lam), dq = (1-h) - (1-k).
    """
    pi_b = p / (p + r)
    pi_g = 1.0 - pi_b
    loss = pi_b * one_h + pi_g * one_k
    lam = 1.0 - p - r
    dq = one_h - one_k
    var = loss * (1 - loss) + 2 * dq * dq * pi_g * pi_b * lam / (1 - lam)
    return Z * math.sqrt(var / n)


def test_gilbert_elliott_stationary_loss() -> None:
    p, r, one_h, one_k = 0.05, 0.2, 0.7, 0.02
    n = 200_000
    got = stream(link(seed=3, ge=(p, r, one_h, one_k)), n)
    lost = sum(1 for d in got if not d) / n
    pi_b = p / (p + r)
    expected = pi_b * one_h + (1 - pi_b) * one_k
    assert abs(lost - expected) <= gilbert_elliott_mean_tol(p, r, one_h, one_k, n)
    # The burstiness is real: a random-loss link of the same rate would rarely
    # lose two in a row; here P(loss | previous lost) is far higher.
    lost_flags = np.array([not d for d in got])
    p_after_loss = lost_flags[1:][lost_flags[:-1]].mean()
    assert p_after_loss > expected + 10 * binomial_tol(expected, int(lost_flags.sum()))


def runs(flags: np.ndarray, value: bool) -> np.ndarray:
    """Lengths of the maximal runs of ``value`` in ``flags`` (edge runs dropped)."""
    edges = np.flatnonzero(np.diff(flags.astype(np.int8))) + 1
    bounds = np.concatenate(([0], edges, [len(flags)]))
    lengths = np.diff(bounds)
    kinds = flags[bounds[:-1]]
    inner = slice(1, -1)  # the first and last runs are truncated by the window
    return lengths[inner][kinds[inner] == value]


def test_simple_gilbert_burst_and_gap_lengths() -> None:
    # 1-h = 1, 1-k = 0: a frame is lost exactly while the chain is bad, so loss
    # bursts are geometric with mean 1/r and received runs geometric with mean 1/p.
    p, r, n = 0.02, 0.25, 200_000
    got = stream(link(seed=4, ge=(p, r, 1.0, 0.0)), n)
    lost = np.array([not d for d in got])
    assert abs(lost.mean() - p / (p + r)) <= gilbert_elliott_mean_tol(p, r, 1.0, 0.0, n)
    bursts = runs(lost, True)
    gaps = runs(lost, False)
    assert abs(bursts.mean() - 1 / r) <= Z * math.sqrt((1 - r) / r**2 / len(bursts))
    assert abs(gaps.mean() - 1 / p) <= Z * math.sqrt((1 - p) / p**2 / len(gaps))


def test_ge_takes_netem_defaults_for_omitted_values() -> None:
    assert NetemConfig(ge=[0.01]).ge == (0.01, 0.99, 1.0, 0.0)
    assert NetemConfig(ge=[0.01, 0.3]).ge == (0.01, 0.3, 1.0, 0.0)
    assert NetemConfig(ge=[]).ge is None


# --------------------------------------------------------------------------- delay


def test_constant_delay() -> None:
    d = delays(link(delay_ms=12.5), 100)
    assert np.all(d == 12_500)


def test_uniform_jitter_mean_spread_and_bounds() -> None:
    n, mu, a = 50_000, 50_000.0, 10_000.0  # microseconds
    d = delays(link(seed=5, delay_ms=50, jitter_ms=10), n)
    assert d.min() >= mu - a and d.max() <= mu + a
    var = a * a / 3 + 1 / 12  # uniform variance plus integer rounding (Sheppard)
    assert abs(d.mean() - mu) <= Z * math.sqrt(var / n)
    # Var(s^2) = (mu4 - sigma^4) / n with mu4 = a^4 / 5 for a uniform on [-a, a].
    assert abs(d.var() - var) <= Z * math.sqrt((a**4 / 5 - (a * a / 3) ** 2) / n)


def test_normal_jitter_mean_spread_and_shape() -> None:
    n, mu, s = 50_000, 100_000.0, 10_000.0
    d = delays(link(seed=6, delay_ms=100, jitter_ms=10, delay_distribution="normal"), n)
    var = s * s + 1 / 12
    assert abs(d.mean() - mu) <= Z * math.sqrt(var / n)
    assert abs(d.var() - var) <= Z * math.sqrt(2 * var * var / n)
    # Shape, not just moments: 68.27% within one sigma (a uniform of the same
    # sigma would give 57.7%).
    inside = float(np.mean(np.abs(d - mu) <= s))
    p1 = math.erf(1 / math.sqrt(2))
    assert abs(inside - p1) <= binomial_tol(p1, n)


def test_normal_jitter_is_clipped_at_zero_delay() -> None:
    d = delays(link(seed=7, delay_ms=1, jitter_ms=5, delay_distribution="normal"), 2000)
    assert d.min() == 0
    assert np.any(d > 1000)


def test_pareto_jitter_matches_netem_table_moments() -> None:
    # netem's pareto.dist: x = (Y - 1.5) * 4/3 with Y ~ Pareto(x_m = 1, a = 3),
    # capped at 32767/8192. With Y capped at c, E[min(Y, c)] = 1.5 - 1 / (2 c^2)
    # and E[min(Y, c)^2] = 3 - 2 / c.
    n, mu, j = 100_000, 20_000.0, 4_000.0
    x_max = 32767 / 8192
    c = 1.5 + 0.75 * x_max
    m1 = 1.5 - 1 / (2 * c * c)
    var_y = 3 - 2 / c - m1 * m1
    mean_x = (m1 - 1.5) * 4 / 3
    sd_x = math.sqrt(var_y) * 4 / 3
    d = delays(link(seed=8, delay_ms=20, jitter_ms=4, delay_distribution="pareto"), n)
    x = (d - mu) / j
    assert abs(x.mean() - mean_x) <= Z * sd_x / math.sqrt(n) + 0.5 / j
    assert x.min() >= -2 / 3 - 0.5 / j and x.max() <= x_max + 0.5 / j
    assert np.median(x) < x.mean()  # right-skewed
    m4 = float(np.mean((x - x.mean()) ** 4))
    assert abs(x.var() - sd_x**2) <= Z * math.sqrt((m4 - sd_x**4) / n) + 1 / j


def test_normal_delay_correlation_keeps_marginal() -> None:
    # AR(1) jitter: lag-1 correlation rho, marginal still N(0, sigma^2) (netem's
    # own correlation narrows it; ours must not). For an AR(1) Gaussian process,
    # Var(r1) ~ (1 - rho^2) / n and Var(s^2) ~ 2 sigma^4 (1 + rho^2) / (1 - rho^2) / n.
    n, rho, s = 50_000, 0.6, 10_000.0
    d = delays(
        link(
            seed=9, delay_ms=100, jitter_ms=10, delay_distribution="normal", delay_correlation=rho
        ),
        n,
    )
    r1 = float(np.corrcoef(d[:-1], d[1:])[0, 1])
    assert abs(r1 - rho) <= Z * math.sqrt((1 - rho * rho) / n)
    assert abs(d.var() - s * s) <= Z * math.sqrt(2 * s**4 * (1 + rho * rho) / (1 - rho * rho) / n)


def test_uniform_delay_correlation() -> None:
    # Gaussian copula: Pearson correlation of Phi(z0), Phi(z1) is (6/pi) asin(rho/2),
    # and lag-k correlations are bounded by rho**k, which bounds both standard
    # errors (Bartlett for r1, the sum of autocorrelations for the mean).
    n, rho, mu, a = 50_000, 0.6, 50_000.0, 10_000.0
    d = delays(link(seed=10, delay_ms=50, jitter_ms=10, delay_correlation=rho), n)
    assert d.min() >= mu - a and d.max() <= mu + a
    expected_r1 = 6 / math.pi * math.asin(rho / 2)
    r1 = float(np.corrcoef(d[:-1], d[1:])[0, 1])
    assert abs(r1 - expected_r1) <= Z * math.sqrt((1 + 2 * rho * rho / (1 - rho * rho)) / n)
    assert abs(d.mean() - mu) <= Z * math.sqrt(a * a / 3 * (1 + rho) / (1 - rho) / n)


# --------------------------------------------------------------------------- duplicate, reorder


def test_duplicate_fraction() -> None:
    n, p = 50_000, 0.1
    got = stream(link(seed=11, duplicate=p, delay_ms=5), n, nbytes=33)
    sizes = [len(d) for d in got]
    assert set(sizes) == {1, 2}
    assert abs(sizes.count(2) / n - p) <= binomial_tol(p, n)
    assert all(b == bytes(33) for d in got for _, b in d)


def test_reorder_fraction() -> None:
    # Frames every 1 ms, delay 4.5 ms: a frame sent at once (probability r) is
    # out of order iff one of the 4 frames before it was delayed, so the
    # out-of-order fraction is r (1 - r^4). The indicator is 4-dependent, so its
    # variance is at most (2*4 + 1) p (1 - p) / n.
    n, r = 50_000, 0.6
    got = stream(link(seed=12, delay_ms=4.5, reorder=r), n)
    t_deliver = np.array([d[0][0] for d in got])
    sent = np.arange(n) * DT_US
    immediate = t_deliver == sent
    assert np.all((t_deliver == sent) | (t_deliver == sent + 4500))
    assert abs(immediate.mean() - r) <= binomial_tol(r, n)
    earlier_max = np.maximum.accumulate(t_deliver)[:-1]
    out_of_order = t_deliver[1:] < earlier_max
    p = r * (1 - r**4)
    assert abs(out_of_order[4:].mean() - p) <= Z * math.sqrt(9 * p * (1 - p) / (n - 5))


def test_reorder_gap_follows_netem_counter() -> None:
    # netem: after gap - 1 delayed packets, each is sent at once with
    # probability `reorder`; reorder = 1 makes every gap-th packet immediate.
    got = stream(link(delay_ms=10, reorder=1.0, reorder_gap=5), 50)
    immediate = [k for k, d in enumerate(got) if d[0][0] == k * DT_US]
    assert immediate == list(range(4, 50, 5))


# --------------------------------------------------------------------------- corrupt


class _Sink:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))


def mavlink_frames(n: int, signed: bool = False) -> list[bytes]:
    """Real MAVLink 2 frames of several lengths from pymavlink's common dialect."""
    sink = _Sink()
    mav = mavlink2.MAVLink(sink, srcSystem=3, srcComponent=1)
    if signed:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.link_id = 1
        mav.signing.timestamp = 1
        mav.signing.sign_outgoing = True
    for k in range(n):
        kind = k % 3
        if kind == 0:
            mav.heartbeat_send(2, 3, 0, 0, 4)
        elif kind == 1:
            mav.local_position_ned_send(k, 1.5 * k, -2.0, 0.25, 0.1, 0.2, 0.0)
        else:
            mav.statustext_send(6, b"coverage step %d" % k)
    return sink.frames


def parse_one(frame: bytes) -> mavlink2.MAVLink_message:
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    msgs = rx.parse_buffer(frame)
    assert msgs is not None and len(msgs) == 1
    return msgs[0]


@pytest.mark.parametrize("signed", [False, True])
def test_corrupt_frames_fail_mavlink_crc(signed: bool) -> None:
    n, p = 1500, 0.3
    frames = mavlink_frames(n, signed)
    assert len({len(f) for f in frames}) >= 3  # MAVLink 2 truncates trailing zeros
    assert all(f[0] == 0xFD and (f[2] & 0x01) == signed for f in frames)
    lnk = link(seed=13, corrupt=p)
    corrupted = 0
    for k, frame in enumerate(frames):
        ((t, data),) = lnk.transmit(k * DT_US, frame, 0.0)
        assert t == k * DT_US and len(data) == len(frame)
        msg = parse_one(data)
        if data == frame:
            assert msg.get_type() == parse_one(frame).get_type() != "BAD_DATA"
            continue
        corrupted += 1
        diff = int.from_bytes(bytes(a ^ b for a, b in zip(data, frame)), "big")
        assert diff.bit_count() == 1  # exactly one bit flipped
        assert msg.get_type() == "BAD_DATA"
        assert "invalid MAVLink CRC" in msg.reason
    assert abs(corrupted / n - p) <= binomial_tol(p, n)


# --------------------------------------------------------------------------- rate


def test_single_frame_serialization_delay_is_exact() -> None:
    lnk = link(rate_bps=64_000)
    assert lnk.transmit(1_000_000, bytes(40), 0.0) == [(1_000_000 + 5000, bytes(40))]  # 320 bit
    # Delay first, then serialization, as netem: 10 ms + 5 ms.
    lnk = link(rate_bps=64_000, delay_ms=10)
    assert lnk.transmit(0, bytes(40), 0.0)[0][0] == 15_000
    # 57600 baud 8N1 carries 46080 bit/s: 33 bytes take 5729.17 us; the frame
    # is delivered when its last bit is in (rounded up to the microsecond).
    lnk = link(rate_bps=46_080)
    assert lnk.transmit(0, bytes(33), 0.0)[0][0] == math.ceil(33 * 8 / 46_080 * 1e6)


def test_queueing_delay_grows_linearly() -> None:
    lnk = link(rate_bps=64_000)
    got = [lnk.transmit(0, bytes(40), 0.0) for _ in range(20)]
    assert [d[0][0] for d in got] == [5000 * (i + 1) for i in range(20)]


def test_saturated_throughput_equals_rate() -> None:
    # Frames of varying length (12..280 bytes) offered faster than the link can
    # carry them: the serializer never idles, so delivered bits / elapsed time is
    # the rate, up to the 1 us rounding of the last delivery. Serializer time is
    # exact, so no error accumulates over the stream.
    rate = 57_600
    rng = np.random.default_rng(14)
    lengths = rng.integers(12, 281, size=5000)
    lnk = link(rate_bps=rate, limit_frames=10**6)
    last = 0
    bits = 0
    for k, nbytes in enumerate(lengths):
        ((t, data),) = lnk.transmit(k * 100, bytes(int(nbytes)), 0.0)
        assert t > last
        last = t
        bits += 8 * len(data)
    assert abs(bits / (last * 1e-6) - rate) <= rate * 1.0 / last


def test_tail_drop_when_queue_full() -> None:
    ser = 5000  # 40 bytes at 64 kbit/s
    lnk = link(rate_bps=64_000, limit_frames=5)
    burst = [lnk.transmit(0, bytes(40), 0.0) for _ in range(8)]
    assert [len(d) for d in burst] == [1] * 5 + [0] * 3
    # At 2.5 frame-times two frames are done, three held: room for two more.
    t = 2 * ser + ser // 2
    more = [lnk.transmit(t, bytes(40), 0.0) for _ in range(3)]
    assert [len(d) for d in more] == [1, 1, 0]
    assert [d[0][0] for d in more[:2]] == [6 * ser, 7 * ser]
    # Once drained, the link accepts frames again and serializes from idle.
    t = 100 * ser
    assert lnk.transmit(t, bytes(40), 0.0) == [(t + ser, bytes(40))]


def test_rate_limited_link_rejects_time_going_backwards() -> None:
    lnk = link(rate_bps=9600)
    lnk.transmit(1000, bytes(20), 0.0)
    with pytest.raises(ValueError, match="backwards"):
        lnk.transmit(999, bytes(20), 0.0)


# --------------------------------------------------------------------------- range, outages


def test_range_cut_off() -> None:
    lnk = link(range_m=100.0)
    assert len(lnk.transmit(0, b"x" * 20, 99.9)) == 1
    assert len(lnk.transmit(0, b"x" * 20, 100.0)) == 1
    assert lnk.transmit(0, b"x" * 20, 100.001) == []
    assert lnk.transmit(0, b"x" * 20, 1e9) == []


@pytest.mark.parametrize("distance_m", [0.0, 30.0, 75.0, 99.0])
def test_range_loss_grows_with_distance(distance_m: float) -> None:
    n, k, r = 20_000, 2.0, 100.0
    got = stream(link(seed=15, range_m=r, range_loss_exponent=k), n, distance_m=distance_m)
    p = (distance_m / r) ** k
    assert abs(sum(1 for d in got if not d) / n - p) <= binomial_tol(p, n)


def test_outages_drop_sends_and_deliveries_inside_window() -> None:
    lnk = link(delay_ms=300, outages=[(1.0, 2.0)])
    frame = bytes(20)

    def delivered(t_s: float) -> bool:
        return bool(lnk.transmit(int(t_s * 1e6), frame, 0.0))

    assert delivered(0.6)  # arrives at 0.9 s
    assert not delivered(0.8)  # would arrive at 1.1 s, inside the outage
    assert not delivered(1.0)
    assert not delivered(1.999)
    assert delivered(2.0)  # the window is [start, end)
    assert delivered(5.0)


# --------------------------------------------------------------------------- partitions


def test_partition_blocks_between_groups_only_in_window() -> None:
    sched = PartitionSchedule.from_list(
        [{"start_s": 1.0, "end_s": 2.0, "groups": [[1, 2, 3], [4, 5]]}], "scenario partitions"
    )
    inside = 1_500_000
    assert sched.blocked(inside, 1, 4) and sched.blocked(inside, 5, 2)
    assert not sched.blocked(inside, 1, 3)  # same group
    assert not sched.blocked(inside, 4, 5)
    assert not sched.blocked(inside, 1, 255) and not sched.blocked(inside, 255, 4)  # unlisted
    assert not sched.blocked(999_999, 1, 4)
    assert sched.blocked(1_000_000, 1, 4)
    assert not sched.blocked(2_000_000, 1, 4)  # [start, end)
    assert not PartitionSchedule().blocked(inside, 1, 4)


def test_partition_named_groups_and_overlapping_windows() -> None:
    sched = PartitionSchedule.from_list(
        [
            {"name": "split", "start_s": 0, "end_s": 10, "groups": {"north": [1, 2], "south": [3]}},
            {"start_s": 5, "end_s": 6, "groups": [[1], [2]]},
        ],
        "scenario",
    )
    assert sched.windows[0].group_names == ("north", "south")
    assert not sched.blocked(1_000_000, 1, 2)
    assert sched.blocked(5_500_000, 1, 2)  # the second window splits north
    assert sched.blocked(5_500_000, 3, 1)


@pytest.mark.parametrize(
    ("items", "match"),
    [
        (
            [{"start_s": 1, "end_s": 2, "groups": [[1, 2], [2, 3]]}],
            r"sysid 2 is in groups\[0\] and groups\[1\]",
        ),
        ([{"start_s": 1, "end_s": 2, "groups": [[1, 2]]}], "at least 2 groups"),
        ([{"start_s": 2, "end_s": 1, "groups": [[1], [2]]}], "start_s < end_s"),
        (
            [{"start_s": 1, "end_s": 2, "groups": [[1], [0]]}],
            r"sysid must be an integer in \[1, 255\], got 0",
        ),
        ([{"start_s": 1, "end_s": 2, "groups": [[1], []]}], "non-empty"),
        ([{"start_s": 1, "end_s": 2, "groups": [[1], [2]], "group": 1}], "unknown key 'group'"),
        ([{"start_s": 1, "groups": [[1], [2]]}], "missing key 'end_s'"),
    ],
)
def test_partition_validation(items: list[dict[str, object]], match: str) -> None:
    with pytest.raises(ValueError, match=match) as err:
        PartitionSchedule.from_list(items, "scenario partitions")
    assert str(err.value).startswith("scenario partitions[0]")


def test_partition_window_direct_construction_validates() -> None:
    with pytest.raises(ValueError, match="at least 2 groups"):
        PartitionWindow(0.0, 1.0, ((1, 2),))


# --------------------------------------------------------------------------- determinism


EVERYTHING = {
    "delay_ms": 20,
    "jitter_ms": 8,
    "delay_distribution": "normal",
    "delay_correlation": 0.3,
    "ge": (0.05, 0.3, 0.8, 0.01),
    "duplicate": 0.05,
    "reorder": 0.1,
    "reorder_gap": 2,
    "corrupt": 0.05,
    "rate_bps": 256_000,
    "limit_frames": 8,
    "range_m": 200.0,
    "range_loss_exponent": 3.0,
    "outages": [(0.5, 0.6)],
}


def run_everything(seed: int) -> list[list[tuple[int, bytes]]]:
    lnk = NetemLink(NetemConfig(**EVERYTHING), np.random.default_rng(seed))
    frames = mavlink_frames(30)
    return [lnk.transmit(k * 500, frames[k % 30], (k * 7) % 180) for k in range(3000)]


def test_same_seed_same_deliveries_and_no_global_rng() -> None:
    np.random.seed(0)
    first = run_everything(42)
    np.random.seed(1)  # the global RNG must not matter
    assert run_everything(42) == first
    assert run_everything(43) != first
    # Every stage really ran, so the comparison covers all of their draws.
    frames = mavlink_frames(30)
    assert any(not d for d in first)  # lost
    assert any(len(d) == 2 for d in first)  # duplicated
    assert any(data != frames[k % 30] for k, d in enumerate(first) for _, data in d)  # corrupted
    assert any(t == k * 500 for k, d in enumerate(first) for t, _ in d)  # reordered
    assert len({t - k * 500 for k, d in enumerate(first) for t, _ in d}) > 100  # jittered


# --------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"loss": 1.5}, "loss must be in [0, 1], got 1.5"),
        ({"duplicate": -0.1}, "duplicate must be in [0, 1], got -0.1"),
        ({"jitter_ms": -1}, "jitter_ms must be finite and >= 0, got -1"),
        ({"delay_ms": float("inf")}, "delay_ms must be finite and >= 0, got inf"),
        ({"loss": True}, "loss must be a number, got True"),
        (
            {"delay_distribution": "gauss"},
            "delay_distribution must be one of 'uniform', 'normal', 'pareto', got 'gauss'",
        ),
        ({"ge": [0.1, 2.0]}, "ge r must be in [0, 1], got 2.0"),
        ({"ge": [0.1, 0.2, 0.3, 0.4, 0.5]}, "ge takes at most 4 values"),
        (
            {"rate_bps": 9600.5},
            "rate_bps must be a positive whole number of bits per second, got 9600.5",
        ),
        ({"limit_frames": 0}, "limit_frames must be an integer >= 1, got 0"),
        ({"reorder_gap": 0}, "reorder_gap must be an integer >= 1, got 0"),
        ({"range_m": -5}, "range_m must be > 0 (or inf for no limit), got -5"),
        ({"outages": [(2.0, 1.0)]}, "outages[0] needs start_s < end_s"),
        ({"loss": 0.1, "ge": [0.1]}, "loss and ge are exclusive"),
        ({"reorder": 0.2}, "reorder needs delay_ms > 0"),
        ({"range_loss_exponent": 2.0}, "range_loss_exponent needs range_m"),
    ],
)
def test_config_validation_names_field_and_range(kw: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError) as err:
        NetemConfig(**kw)  # type: ignore[arg-type]
    assert message in str(err.value)


def test_from_mapping_unknown_key_names_key_and_table() -> None:
    with pytest.raises(ValueError) as err:
        NetemConfig.from_mapping({"delay_ms": 5, "los": 0.1}, "scenario [links.default]")
    text = str(err.value)
    assert text.startswith("scenario [links.default]: unknown key 'los'")
    assert "did you mean 'loss'" in text


def test_from_mapping_value_errors_name_the_table() -> None:
    with pytest.raises(
        ValueError, match=r"^scenario \[links\.1-2\]: loss must be in \[0, 1\], got 1\.5$"
    ):
        NetemConfig.from_mapping({"loss": 1.5}, "scenario [links.1-2]")


def test_from_mapping_toml_table() -> None:
    import tomllib

    table = tomllib.loads(
        """
        delay_ms = 80
        jitter_ms = 20
        delay_distribution = "normal"
        ge = [0.01, 0.3, 1.0, 0.0]
        rate_bps = 64000
        limit_frames = 50
        range_m = 400.0
        outages = [[10.0, 12.5], {start_s = 30, end_s = 31}]
        """
    )
    cfg = NetemConfig.from_mapping(table, "scenario")
    assert cfg.ge == (0.01, 0.3, 1.0, 0.0)
    assert cfg.rate_bps == 64000 and isinstance(cfg.rate_bps, int)
    assert cfg.outages == ((10.0, 12.5), (30.0, 31.0))
    assert NetemConfig.from_mapping(cfg.to_mapping(), "round trip") == cfg
    assert cfg.netem_args() == (
        "delay 80ms 20ms distribution normal loss gemodel 1% 30% 100% 0% rate 64000bit limit 50"
    )


def test_layers_defaults_then_per_link_then_cli() -> None:
    defaults = {"delay_ms": 50, "loss": 0.1, "range_m": 300}
    per_link = {"ge": [0.02, 0.25], "jitter_ms": 5}
    cli = {"delay_ms": 200, "range_m": math.inf}
    cfg = NetemConfig.from_layers(
        (defaults, "scenario [links.default]"),
        (per_link, "scenario [links.1-gcs]"),
        (cli, "command line"),
    )
    # A layer that sets the loss model replaces it (ge over a default loss).
    assert cfg.loss == 0.0 and cfg.ge == (0.02, 0.25, 1.0, 0.0)
    assert cfg.delay_ms == 200 and cfg.jitter_ms == 5 and cfg.range_m is None
    # ... and --loss over a scenario ge.
    assert cfg.with_overrides({"loss": 0.3}, "command line").ge is None
    with pytest.raises(ValueError, match=r"^command line: unknown key 'latency'"):
        cfg.with_overrides({"latency": 5}, "command line")
    with pytest.raises(ValueError, match=r"^command line: reorder needs delay_ms > 0"):
        NetemConfig.from_layers(
            ({"delay_ms": 5, "reorder": 0.1}, "scenario"), ({"delay_ms": 0}, "command line")
        )


def test_uniform_only_link_consumes_its_generator_in_order_whatever_the_block_sizes() -> None:
    # Given a loss-only link (one uniform per frame) on seed 7 and a fresh generator on seed 7
    lnk = link(seed=7, loss=0.3)
    ref = np.random.default_rng(7).random(10_000)
    # When 10,000 frames are sent (the link's draw blocks grow 64, 128, ... 4096 meanwhile)
    lost = np.array([not d for d in stream(lnk, 10_000)])
    # Then frame k is lost exactly when the generator's k-th uniform is below the loss
    np.testing.assert_array_equal(lost, ref < 0.3)


def test_link_drawing_normals_keeps_its_4096_blocks() -> None:
    # Given a link with loss and normal jitter: uniforms and normals share one generator, so
    # the order of its block draws is part of the stream (a 4096-uniform block first, at the
    # first loss draw, then a 4096-normal block at the first jitter draw)
    lnk = link(seed=3, loss=0.2, delay_ms=10.0, jitter_ms=2.0, delay_distribution="normal")
    rng = np.random.default_rng(3)
    u, z = rng.random(4096), rng.standard_normal(4096)
    # When 3000 frames are sent
    out = stream(lnk, 3000)
    # Then each frame's fate and delay come from those two blocks, in order
    iz = 0
    for k, d in enumerate(out):
        if u[k] < 0.2:
            assert d == []
            continue
        want = 10_000.0 + 2_000.0 * z[iz]
        iz += 1
        assert d == [(k * DT_US + (round(want) if want > 0.0 else 0), bytes(40))]
