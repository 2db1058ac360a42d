"""Link models in Linux netem's vocabulary, plus range, outages and partitions.

Why netem: labs characterise radios and test networks with ``tc qdisc ... netem``,
so a user who measured "delay 80ms 20ms distribution normal loss gemodel 1% 30%"
on a bench can type the same numbers into a scenario and get the same channel.
Field names carry their units; probabilities are fractions in [0, 1] (netem's
command line takes percent: divide by 100).

A :class:`NetemLink` is one *directed* link (see ``protocol/link.py`` for the
interface). For every frame handed to :meth:`NetemLink.transmit` the stages run
in this order, each one skipped entirely when its feature is off:

1. **Channel present?** A frame sent during an outage window, or over a distance
   beyond ``range_m``, is not delivered. With ``range_loss_exponent`` set, a
   frame at distance d is also lost with probability ``(d / range_m) ** k``.
2. **Loss model**: independent loss with probability ``loss``, or netem's
   Gilbert-Elliott ``ge = (p, r, 1-h, 1-k)`` (the two are exclusive, as in netem).
   The loss decision uses the chain's state *before* its transition for this
   frame, as netem's ``loss_gilb_ell`` does; the chain starts in the good state.
3. **Duplicate**: with probability ``duplicate`` a second copy is carried. Each
   copy then goes through the remaining stages on its own, as netem re-enqueues
   its clone.
4. **Corrupt**: with probability ``corrupt`` one random bit of the copy is flipped.
5. **Reorder / delay**: with ``reorder`` set (it needs ``delay_ms`` > 0, as in
   netem), the gap counter decides as netem does: after ``reorder_gap - 1``
   delayed frames, each frame is sent at once with probability ``reorder``,
   which resets the counter. A frame sent at once skips the delay *and* the rate
   queue (netem puts it at the head of its queue). Every other frame gets
   ``delay_ms`` plus jitter from ``delay_distribution``, optionally correlated
   with the previous frame's jitter.
6. **Rate queue**: with ``rate_bps`` set, the frame joins a FIFO serializer when
   its delay has elapsed; it leaves ``len(frame) * 8 / rate_bps`` seconds after
   the serializer is free. As in netem, the serializer is reserved in send order
   and its busy-until time carries over between frames. If ``limit_frames``
   frames are already waiting or being serialized, the frame is tail-dropped.
7. **Outage at delivery**: a copy whose delivery time falls inside an outage
   window is not delivered either ("nothing is delivered" during an outage).

Jitter lets frames overtake each other, exactly as netem's default tfifo does;
the caller's event queue orders the deliveries by time.

Everything is integer microseconds and seeded: a link draws only from the
``numpy.random.Generator`` it was built with, never from a clock or a global RNG.
"""

from __future__ import annotations

import bisect
import difflib
import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Any

import numpy as np
from numba import njit

__all__ = [
    "DELAY_DISTRIBUTIONS",
    "LossBank",
    "NetemConfig",
    "NetemLink",
    "PartitionSchedule",
    "PartitionWindow",
]

#: Jitter distributions offered, by netem's table names.
DELAY_DISTRIBUTIONS: tuple[str, ...] = ("uniform", "normal", "pareto")

# netem's pareto table (iproute2 netem/pareto.c): shape a = 3, x_m = 1, shifted by
# the mean 1.5 and scaled by 4/3, then clipped at 32767 / NETEM_DIST_SCALE (8192)
# because the table holds int16 values. We reproduce the formula (continuously) so
# a "distribution pareto" delay has the same shape here as on a bench.
_PARETO_SHAPE = 3.0
_PARETO_SCALE = 4.0 / 3.0
_PARETO_MAX = 32767.0 / 8192.0

# Draws are taken from the generator in blocks: one numpy call per block instead
# of one per frame keeps transmit() cheap. The sequence is still a pure function
# of the seed and of the order of calls. A link that draws only uniforms starts with
# a small block and doubles it up to _BLOCK: Generator.random(a) then random(b) are
# random(a + b) split (one 64-bit output per double), so its stream is the same for
# any block sizes, and a short run of a big swarm (62,750 directed links at 250
# robots) does not draw 4096 numbers per link it uses a few times. A link that also
# draws normals keeps _BLOCK for both: there the order of block draws interleaves the
# two kinds on one generator, so the block sizes are part of its stream.
_BLOCK = 4096
_FIRST_BLOCK = 64

_SQRT1_2 = math.sqrt(0.5)


# --------------------------------------------------------------------------- helpers


def _number(name: str, value: Any) -> float:
    # bool is an int subclass; "loss = true" in a TOML file is a mistake, not 1.0.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if math.isnan(v):
        raise ValueError(f"{name} must be a number, got nan")
    return v


def _probability(name: str, value: Any) -> float:
    v = _number(name, value)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return v


def _nonnegative_finite(name: str, value: Any) -> float:
    v = _number(name, value)
    if not (0.0 <= v < math.inf):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return v


def _integer(name: str, value: Any, lo: int) -> int:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if not isinstance(value, int) or value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
    return value


def _check_delay_distribution(name: str, value: Any) -> str:
    if value not in DELAY_DISTRIBUTIONS:
        allowed = ", ".join(repr(d) for d in DELAY_DISTRIBUTIONS)
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    return str(value)


def _check_ge(name: str, value: Any) -> tuple[float, float, float, float] | None:
    """Gilbert-Elliott parameters with netem's defaults for the omitted ones.

    netem accepts ``gemodel p [r [1-h [1-k]]]`` with r = 1 - p, 1-h = 1 and
    1-k = 0 when omitted; we accept the same 1..4 values. An empty list or None
    turns the model off (useful to cancel a scenario default).
    """
    if value is None:
        return None
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ValueError(f"{name} must be a list [p, r, 1-h, 1-k] of probabilities, got {value!r}")
    if len(value) == 0:
        return None
    if len(value) > 4:
        raise ValueError(f"{name} takes at most 4 values (p, r, 1-h, 1-k), got {len(value)}")
    labels = ("p", "r", "1-h", "1-k")
    vals = [_probability(f"{name} {labels[i]}", v) for i, v in enumerate(value)]
    p = vals[0]
    r = vals[1] if len(vals) > 1 else 1.0 - p
    one_h = vals[2] if len(vals) > 2 else 1.0
    one_k = vals[3] if len(vals) > 3 else 0.0
    return (p, r, one_h, one_k)


def _check_rate(name: str, value: Any) -> int | None:
    # Whole bits per second so the serializer can keep exact integer time (see
    # NetemLink); 0 or None means "no rate limit", as netem's "rate 0".
    if value is None:
        return None
    v = _number(name, value)
    if v == 0.0:
        return None
    if not (v > 0.0 and v < math.inf and v.is_integer()):
        raise ValueError(
            f"{name} must be a positive whole number of bits per second, got {value!r}"
        )
    return int(v)


def _check_range(name: str, value: Any) -> float | None:
    # TOML has no null: "range_m = inf" cancels a range limit set by a default.
    if value is None:
        return None
    v = _number(name, value)
    if v == math.inf:
        return None
    if not v > 0.0:
        raise ValueError(f"{name} must be > 0 (or inf for no limit), got {value!r}")
    return v


def _check_range_exponent(name: str, value: Any) -> float | None:
    if value is None:
        return None
    v = _number(name, value)
    if v == 0.0:
        return None
    if not (0.0 < v < math.inf):
        raise ValueError(f"{name} must be finite and > 0 (or 0 for off), got {value!r}")
    return v


def _window(name: str, value: Any) -> tuple[float, float]:
    """One (start_s, end_s) window from a pair or a {start_s, end_s} table."""
    if isinstance(value, Mapping):
        extra = set(value) - {"start_s", "end_s"}
        if extra or "start_s" not in value or "end_s" not in value:
            raise ValueError(
                f"{name} must have exactly the keys start_s and end_s, got {sorted(value)}"
            )
        start, end = value["start_s"], value["end_s"]
    elif isinstance(value, Sequence) and not isinstance(value, (str, bytes)) and len(value) == 2:
        start, end = value
    else:
        raise ValueError(f"{name} must be [start_s, end_s] or {{start_s, end_s}}, got {value!r}")
    s = _nonnegative_finite(f"{name} start_s", start)
    e = _number(f"{name} end_s", end)
    if not (s < e < math.inf):
        raise ValueError(f"{name} needs start_s < end_s (finite), got [{start!r}, {end!r}]")
    return (s, e)


def _check_outages(name: str, value: Any) -> tuple[tuple[float, float], ...]:
    if value is None:
        return ()
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ValueError(f"{name} must be a list of [start_s, end_s] windows, got {value!r}")
    return tuple(sorted(_window(f"{name}[{i}]", w) for i, w in enumerate(value)))


def _s_to_us(seconds: float) -> int:
    return round(seconds * 1_000_000)


_FIELD_CHECKS: Mapping[str, Callable[[str, Any], Any]] = MappingProxyType(
    {
        "delay_ms": _nonnegative_finite,
        "jitter_ms": _nonnegative_finite,
        "delay_distribution": _check_delay_distribution,
        "delay_correlation": _probability,
        "loss": _probability,
        "ge": _check_ge,
        "duplicate": _probability,
        "reorder": _probability,
        "reorder_gap": lambda n, v: _integer(n, v, 1),
        "corrupt": _probability,
        "rate_bps": _check_rate,
        "limit_frames": lambda n, v: _integer(n, v, 1),
        "range_m": _check_range,
        "range_loss_exponent": _check_range_exponent,
        "outages": _check_outages,
    }
)


# --------------------------------------------------------------------------- config


@dataclass(frozen=True)
class NetemConfig:
    """The impairments of one directed link, named and scaled as in netem.

    All probabilities are fractions in [0, 1]. The defaults describe a perfect
    link; any field left at its default costs nothing in :meth:`NetemLink.transmit`.

    Attributes:
        delay_ms: fixed one-way delay (netem ``delay``).
        jitter_ms: jitter scale. ``uniform``: delay is uniform in
            [delay_ms - jitter_ms, delay_ms + jitter_ms]; ``normal``: standard
            deviation; ``pareto``: netem's pareto table scaled by jitter_ms.
            Delays below zero are clipped to zero.
        delay_distribution: ``"uniform"`` (netem without a table), ``"normal"``
            or ``"pareto"``.
        delay_correlation: lag-1 correlation of successive jitters. Unlike netem
            (whose correlation narrows the distribution), the jitter keeps its
            marginal distribution: an AR(1) Gaussian process drives it, mapped
            through the normal CDF for uniform and pareto.
        loss: independent loss probability (netem ``loss random``).
        ge: Gilbert-Elliott ``(p, r, 1-h, 1-k)`` (netem ``loss gemodel``):
            p = P(good -> bad), r = P(bad -> good), 1-h = loss probability in the
            bad state, 1-k = loss probability in the good state.
        duplicate: probability that a second copy is delivered.
        reorder: netem ``reorder``: fraction of frames sent at once, without the
            delay (needs delay_ms > 0).
        reorder_gap: netem ``gap``: frames between reorder opportunities.
        corrupt: probability that one bit of the frame is flipped. The bit is
            chosen in the MAVLink payload or checksum, so the frame fails its CRC
            at the receiver; a flip in the header could instead desynchronise
            framing (eating the next frame) or, in the message id, yield an
            "unknown message" that no CRC check catches.
        rate_bps: serializer bit rate (netem ``rate``). For a UART with 8N1
            framing, rate_bps = baud * 8 / 10 (57600 baud carries 46080 bit/s).
        limit_frames: frames the serializer holds (waiting or in progress);
            the next one is tail-dropped (netem ``limit``, default 1000). Only
            used with rate_bps.
        range_m: no delivery when the sender-receiver distance exceeds it.
        range_loss_exponent: k in the extra loss probability (d / range_m) ** k,
            so loss grows smoothly from 0 at the sender to 1 at the range edge.
        outages: (start_s, end_s) windows of simulated time during which the link
            carries nothing.
    """

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    delay_distribution: str = "uniform"
    delay_correlation: float = 0.0
    loss: float = 0.0
    ge: tuple[float, float, float, float] | None = None
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_gap: int = 1
    corrupt: float = 0.0
    rate_bps: int | None = None
    limit_frames: int = 1000
    range_m: float | None = None
    range_loss_exponent: float | None = None
    outages: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        for f in fields(self):
            value = _FIELD_CHECKS[f.name](f.name, getattr(self, f.name))
            object.__setattr__(self, f.name, value)
        if self.loss > 0.0 and self.ge is not None:
            raise ValueError(
                "loss and ge are exclusive (netem has one loss model); set one of them"
            )
        if self.reorder > 0.0 and self.delay_ms == 0.0:
            raise ValueError(
                "reorder needs delay_ms > 0 (netem reorders by sending some frames without the delay)"
            )
        if self.range_loss_exponent is not None and self.range_m is None:
            raise ValueError(
                "range_loss_exponent needs range_m (loss grows as (distance / range_m) ** k)"
            )

    # ------------------------------------------------------------------ building

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The keys accepted in a TOML table, in declaration order."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def _check_keys(cls, d: Mapping[str, Any], where: str) -> None:
        known = cls.field_names()
        for key in d:
            if key not in known:
                close = difflib.get_close_matches(str(key), known, n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                raise ValueError(
                    f"{where}: unknown key '{key}'{hint} (known keys: {', '.join(known)})"
                )

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any], where: str) -> NetemConfig:
        """Build a config from a TOML table; ``where`` names the table in errors.

        Keys are the field names; unknown keys are an error (a typo silently
        ignored would run a whole sweep on the wrong channel).
        """
        return cls().with_overrides(d, where)

    def with_overrides(self, overrides: Mapping[str, Any], where: str) -> NetemConfig:
        """Return this config with ``overrides`` applied (a TOML table or CLI flags).

        A layer that sets ``loss`` or ``ge`` replaces the whole loss model, so a
        per-link ``ge`` over a default ``loss`` (or ``--loss`` over a scenario's
        ``ge``) does what it says instead of failing as "both set".
        """
        if not isinstance(overrides, Mapping):
            raise ValueError(f"{where}: expected a table of link settings, got {overrides!r}")
        self._check_keys(overrides, where)
        merged = {f.name: getattr(self, f.name) for f in fields(self)}
        if "loss" in overrides:
            merged["ge"] = None
        if "ge" in overrides:
            merged["loss"] = 0.0
        merged.update(overrides)
        try:
            return type(self)(**merged)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None

    @classmethod
    def from_layers(cls, *layers: tuple[Mapping[str, Any], str]) -> NetemConfig:
        """Merge ``(mapping, where)`` layers over the defaults, later layers winning.

        Typical use: scenario defaults, then the per-link table, then CLI flags.
        """
        cfg = cls()
        for mapping, where in layers:
            cfg = cfg.with_overrides(mapping, where)
        return cfg

    def to_mapping(self) -> dict[str, Any]:
        """The fields that differ from the defaults, as TOML-ready values.

        ``NetemConfig.from_mapping(c.to_mapping(), ...) == c`` for every config.
        """
        default = NetemConfig()
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value != getattr(default, f.name):
                if f.name == "outages":
                    value = [list(w) for w in value]
                elif f.name == "ge":
                    value = list(value)
                out[f.name] = value
        return out

    @property
    def is_perfect(self) -> bool:
        """True when the link delivers every frame once, unchanged, at once."""
        return (
            self.delay_ms == 0.0
            and self.jitter_ms == 0.0
            and self.loss == 0.0
            and self.ge is None
            and self.duplicate == 0.0
            and self.reorder == 0.0
            and self.corrupt == 0.0
            and self.rate_bps is None
            and self.range_m is None
            and not self.outages
        )

    def netem_args(self) -> str:
        """The equivalent ``tc qdisc ... netem`` arguments, for the way back to the lab.

        Range and outages have no netem counterpart and are left out.
        """

        def pct(x: float) -> str:
            return f"{x * 100:g}%"

        parts: list[str] = []
        if self.delay_ms or self.jitter_ms:
            parts.append(f"delay {self.delay_ms:g}ms")
            if self.jitter_ms:
                parts.append(f"{self.jitter_ms:g}ms")
                if self.delay_correlation:
                    parts.append(pct(self.delay_correlation))
                if self.delay_distribution != "uniform":
                    parts.append(f"distribution {self.delay_distribution}")
        if self.loss:
            parts.append(f"loss random {pct(self.loss)}")
        if self.ge is not None:
            parts.append("loss gemodel " + " ".join(pct(x) for x in self.ge))
        if self.duplicate:
            parts.append(f"duplicate {pct(self.duplicate)}")
        if self.reorder:
            parts.append(f"reorder {pct(self.reorder)}")
            if self.reorder_gap > 1:
                parts.append(f"gap {self.reorder_gap}")
        if self.corrupt:
            parts.append(f"corrupt {pct(self.corrupt)}")
        if self.rate_bps is not None:
            parts.append(f"rate {self.rate_bps}bit")
            parts.append(f"limit {self.limit_frames}")
        return " ".join(parts)


# --------------------------------------------------------------------------- link


class NetemLink:
    """A directed link applying a :class:`NetemConfig` (stage order: module docstring).

    ``transmit`` must be called in nondecreasing send time when ``rate_bps`` is
    set (the serializer's state only moves forward); all other stages accept any
    order. State (Gilbert-Elliott chain, reorder counter, jitter correlation,
    serializer) belongs to the instance, so each directed link needs its own.
    """

    __slots__ = (
        "_bank",
        "_busy",
        "_corrupt",
        "_counter",
        "_delay_us",
        "_dist",
        "_dup",
        "_fixed",
        "_gap",
        "_ge",
        "_ge_bad",
        "_jitter_us",
        "_last_t",
        "_limit",
        "_loss",
        "_n",
        "_ni",
        "_outages",
        "_perfect",
        "_plain",
        "_queue",
        "_range",
        "_range_exp",
        "_rate",
        "_reorder",
        "_rho",
        "_rho_c",
        "_rng",
        "_row",
        "_u",
        "_u_block",
        "_ui",
        "_z",
        "config",
        "uses_distance",
    )

    def __init__(self, config: NetemConfig, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        c = config
        self.config = c
        # The network computes sender-receiver distances only for links that use them.
        self.uses_distance = c.range_m is not None
        self._rng = rng
        # A LossBank runs this link's loss stage (and holds its draws) once it joins one.
        self._bank: LossBank | None = None
        self._row = -1
        self._u: list[float] = []
        self._ui = 0
        # the next uniform block's size (module comment at _BLOCK: normals fix it)
        self._u_block = _BLOCK if (c.jitter_ms and (c.delay_distribution == "normal" or c.delay_correlation)) \
            else _FIRST_BLOCK  # fmt: skip
        self._n: list[float] = []
        self._ni = 0
        self._perfect = c.is_perfect
        # Copies need no per-copy stage but the delay (jitter and duplicates allowed).
        self._plain = not (c.corrupt or c.reorder or c.rate_bps or c.outages)
        # Only a fixed delay after the loss stages: the common "latency + loss"
        # link skips the per-copy machinery entirely.
        self._fixed: int | None = (
            round(c.delay_ms * 1000.0)
            if not (c.jitter_ms or c.duplicate or c.corrupt or c.reorder or c.rate_bps or c.outages)
            else None
        )
        self._outages: tuple[tuple[int, int], ...] = tuple(
            (_s_to_us(s), _s_to_us(e)) for s, e in c.outages
        )
        self._range = math.inf if c.range_m is None else c.range_m
        self._range_exp = c.range_loss_exponent
        self._loss = c.loss
        self._ge = c.ge
        self._ge_bad = False
        self._dup = c.duplicate
        self._corrupt = c.corrupt
        self._reorder = c.reorder
        self._gap = c.reorder_gap
        self._counter = 0
        self._delay_us = c.delay_ms * 1000.0
        self._jitter_us = c.jitter_ms * 1000.0
        self._dist = c.delay_distribution
        self._rho = c.delay_correlation
        self._rho_c = math.sqrt(1.0 - c.delay_correlation**2)
        self._z: float | None = None
        self._rate = c.rate_bps
        self._limit = c.limit_frames
        # Serializer time is kept in "ticks" of 1 / rate_bps microseconds, so a
        # frame's serialization (len * 8 * 1e6 ticks) is exact and rounding never
        # accumulates over a long saturated stream.
        self._queue: deque[int] = deque()
        self._busy = 0
        self._last_t: int | None = None

    # ------------------------------------------------------------------ draws

    def _uniform(self) -> float:
        """Next U[0, 1) draw from this link's generator."""
        i = self._ui
        if i >= len(self._u):
            b = self._u_block
            self._u = self._rng.random(b).tolist()
            self._u_block = min(2 * b, _BLOCK)
            i = 0
        self._ui = i + 1
        return self._u[i]

    def _normal(self) -> float:
        """Next N(0, 1) draw from this link's generator."""
        i = self._ni
        if i >= len(self._n):
            self._n = self._rng.standard_normal(_BLOCK).tolist()
            i = 0
        self._ni = i + 1
        return self._n[i]

    def _bernoulli(self, p: float) -> bool:
        # No draw for certain outcomes: the simple Gilbert model (1-h = 1,
        # 1-k = 0) then costs one draw per frame, not two.
        if p <= 0.0:
            return False
        if p >= 1.0:
            return True
        return self._uniform() < p

    # ------------------------------------------------------------------ stages

    def _in_outage(self, t_us: int) -> bool:
        for start, end in self._outages:
            if start <= t_us < end:
                return True
        return False

    def _ge_lost(self) -> bool:
        p, r, one_h, one_k = self._ge  # type: ignore[misc]
        if self._ge_bad:
            lost = self._bernoulli(one_h)
            if self._bernoulli(r):
                self._ge_bad = False
        else:
            lost = self._bernoulli(one_k)
            if self._bernoulli(p):
                self._ge_bad = True
        return lost

    def _corrupt_frame(self, frame: bytes) -> bytes:
        n = len(frame)
        if n == 0:
            return frame
        # Payload + checksum of a MAVLink 2 (0xFD, 10-byte header) or 1 (0xFE,
        # 6-byte header) frame; anything else: the whole buffer.
        start, end = 0, n
        if frame[0] == 0xFD and n >= 12:
            start, end = 10, min(n, 12 + frame[1])
        elif frame[0] == 0xFE and n >= 8:
            start, end = 6, min(n, 8 + frame[1])
        nbits = (end - start) * 8
        bit = min(int(self._uniform() * nbits), nbits - 1)
        buf = bytearray(frame)
        buf[start + (bit >> 3)] ^= 1 << (bit & 7)
        return bytes(buf)

    def _send_now(self) -> bool:
        """netem's reorder decision (sch_netem.c, netem_enqueue)."""
        if self._counter < self._gap - 1 or not self._bernoulli(self._reorder):
            self._counter += 1
            return False
        self._counter = 0
        return True

    def _jitter_unit(self) -> float:
        """One jitter variate in units of jitter_ms (before scaling)."""
        dist = self._dist
        if self._rho > 0.0:
            z = self._normal()
            if self._z is not None:
                z = self._rho * self._z + self._rho_c * z
            self._z = z
            if dist == "normal":
                return z
            u = 0.5 * math.erfc(-z * _SQRT1_2)  # Phi(z), accurate in both tails
        elif dist == "normal":
            return self._normal()
        else:
            u = self._uniform()
        if dist == "uniform":
            return 2.0 * u - 1.0
        # pareto: inverse CDF of x_m = 1, shape 3 needs a draw in (0, 1]
        tail = max(1.0 - u, 1e-300)
        x = (tail ** (-1.0 / _PARETO_SHAPE) - 1.5) * _PARETO_SCALE
        return min(x, _PARETO_MAX)

    def _delay(self) -> int:
        if self._jitter_us == 0.0:
            return round(self._delay_us)
        d = self._delay_us + self._jitter_us * self._jitter_unit()
        return round(d) if d > 0.0 else 0

    def _serialize(self, t_us: int, arrival_us: int, nbytes: int) -> int | None:
        """Queue a frame reaching the serializer at ``arrival_us``; return its exit time."""
        rate = self._rate
        assert rate is not None
        queue = self._queue
        # Frames finished by the send time can never block a later frame again:
        # every later arrival is at or after its own send time >= t_us.
        now_ticks = t_us * rate
        while queue and queue[0] <= now_ticks:
            queue.popleft()
        arrival_ticks = arrival_us * rate
        held = len(queue) - bisect.bisect_right(queue, arrival_ticks) if queue else 0
        if held >= self._limit:
            return None
        start = max(arrival_ticks, self._busy)
        finish = start + nbytes * 8_000_000
        self._busy = finish
        queue.append(finish)
        return -(-finish // rate)  # the last bit is in: round up

    # ------------------------------------------------------------------ interface

    def transmit(self, t_us: int, frame: bytes, distance_m: float) -> list[tuple[int, bytes]]:
        """Return the deliveries of ``frame`` sent at ``t_us`` over ``distance_m``."""
        if self._perfect:
            return [(t_us, frame)]
        if self._rate is not None:
            if self._last_t is not None and t_us < self._last_t:
                raise ValueError(
                    f"send times must not go backwards on a rate-limited link: {t_us} < {self._last_t}"
                )
            self._last_t = t_us
        outages = self._outages
        if outages and self._in_outage(t_us):
            return []
        if distance_m > self._range:
            return []
        if self._range_exp is not None and self._bernoulli(
            (distance_m / self._range) ** self._range_exp
        ):
            return []
        if self._bank is not None:
            if self._bank.lost(self._row):
                return []
        elif self._loss and self._uniform() < self._loss:
            return []
        elif self._ge is not None and self._ge_lost():
            return []
        if self._fixed is not None:
            return [(t_us + self._fixed, frame)]
        copies = 2 if self._dup and self._uniform() < self._dup else 1
        if self._plain and copies == 1:
            return [(t_us + self._delay(), frame)]
        out: list[tuple[int, bytes]] = []
        for _ in range(copies):
            data = frame
            if self._corrupt and self._uniform() < self._corrupt:
                data = self._corrupt_frame(frame)
            if self._reorder and self._send_now():
                out.append((t_us, data))
                continue
            deliver = t_us + self._delay() if self._delay_us or self._jitter_us else t_us
            if self._rate is not None:
                exit_us = self._serialize(t_us, deliver, len(data))
                if exit_us is None:
                    continue
                deliver = exit_us
            if outages and self._in_outage(deliver):
                continue
            out.append((deliver, data))
        return out


# --------------------------------------------------------------------------- batches


_BANK_BLOCK = 32  # uniforms held per link in a LossBank (refilled from the link's own generator)


@njit(cache=True)
def _loss_stage(rows, u, cur, bad, par, ge, keep, need):  # pragma: no cover - compiled
    """The loss stage of one frame on the links ``rows`` of a bank: keep[j] is True when link
    rows[j] passes. Each link draws from its own row of ``u`` at its own cursor, exactly what
    NetemLink's scalar stage draws: one uniform for ``loss`` (par[0]); for Gilbert-Elliott
    (par[1:5] = p, r, 1-h, 1-k) a loss draw in the current state and a transition draw,
    each skipped when its probability is 0 or 1. Returns 0, or (nothing done) the number of
    links written to ``need`` whose rows hold too few draws for the worst case."""
    b = u.shape[1]
    per = 2 if ge else 1
    m = 0
    for j in range(rows.shape[0]):
        k = rows[j]
        if cur[k] + per > b:
            need[m] = k
            m += 1
    if m:
        return m
    for j in range(rows.shape[0]):
        k = rows[j]
        c = cur[k]
        if ge:
            q = par[3] if bad[k] else par[4]
            if q <= 0.0:
                lost = False
            elif q >= 1.0:
                lost = True
            else:
                lost = u[k, c] < q
                c += 1
            q = par[2] if bad[k] else par[1]
            if q <= 0.0:
                flip = False
            elif q >= 1.0:
                flip = True
            else:
                flip = u[k, c] < q
                c += 1
            if flip:
                bad[k] = not bad[k]
        else:
            lost = u[k, c] < par[0]
            c += 1
        cur[k] = c
        keep[j] = not lost
    return 0


class LossBank:
    """The loss stage of many directed links of one configuration, run for a batch of them
    in one compiled call (a broadcast frame's receivers), each link keeping its own stream.

    A link joins when it has drawn nothing yet and its only random stage is the loss model
    (``loss`` or ``ge``; besides it at most a fixed ``delay_ms`` and a ``range_m``):
    :meth:`accepts`. Its uniforms then come from its own generator into its own row, in
    blocks whose sizes do not matter (the stream of a uniform-only link is the same for any
    block sizes, see _BLOCK), and its Gilbert-Elliott state lives here too; its own
    :meth:`NetemLink.transmit` asks :meth:`lost`, so a frame that goes through the link
    alone (the network's general path, in a partition window) draws from the same stream.
    A run is the same pure function of its seed as with every link drawing on its own.
    """

    def __init__(self, config: NetemConfig, links: Sequence[NetemLink]) -> None:
        if not self.accepts(config):
            raise ValueError("a LossBank holds links whose only random stage is the loss model")
        n = len(links)
        self.config = config
        self.delay_us = round(config.delay_ms * 1000.0)  # what NetemLink's fixed-delay path adds
        self._u = np.zeros((n, _BANK_BLOCK))
        self._cur = np.full(n, _BANK_BLOCK, dtype=np.int64)  # empty rows: filled at first use
        self._bad = np.zeros(n, dtype=np.bool_)  # Gilbert-Elliott chains, all start good
        ge = config.ge
        self._ge = ge is not None
        self._par = np.array([config.loss, *(ge if ge is not None else (0.0, 0.0, 0.0, 0.0))])
        self._need = np.zeros(n, dtype=np.int64)
        self._rngs = []
        self._one = np.zeros(1, dtype=np.int64)
        self._one_keep = np.zeros(1, dtype=np.bool_)
        for row, link in enumerate(links):
            if link.config != config or link._bank is not None or link._u or link._n:
                raise ValueError("a LossBank takes fresh links of its own configuration")
            link._bank, link._row = self, row
            self._rngs.append(link._rng)

    @staticmethod
    def accepts(c: NetemConfig) -> bool:
        """True when a link of config ``c`` draws only in its loss stage (and does draw)."""
        return (c.loss > 0.0 or c.ge is not None) and not (
            c.jitter_ms or c.duplicate or c.corrupt or c.reorder or c.rate_bps or c.outages
            or c.range_loss_exponent is not None
        )  # fmt: skip

    def keep(self, rows: np.ndarray, out: np.ndarray) -> None:
        """out[j] = whether the link in row rows[j] passes its loss stage for one frame (rows
        distinct; ``out`` at least as long)."""
        while True:
            m = _loss_stage(rows, self._u, self._cur, self._bad, self._par, self._ge, out, self._need)
            if not m:
                return
            for k in self._need[:m].tolist():
                self._refill(k)

    def lost(self, row: int) -> bool:
        """One frame through the loss stage of the link in ``row`` alone."""
        self._one[0] = row
        self.keep(self._one, self._one_keep)
        return not self._one_keep[0]

    def refill(self, m: int) -> None:
        """Fresh uniforms (their unused ones first) for the first ``m`` links its ``need``
        array names, as :meth:`keep` fetches them: for a caller that runs the loss stage on the
        bank's arrays itself (:func:`_loss_stage`) and found those rows short."""
        for k in self._need[:m].tolist():
            self._refill(k)

    def _refill(self, k: int) -> None:
        """Row k's unused draws to the front, then the next ones from its generator."""
        u, c = self._u[k], int(self._cur[k])
        left = _BANK_BLOCK - c
        if left:
            u[:left] = u[c:].copy()
        u[left:] = self._rngs[k].random(c)
        self._cur[k] = 0


# --------------------------------------------------------------------------- partitions


@dataclass(frozen=True)
class PartitionWindow:
    """During [start_s, end_s), robots in different groups cannot hear each other.

    Sysids not listed in any group are unaffected (they still hear everyone),
    which is how a ground station stays in touch with both halves of a split.
    """

    start_s: float
    end_s: float
    groups: tuple[tuple[int, ...], ...]
    group_names: tuple[str, ...] = ()
    name: str = ""

    def __post_init__(self) -> None:
        label = f"partition '{self.name}'" if self.name else "partition"
        s, e = _window(label, (self.start_s, self.end_s))
        object.__setattr__(self, "start_s", s)
        object.__setattr__(self, "end_s", e)
        if isinstance(self.groups, (str, bytes)) or not isinstance(self.groups, Sequence):
            raise ValueError(
                f"{label} groups must be a list of lists of sysids, got {self.groups!r}"
            )
        groups: list[tuple[int, ...]] = []
        seen: dict[int, int] = {}
        for gi, group in enumerate(self.groups):
            if isinstance(group, (str, bytes)) or not isinstance(group, Sequence) or not group:
                raise ValueError(
                    f"{label} groups[{gi}] must be a non-empty list of sysids, got {group!r}"
                )
            members: list[int] = []
            for sysid in group:
                if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
                    raise ValueError(
                        f"{label} groups[{gi}]: sysid must be an integer in [1, 255], got {sysid!r}"
                    )
                if sysid in seen:
                    raise ValueError(
                        f"{label}: sysid {sysid} is in groups[{seen[sysid]}] and groups[{gi}]"
                    )
                seen[sysid] = gi
                members.append(sysid)
            groups.append(tuple(members))
        if len(groups) < 2:
            raise ValueError(f"{label} needs at least 2 groups to cut apart, got {len(groups)}")
        names = tuple(self.group_names) or tuple(str(i) for i in range(len(groups)))
        if len(names) != len(groups):
            raise ValueError(f"{label}: {len(names)} group names for {len(groups)} groups")
        object.__setattr__(self, "groups", tuple(groups))
        object.__setattr__(self, "group_names", names)

    def group_of(self) -> dict[int, int]:
        """Map sysid -> group index (a fresh dict: the window itself is immutable)."""
        return {sysid: gi for gi, group in enumerate(self.groups) for sysid in group}


class PartitionSchedule:
    """Scheduled network partitions, checked by the network before a link sees a frame.

    A partition is a property of the swarm, not of one link (it needs sysids,
    which a link model never sees), so it lives beside the link models.
    """

    __slots__ = ("_compiled", "windows")

    def __init__(self, windows: Sequence[PartitionWindow] = ()) -> None:
        self.windows: tuple[PartitionWindow, ...] = tuple(windows)
        self._compiled: tuple[tuple[int, int, dict[int, int]], ...] = tuple(
            (_s_to_us(w.start_s), _s_to_us(w.end_s), w.group_of()) for w in self.windows
        )

    @classmethod
    def from_list(cls, items: Sequence[Mapping[str, Any]] | None, where: str) -> PartitionSchedule:
        """Build from a TOML array of tables: ``{start_s, end_s, groups, name?}``.

        ``groups`` is a list of sysid lists (``[[1, 2, 3], [4, 5]]``) or a table of
        named groups (``{north = [1, 2, 3], south = [4, 5]}``).
        """
        if items is None:
            return cls()
        if isinstance(items, (str, bytes, Mapping)) or not isinstance(items, Sequence):
            raise ValueError(f"{where}: partitions must be a list of tables, got {items!r}")
        allowed = ("start_s", "end_s", "groups", "name")
        windows: list[PartitionWindow] = []
        for i, item in enumerate(items):
            at = f"{where}[{i}]"
            if not isinstance(item, Mapping):
                raise ValueError(f"{at}: expected a table {{start_s, end_s, groups}}, got {item!r}")
            for key in item:
                if key not in allowed:
                    raise ValueError(
                        f"{at}: unknown key '{key}' (known keys: {', '.join(allowed)})"
                    )
            for key in ("start_s", "end_s", "groups"):
                if key not in item:
                    raise ValueError(f"{at}: missing key '{key}'")
            groups = item["groups"]
            names: tuple[str, ...] = ()
            if isinstance(groups, Mapping):
                names = tuple(str(k) for k in groups)
                groups = list(groups.values())
            try:
                windows.append(
                    PartitionWindow(
                        start_s=item["start_s"],
                        end_s=item["end_s"],
                        groups=groups,
                        group_names=names,
                        name=str(item.get("name", "")),
                    )
                )
            except ValueError as exc:
                raise ValueError(f"{at}: {exc}") from None
        return cls(windows)

    def blocked(self, t_us: int, src_sysid: int, dst_sysid: int) -> bool:
        """True if a frame from ``src_sysid`` sent at ``t_us`` cannot reach ``dst_sysid``."""
        for start, end, group_of in self._compiled:
            if start <= t_us < end:
                gs = group_of.get(src_sysid)
                if gs is not None:
                    gd = group_of.get(dst_sysid)
                    if gd is not None and gd != gs:
                        return True
        return False
