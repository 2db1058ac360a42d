"""What a scenario says of the world: domain Q, intruder trajectories, the density.

Also :class:`ScenarioError`, the error every scenario check raises. Truth lives here in
float64; robots see it only through noisy sensors. The world of one run (these, the
network, the ground station and the vehicles) is :class:`sitl.sim.world.World`.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from numba import njit


class ScenarioError(ValueError):
    """A scenario (file, table or value) is invalid; the message says where and why."""


def check_convex_polygon(pts: np.ndarray, where: str) -> np.ndarray:
    """Return ``pts`` as a float64 (K, 2) counter-clockwise convex polygon, or raise.

    Clockwise input is reversed; repeated closing vertices are dropped.
    """
    a = np.asarray(pts, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ScenarioError(f"{where}: expected a list of [x, y] vertices")
    if len(a) > 1 and np.allclose(a[0], a[-1]):
        a = a[:-1]
    if len(a) < 3:
        raise ScenarioError(f"{where}: a polygon needs at least 3 vertices, got {len(a)}")
    if not np.all(np.isfinite(a)):
        raise ScenarioError(f"{where}: vertices must be finite numbers")
    d1 = np.roll(a, -1, axis=0) - a
    d2 = np.roll(d1, -1, axis=0)
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    if np.all(cross < 0):
        a = a[::-1].copy()
    elif not np.all(cross > 0):
        raise ScenarioError(f"{where}: the domain must be a strictly convex polygon")
    return np.ascontiguousarray(a)


def point_in_polygon(p: np.ndarray, poly: np.ndarray) -> bool:
    """Whether ``p`` lies in the closed convex CCW polygon ``poly``."""
    d = np.roll(poly, -1, axis=0) - poly
    r = p - poly
    return bool(np.all(d[:, 0] * r[:, 1] - d[:, 1] * r[:, 0] >= -1e-12))


@dataclass(frozen=True)
class Density:
    """phi(q, t) = base + sum_k A exp(-|q - p_k(t)|^2 / (2 sigma^2)), paper eq. (47)."""

    amp: float = 0.64
    sigma: float = 0.5
    base: float = 1.0


class Trajectory:
    """An intruder's path: position and velocity at time t (seconds)."""

    def position(self, t: float) -> tuple[float, float]:  # pragma: no cover - interface
        raise NotImplementedError

    def velocity(self, t: float) -> tuple[float, float]:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class Static(Trajectory):
    x: float
    y: float

    def position(self, t: float) -> tuple[float, float]:
        return self.x, self.y

    def velocity(self, t: float) -> tuple[float, float]:
        return 0.0, 0.0


@dataclass(frozen=True)
class Circle(Trajectory):
    """Uniform circular motion; starts at ``center + radius (cos phase, sin phase)``.

    ``period_s`` > 0 is one revolution; ``clockwise`` flips the direction.
    """

    cx: float
    cy: float
    radius: float
    period_s: float
    phase: float = 0.0
    clockwise: bool = False

    def __post_init__(self) -> None:
        # the signed angular rate, evaluated every tick (the same float as computed per call)
        w = 2.0 * math.pi / self.period_s if self.period_s else math.inf
        object.__setattr__(self, "_w", -w if self.clockwise else w)

    def _angle(self, t: float) -> float:
        return self.phase + self._w * t  # type: ignore[attr-defined]

    def position(self, t: float) -> tuple[float, float]:
        a = self.phase + self._w * t  # type: ignore[attr-defined]
        return self.cx + self.radius * math.cos(a), self.cy + self.radius * math.sin(a)

    def velocity(self, t: float) -> tuple[float, float]:
        a = self._angle(t)
        w = (-1.0 if self.clockwise else 1.0) * 2.0 * math.pi / self.period_s
        return -self.radius * w * math.sin(a), self.radius * w * math.cos(a)


class Waypoints(Trajectory):
    """Constant-speed travel along waypoints, looping back to the first one."""

    def __init__(self, points: np.ndarray, speed: float) -> None:
        self.points = np.asarray(points, dtype=float)
        self.speed = float(speed)
        seg = np.roll(self.points, -1, axis=0) - self.points
        length = np.hypot(seg[:, 0], seg[:, 1])
        direction = seg / np.where(length > 0, length, 1.0)[:, None]
        # Plain floats: evaluated every tick, one point at a time.
        self._start = [tuple(p) for p in self.points.tolist()]
        self._dir = [tuple(d) for d in direction.tolist()]
        self._cum = np.concatenate([[0.0], np.cumsum(length)]).tolist()
        self._last = len(self._dir) - 1
        self.loop_m = float(self._cum[-1])

    def _locate(self, t: float) -> tuple[int, float]:
        """The segment at ``t`` and the distance travelled along it."""
        s = (self.speed * t) % self.loop_m
        k = bisect.bisect_right(self._cum, s) - 1
        k = 0 if k < 0 else (self._last if k > self._last else k)
        return k, s - self._cum[k]

    def position(self, t: float) -> tuple[float, float]:
        # _locate inlined: called for every intruder at every base tick
        s = (self.speed * t) % self.loop_m
        cum = self._cum
        k = bisect.bisect_right(cum, s) - 1
        k = 0 if k < 0 else (self._last if k > self._last else k)
        s -= cum[k]
        (px, py), (dx, dy) = self._start[k], self._dir[k]
        return px + s * dx, py + s * dy

    def velocity(self, t: float) -> tuple[float, float]:
        k, _ = self._locate(t)
        dx, dy = self._dir[k]
        return self.speed * dx, self.speed * dy


def density_at(q: np.ndarray, intruders: np.ndarray, d: Density) -> np.ndarray:
    """phi at points ``q`` (..., 2) for intruder positions (m, 2) (eq. (47))."""
    q = np.asarray(q, dtype=float)
    out = np.full(q.shape[:-1], d.base)
    for p in np.asarray(intruders, dtype=float).reshape(-1, 2):
        r2 = np.sum((q - p) ** 2, axis=-1)
        out += d.amp * np.exp(-r2 / (2.0 * d.sigma**2))  # eq. (47)
    return out


# --------------------------------------------------------------------------- compiled paths
_STATIC, _CIRCLE, _WAYPOINTS = 0.0, 1.0, 2.0


@njit(cache=True)
def _positions(t, prog, out64, out32):
    """Each intruder's position at ``t`` into out64 (m, 2) and out32 (1, m, 2), by the same
    operations as its ``position(t)`` (libm's cos and sin, Python's float ``%``, bisect_right).

    ``prog`` (:func:`_program`): row i < m is intruder i (kind, then its parameters); a
    waypoint path's rows lo .. lo + n are (distance to waypoint k, its x, y, direction x, y)."""
    for i in range(out64.shape[0]):
        kind = prog[i, 0]
        if kind == _STATIC:
            x = prog[i, 1]
            y = prog[i, 2]
        elif kind == _CIRCLE:  # cx, cy, radius, phase, signed rate
            a = prog[i, 4] + prog[i, 5] * t
            x = prog[i, 1] + prog[i, 3] * math.cos(a)
            y = prog[i, 2] + prog[i, 3] * math.sin(a)
        else:  # speed, loop length, first row, segments
            s = (prog[i, 1] * t) % prog[i, 2]
            lo = int(prog[i, 3])
            n = int(prog[i, 4])
            k0 = 0
            k1 = n + 1
            while k0 < k1:  # bisect.bisect_right over the n + 1 distances
                mid = (k0 + k1) // 2
                if s < prog[lo + mid, 0]:
                    k1 = mid
                else:
                    k0 = mid + 1
            k = k0 - 1
            k = 0 if k < 0 else (n - 1 if k > n - 1 else k)
            s -= prog[lo + k, 0]
            x = prog[lo + k, 1] + s * prog[lo + k, 3]
            y = prog[lo + k, 2] + s * prog[lo + k, 4]
        out64[i, 0] = x
        out64[i, 1] = y
        out32[0, i, 0] = x
        out32[0, i, 1] = y


@njit(cache=True)
def _detections(k0, period_us, prog, scratch, out32):
    """out32[j] (1, m, 2): the float32 positions at base tick k0 + j, t = (k0 + j) · period_us ·
    1e-6 s as the lockstep loop computes it. scratch: (m, 2)."""
    for j in range(out32.shape[0]):
        _positions((k0 + j) * period_us * 1e-6, prog, scratch, out32[j])


def _program(paths: list[Trajectory]) -> np.ndarray | None:
    """:func:`_positions`' table of ``paths``, or None if one is not a Static, Circle or
    Waypoints with finite parameters (and a waypoint loop of positive length): those stay on
    their own ``position``, whose errors the table could not repeat."""
    rows: list[list[float]] = []
    extra: list[list[float]] = []
    for tr in paths:
        if type(tr) is Static:
            row = [_STATIC, tr.x, tr.y, 0.0, 0.0, 0.0]
        elif type(tr) is Circle:
            row = [_CIRCLE, tr.cx, tr.cy, tr.radius, tr.phase, tr._w]  # type: ignore[attr-defined]
        elif type(tr) is Waypoints and tr.loop_m > 0.0:
            row = [_WAYPOINTS, tr.speed, tr.loop_m, len(paths) + len(extra), len(tr._dir), 0.0]
            for k, cum in enumerate(tr._cum):  # the last row: the loop's length alone
                seg = (*tr._start[k], *tr._dir[k]) if k < len(tr._dir) else (0.0,) * 4
                extra.append([cum, *seg, 0.0])
        else:
            return None
        rows.append(row)
    prog = np.array(rows + extra, dtype=float).reshape(-1, 6)
    return prog if np.isfinite(prog).all() else None


class IntruderPaths:
    """Every intruder's position at a time, in one compiled call (:func:`_positions`): the bits
    of each trajectory's ``position`` (tested), as the float64 truth and the sensors' float32."""

    def __init__(self, paths: list[Trajectory]) -> None:
        self._paths = [tr.position for tr in paths]
        self._prog = _program(paths)
        self.m = len(paths)

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The positions at ``t_s``: (m, 2) float64 and (1, m, 2) float32, new arrays."""
        if self._prog is None:
            xy: list[float] = []
            for position in self._paths:
                xy += position(t_s)
            return (np.array(xy, dtype=float).reshape(-1, 2),
                    np.array(xy, dtype=np.float32).reshape(1, -1, 2))  # fmt: skip
        out64 = np.empty((self.m, 2))
        out32 = np.empty((1, self.m, 2), dtype=np.float32)
        _positions(t_s, self._prog, out64, out32)
        return out64, out32

    def detections(self, k0: int, n: int, period_us: int) -> np.ndarray:
        """The sensors' float32 positions at base ticks k0 .. k0 + n − 1 (t = k · period_us ·
        1e-6 s), (n, 1, m, 2): ``at(t)[1]`` of each tick, stacked, in one call."""
        out = np.empty((n, 1, self.m, 2), dtype=np.float32)
        if self._prog is None:
            for j in range(n):
                out[j] = self.at((k0 + j) * period_us * 1e-6)[1]
            return out
        _detections(k0, period_us, self._prog, np.empty((self.m, 2)), out)
        return out
