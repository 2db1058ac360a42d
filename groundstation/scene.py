"""The ``/scene`` channel's ``foxglove.SceneUpdate`` of one sample, written as protobuf bytes.

:class:`groundstation.mcap.SwarmChannels` draws Q, each robot (sphere, label, Voronoi cell,
trail) and each intruder (sphere, trail) at every sample. Built from the Foxglove SDK's
Python objects, that scene took ~30 objects per robot and one ``Point3`` per trail point on
every sample, and cost more than the rest of the recording together. :class:`SceneWriter`
writes the same message straight to bytes: the constant parts (colours, sizes, the domain's
outline, each trail point) are encoded once, a sample only joins them around the positions,
cells and labels it changes.

The bytes are those the SDK's own encoder (``SceneUpdate.encode()``, prost) writes for the
same objects, so ``run.mcap`` does not change (tests/groundstation/test_recording_bytes.py compares
them). The proto3 wire rules this relies on: fields in tag order; a scalar equal to its
default (0, 0.0 or -0.0, false, the first enum value, "") left out; an embedded message
(present) as its key, length and bytes, even when empty; repeated messages one after the
other. Field numbers: ``foxglove/*.proto`` (the schema ``SceneUpdate.get_schema()`` carries).
"""

from __future__ import annotations

import struct
from collections import deque

import numpy as np

_DOUBLE = struct.Struct("<d").pack
# One Point3 (x, y, z = 0) as an element of a repeated field with tag ``t``: key, length 18,
# then x (tag 1, fixed64) and y (tag 2, fixed64).
_POINT = struct.Struct("<BBBdBd").pack
_XY = struct.Struct("<BdBd").pack  # x and y, both fields present
_BYTE = [bytes((i,)) for i in range(256)]
_LD_KEY = [_BYTE[tag << 3 | 2] for tag in range(16)]  # the key of a length-delimited field
_D_KEY = [_BYTE[tag << 3 | 1] for tag in range(16)]  # and of a fixed64 (double) field

LINE_STRIP, LINE_LOOP = 0, 1  # foxglove.LinePrimitive.Type


def _varint(n: int) -> bytes:
    n &= (1 << 64) - 1  # int64 as two's complement, as protobuf writes it
    if n < 0x80:
        return _BYTE[n]
    out = bytearray()
    while n > 0x7F:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _ld(tag: int, payload: bytes) -> bytes:
    """A length-delimited field (tag < 16): an embedded message or a string."""
    n = len(payload)
    return _LD_KEY[tag] + (_BYTE[n] if n < 0x80 else _varint(n)) + payload


def _dbl(tag: int, v: float) -> bytes:
    return b"" if v == 0.0 else _D_KEY[tag] + _DOUBLE(v)


def _uint(tag: int, v: int) -> bytes:
    """A varint field (int64, int32, bool, enum)."""
    return b"" if v == 0 else _BYTE[tag << 3] + _varint(int(v))


def _str(tag: int, s: str) -> bytes:
    return _ld(tag, s.encode()) if s else b""


def vec3(x: float, y: float, z: float = 0.0) -> bytes:
    """foxglove.Vector3 (and Point3: the same fields)."""
    if z == 0.0 and x != 0.0 and y != 0.0:
        return _XY(0x09, x, 0x11, y)
    return _dbl(1, x) + _dbl(2, y) + _dbl(3, z)


def colour(rgba: tuple[float, float, float, float]) -> bytes:
    """foxglove.Color."""
    r, g, b, a = rgba
    return _dbl(1, r) + _dbl(2, g) + _dbl(3, b) + _dbl(4, a)


def timestamp(t_us: int) -> bytes:
    """google.protobuf.Timestamp of tlog time ``t_us`` (µs)."""
    return _uint(1, t_us // 1_000_000) + _uint(2, (t_us % 1_000_000) * 1000)


def point(tag: int, x: float, y: float) -> bytes:
    """One Point3 (z = 0) as an element of the repeated field ``tag``."""
    if x != 0.0 and y != 0.0:
        return _POINT(tag << 3 | 2, 18, 0x09, x, 0x11, y)
    return _ld(tag, vec3(x, y))


def points(tag: int, xy: np.ndarray) -> bytes:
    """Every row of an (n, 2) array as a Point3 of the repeated field ``tag``."""
    return b"".join([point(tag, x, y) for x, y in xy.tolist()])


def line(kind: int, thickness: float, pts: bytes, rgba_bytes: bytes) -> bytes:
    """foxglove.LinePrimitive (no pose, not scale-invariant): ``pts`` are its points (tag 5)."""
    return _uint(1, kind) + _dbl(3, thickness) + pts + _ld(6, rgba_bytes)


_IDENTITY = _ld(2, _dbl(4, 1.0))  # Pose.orientation = Quaternion(x=0, y=0, z=0, w=1)


def pose(x: float, y: float) -> bytes:
    """foxglove.Pose at (x, y, 0), not rotated."""
    if x != 0.0 and y != 0.0:
        return b"\x0a\x12" + _XY(0x09, x, 0x11, y) + _IDENTITY  # position: 18 bytes
    return _ld(1, vec3(x, y)) + _IDENTITY


def key_value(key: str, value: str) -> bytes:
    """foxglove.KeyValuePair."""
    return _str(1, key) + _str(2, value)


class SceneWriter:
    """The scene of each sample over Q (``domain``, CCW, m), as SceneUpdate bytes.

    Keeps each robot's and intruder's trail (the last ``trail_s`` seconds of positions, each
    encoded once). Colours: RGBA tuples; ``frame_id``: the entities' frame."""

    def __init__(self, domain: np.ndarray, trail_s: float, frame_id: str, robot_rgba, intruder_rgba,
                 cell_rgba, domain_rgba, fault_rgba) -> None:  # fmt: skip
        from .coverage import voronoi_cells  # here: the CLI imports this module at start-up

        self._cells = voronoi_cells
        self.domain = np.asarray(domain, dtype=float)
        voronoi_cells(np.zeros((1, 2)), self.domain)  # load the compiled kernel now, not mid-run
        self.trail_s = trail_s
        self._frame = _str(2, frame_id)
        span = float((self.domain.max(axis=0) - self.domain.min(axis=0)).max())
        self.size = 0.03 * span
        # The constant parts, encoded once. A sphere: after its pose, size then colour.
        size = _ld(2, vec3(self.size, self.size, self.size))
        self._sphere = {k: size + _ld(3, colour(c)) for k, c in (("robot", robot_rgba),
                        ("fault", fault_rgba), ("intruder", intruder_rgba))}  # fmt: skip
        # A label's fields after its pose: billboard, font size 14, scale-invariant, colour.
        self._label = {k: _uint(2, 1) + _dbl(3, 14.0) + _uint(4, 1) + _ld(5, colour(c))
                       for k, c in (("robot", robot_rgba), ("fault", fault_rgba))}  # fmt: skip
        # Lines: (type and thickness, colour) around their points.
        self._trail_line = {
            k: (_uint(1, LINE_STRIP) + _dbl(3, 0.01), _ld(6, colour((*c[:3], 0.7))))
            for k, c in (("robot", robot_rgba), ("intruder", intruder_rgba))
        }
        self._cell_line = (_uint(1, LINE_LOOP) + _dbl(3, 0.015), _ld(6, colour(cell_rgba)))
        closed = np.vstack([self.domain, self.domain[:1]])
        self._domain = _str(3, "domain") + _ld(11, line(LINE_STRIP, 0.02, points(5, closed),
                                                         colour(domain_rgba)))  # fmt: skip
        self._trails: dict[tuple[str, int], list] = {}  # key -> [deque of (t_s, size), points]
        self._ids: dict[tuple[str, int], bytes] = {}  # entity id fields
        self._keys: dict[str, bytes] = {}  # metadata keys
        # A pose with an 18-byte position: Pose (tag 1) of Vector3 (tag 1, 18 bytes), Quaternion
        self._pose_head = b"\x0a" + _BYTE[2 + 18 + len(_IDENTITY)] + b"\x0a\x12"

    def _id(self, kind: str, n: int) -> bytes:
        b = self._ids.get((kind, n))
        if b is None:
            b = self._ids[kind, n] = _str(3, f"{kind}/{n}")
        return b

    def _meta(self, pairs: list[tuple[str, str]]) -> bytes:
        """SceneEntity.metadata: KeyValuePairs (tag 6)."""
        keys = self._keys
        out = []
        for k, v in pairs:
            kb = keys.get(k)
            if kb is None:
                kb = keys[k] = _str(1, k)
            vb = v.encode()
            n = len(vb)
            if 0 < n and len(kb) + n < 0x7E:  # one-byte lengths: key, size, key field, value
                out.append(b"\x32" + _BYTE[len(kb) + 2 + n] + kb + b"\x12" + _BYTE[n] + vb)
            else:
                out.append(_ld(6, kb + _str(2, v)))
        return b"".join(out)

    def _at(self, x: float, y: float) -> bytes | None:
        """Pose (tag 1) at (x, y) as a primitive's first field, when neither is 0 (18 bytes of
        position: the fixed layout); else None."""
        if x != 0.0 and y != 0.0:
            return self._pose_head + _XY(0x09, x, 0x11, y) + _IDENTITY
        return None

    def _trail(self, key: tuple[str, int], t_s: float, x: float, y: float) -> bytes:
        """The last ``trail_s`` seconds of positions as LinePrimitive points (tag 5): each
        point encoded once, the trail kept joined (times and sizes beside it)."""
        tr = self._trails.get(key)
        if tr is None:
            tr = self._trails[key] = [deque(), b""]
        q = tr[0]
        p = point(5, x, y)
        q.append((t_s, len(p)))
        cut = 0
        while q and q[0][0] < t_s - self.trail_s:
            cut += q.popleft()[1]
        tr[1] = tr[1][cut:] + p
        return tr[1]

    def update(self, t_us: int, robots: np.ndarray, intruders: np.ndarray, robot_ids: list[int],
               labels, faulty: dict[int, list[str]] | None = None) -> bytes:  # fmt: skip
        """The SceneUpdate at tlog time ``t_us``: every entity, replaced whole (so seeking works).

        ``robots`` (N, 2), rows of NaN not drawn; ``robot_ids`` their sysids; ``labels(sysid)``
        gives a robot's label text and metadata ((key, value) pairs). ``faulty``: sysid -> kinds
        of the faults it is under (drawn grey, the kinds in the label)."""
        head = _ld(1, timestamp(t_us)) + self._frame  # every entity's timestamp and frame
        t_s = t_us * 1e-6
        out = [_ld(2, head + self._domain)]
        rob = np.asarray(robots, dtype=float).reshape(-1, 2)
        ok = np.isfinite(rob).all(axis=1)
        cells = self._cells(rob[ok], self.domain) if ok.any() else []
        cell_of = dict(zip(np.flatnonzero(ok).tolist(), cells))
        lift = 1.2 * self.size
        t_head, t_tail = self._trail_line["robot"]
        c_head, c_tail = self._cell_line
        faulty = faulty or {}
        for i, (sysid, (x, y)) in enumerate(zip(robot_ids, rob.tolist())):
            if not ok[i]:
                continue
            lines = _ld(11, t_head + self._trail(("robot", sysid), t_s, x, y) + t_tail)
            cell = cell_of[i]
            if len(cell):
                lines += _ld(11, c_head + points(5, cell) + c_tail)
            text, meta = labels(sysid)
            look = "robot"
            kinds = faulty.get(sysid)
            if kinds:
                look = "fault"
                text = f"{text} [{' '.join(kinds)}]"
                meta = [*meta, ("faults", " ".join(kinds))]
            at = self._at(x, y) or _ld(1, pose(x, y))
            sphere = _ld(9, at + self._sphere[look])
            at = self._at(x, y + lift) or _ld(1, pose(x, y + lift))
            label = _ld(13, at + self._label[look] + _str(6, text))
            out.append(_ld(2, head + self._id("robot", sysid) + self._meta(meta) + sphere + lines
                           + label))  # fmt: skip
        t_head, t_tail = self._trail_line["intruder"]
        intr = np.asarray(intruders, dtype=float).reshape(-1, 2)
        fin = np.isfinite(intr).all(axis=1).tolist()
        for j, (x, y) in enumerate(intr.tolist()):
            if not fin[j]:
                continue
            trail = _ld(11, t_head + self._trail(("intruder", j + 1), t_s, x, y) + t_tail)
            sphere = _ld(9, (self._at(x, y) or _ld(1, pose(x, y))) + self._sphere["intruder"])
            out.append(_ld(2, head + self._id("intruder", j + 1) + sphere + trail))
        return b"".join(out)
