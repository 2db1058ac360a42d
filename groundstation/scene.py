"""The ``/scene`` channel's ``foxglove.SceneUpdate`` of one sample, written as protobuf bytes.

:class:`groundstation.mcap.SwarmChannels` draws Q, each robot (sphere, label, Voronoi cell,
trail) and each intruder (sphere, trail) at every sample. Built from the Foxglove SDK's
Python objects, that scene took ~30 objects per robot and one ``Point3`` per trail point on
every sample, and cost more than the rest of the recording together. :class:`SceneWriter`
writes the same message straight to bytes, in one compiled call per sample (:func:`_write`):
the constant parts (colours, sizes, the domain's outline) are encoded once, each trail point
once (kept encoded, per entity, in arrays the writer owns), and the call writes the
positions, cells and trails around them; only the labels and metadata (text) are made in
Python, once per robot.

The bytes are those the SDK's own encoder (``SceneUpdate.encode()``, prost) writes for the
same objects, so ``run.mcap`` does not change (tests/groundstation/test_recording_bytes.py compares
them). The proto3 wire rules this relies on: fields in tag order; a scalar equal to its
default (0, 0.0 or -0.0, false, the first enum value, "") left out; an embedded message
(present) as its key, length and bytes, even when empty; repeated messages one after the
other. Field numbers: ``foxglove/*.proto`` (the schema ``SceneUpdate.get_schema()`` carries).
"""

from __future__ import annotations

import struct

import numpy as np
from numba import njit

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


# The compiled writer's constant parts: places in ``const`` (``coff[k]:coff[k + 1]``).
(_C_DOMAIN, _C_IDENTITY, _C_SPHERE, _C_LABEL, _C_TRAIL_HEAD, _C_TRAIL_TAIL, _C_CELL_HEAD,
 _C_CELL_TAIL) = (0, 1, 2, 5, 7, 9, 11, 12)  # fmt: skip
# (_C_SPHERE + look: robot 0, fault 1, intruder 2; _C_LABEL + look; _C_TRAIL_* + kind: robot 0,
# intruder 1)
_C_N = 13
# An entity's row of ``ent``: kind (0 robot, 1 intruder), look (0 robot, 1 fault, 2 intruder),
# its row in robots or intruders, its trail's slot, its row in the cells (-1: none), where
# its bytes in ``var`` end (id and metadata, then its label's text field; they start where
# the previous entity's end).
_E_KIND, _E_LOOK, _E_ROW, _E_SLOT, _E_CELL, _E_PRE, _E_TEXT = range(7)
_POINT_MAX = 20  # the longest point: key, length, x and y (tags and doubles)
_GROW, _T_START, _T_END, _P_START, _P_END = -1, 0, 1, 2, 3  # a trail's row of ``tc``


@njit(inline="always")
def _vlen(n):  # pragma: no cover - compiled
    """Bytes of ``n`` (>= 0) as a varint."""
    k = 1
    while n > 0x7F:
        n >>= 7
        k += 1
    return k


@njit(inline="always")
def _ldsize(n):  # pragma: no cover - compiled
    """Bytes of a length-delimited field (tag < 16) with ``n`` bytes of payload."""
    return 1 + _vlen(n) + n


@njit(inline="always")
def _xylen(x, y):  # pragma: no cover - compiled
    """Bytes of a Vector3 / Point3's x and y (z = 0): a field equal to 0.0 (or -0.0) left out."""
    return (9 if x != 0.0 else 0) + (9 if y != 0.0 else 0)


@njit(inline="always")
def _ld_head(buf, p, tag, n):  # pragma: no cover - compiled
    """The key and length of a length-delimited field (tag < 16) with ``n`` bytes at ``p``."""
    buf[p] = tag << 3 | 2
    p += 1
    while n > 0x7F:
        buf[p] = (n & 0x7F) | 0x80
        n >>= 7
        p += 1
    buf[p] = n
    return p + 1


@njit(inline="always")
def _copy(buf, p, src, a, b):  # pragma: no cover - compiled
    """``src[a:b]`` into ``buf`` at ``p`` (through views: a loop over two slices compiles to a
    plain copy, ten times faster here than indexing both arrays at offsets)."""
    n = b - a
    d = buf[p : p + n]
    s = src[a:b]
    for k in range(n):
        d[k] = s[k]
    return p + n


@njit(inline="always")
def _fixed64(buf, p, x):  # pragma: no cover - compiled
    """The double ``x`` as 8 little-endian bytes at ``p`` (struct "<d")."""
    b = np.float64(x).view(np.uint64)
    for k in range(8):
        buf[p + k] = (b >> np.uint64(8 * k)) & np.uint64(0xFF)
    return p + 8


@njit(inline="always")
def _xy(buf, p, x, y):  # pragma: no cover - compiled
    """x (tag 1) and y (tag 2) as fixed64 fields, each left out when 0.0."""
    if x != 0.0:
        buf[p] = 0x09
        p = _fixed64(buf, p + 1, x)
    if y != 0.0:
        buf[p] = 0x11
        p = _fixed64(buf, p + 1, y)
    return p


@njit(inline="always")
def _point(buf, p, x, y):  # pragma: no cover - compiled
    """point(5, x, y): one Point3 of a LinePrimitive's points."""
    p = _ld_head(buf, p, 5, _xylen(x, y))
    return _xy(buf, p, x, y)


@njit(inline="always")
def _pose_size(x, y, ident):  # pragma: no cover - compiled
    """Bytes of a primitive's pose field (tag 1) at (x, y): position, then the orientation."""
    return _ldsize(_ldsize(_xylen(x, y)) + ident)


@njit(inline="always")
def _pose(buf, p, x, y, const, coff):  # pragma: no cover - compiled
    ia, ib = coff[_C_IDENTITY], coff[_C_IDENTITY + 1]
    n = _xylen(x, y)
    p = _ld_head(buf, p, 1, _ldsize(n) + ib - ia)
    p = _ld_head(buf, p, 1, n)
    p = _xy(buf, p, x, y)
    return _copy(buf, p, const, ia, ib)


@njit(inline="always")
def _take_points(ent, rob, intr, tb, tt, tn, tc, need, t_s, trail_s):  # pragma: no cover - compiled
    """Each entity's trail takes its position at ``t_s`` and drops the points older than
    ``trail_s``; False (nothing changed) when a trail has no room for its new points."""
    n_e = ent.shape[0]
    for e in range(n_e):
        need[ent[e, _E_SLOT]] += 1
    room = True
    for e in range(n_e):
        s = ent[e, _E_SLOT]
        k = need[s]
        if k > 0:
            if (tc[s, _T_END] - tc[s, _T_START] + _POINT_MAX * k > tb.shape[1]
                    or tc[s, _P_END] - tc[s, _P_START] + k > tt.shape[1]):  # fmt: skip
                room = False
            need[s] = 0
    if not room:
        return False
    for e in range(n_e):
        s = ent[e, _E_SLOT]
        src = rob if ent[e, _E_KIND] == 0 else intr
        x, y = src[ent[e, _E_ROW], 0], src[ent[e, _E_ROW], 1]
        bs, be, ps, pe = tc[s, _T_START], tc[s, _T_END], tc[s, _P_START], tc[s, _P_END]
        if be + _POINT_MAX > tb.shape[1] or pe + 1 > tt.shape[1]:  # to the front of its row
            _copy(tb[s], 0, tb[s], bs, be)
            _copy(tt[s], 0, tt[s], ps, pe)
            _copy(tn[s], 0, tn[s], ps, pe)
            be -= bs
            pe -= ps
            bs = ps = 0
        q = _point(tb[s], be, x, y)
        tt[s, pe] = t_s
        tn[s, pe] = q - be
        be = q
        pe += 1
        while ps < pe and tt[s, ps] < t_s - trail_s:
            bs += tn[s, ps]
            ps += 1
        tc[s, _T_START], tc[s, _T_END], tc[s, _P_START], tc[s, _P_END] = bs, be, ps, pe
    return True


@njit(inline="always")
def _entity(out, p, e, head, const, coff, var, ent, rob, intr, cells, cnt, lift, tb,
            tc):  # pragma: no cover - compiled
    """Entity ``e`` of ``ent`` (a SceneUpdate's entities field) at ``p``; returns its end."""
    nh = head.shape[0]
    ident = coff[_C_IDENTITY + 1] - coff[_C_IDENTITY]
    kind, look, s, c = ent[e, _E_KIND], ent[e, _E_LOOK], ent[e, _E_SLOT], ent[e, _E_CELL]
    src = rob if kind == 0 else intr
    x, y = src[ent[e, _E_ROW], 0], src[ent[e, _E_ROW], 1]
    v0 = 0 if e == 0 else ent[e - 1, _E_TEXT]
    v1, v2 = ent[e, _E_PRE], ent[e, _E_TEXT]
    # sizes: sphere, trail, cell, label, the entity
    sa, sb = coff[_C_SPHERE + look], coff[_C_SPHERE + look + 1]
    sphere = _pose_size(x, y, ident) + sb - sa
    ha, hb = coff[_C_TRAIL_HEAD + kind], coff[_C_TRAIL_HEAD + kind + 1]
    ta, tz = coff[_C_TRAIL_TAIL + kind], coff[_C_TRAIL_TAIL + kind + 1]
    bs, be = tc[s, _T_START], tc[s, _T_END]
    trail = hb - ha + be - bs + tz - ta
    body = nh + v1 - v0 + _ldsize(sphere) + _ldsize(trail)
    cell = 0
    if c >= 0 and cnt[c] > 0:
        cell = coff[_C_CELL_TAIL + 1] - coff[_C_CELL_HEAD]
        for k in range(cnt[c]):
            cell += 2 + _xylen(cells[c, k, 0], cells[c, k, 1])
        body += _ldsize(cell)
    la, lb = coff[_C_LABEL + look], coff[_C_LABEL + look + 1]
    label = 0
    if kind == 0:
        label = _pose_size(x, y + lift, ident) + lb - la + v2 - v1
        body += _ldsize(label)
    p = _ld_head(out, p, 2, body)
    p = _copy(out, p, head, 0, nh)
    p = _copy(out, p, var, v0, v1)  # id (and metadata)
    p = _ld_head(out, p, 9, sphere)
    p = _pose(out, p, x, y, const, coff)
    p = _copy(out, p, const, sa, sb)
    p = _ld_head(out, p, 11, trail)
    p = _copy(out, p, const, ha, hb)
    p = _copy(out, p, tb[s], bs, be)
    p = _copy(out, p, const, ta, tz)
    if cell:
        p = _ld_head(out, p, 11, cell)
        p = _copy(out, p, const, coff[_C_CELL_HEAD], coff[_C_CELL_HEAD + 1])
        for k in range(cnt[c]):
            p = _point(out, p, cells[c, k, 0], cells[c, k, 1])
        p = _copy(out, p, const, coff[_C_CELL_TAIL], coff[_C_CELL_TAIL + 1])
    if kind == 0:
        p = _ld_head(out, p, 13, label)
        p = _pose(out, p, x, y + lift, const, coff)
        p = _copy(out, p, const, la, lb)
        p = _copy(out, p, var, v1, v2)  # the text field
    return p


@njit(cache=True)
def _write(out, head, const, coff, var, ent, rob, intr, cells, cnt, lift, tb, tt, tn, tc,
           need, t_s, trail_s, update):  # pragma: no cover - compiled
    """The SceneUpdate of one sample into ``out``: the domain, then each entity of ``ent``.

    With ``update``, first each entity's trail takes its position (at ``t_s``) and drops the
    points older than ``trail_s`` (trail ``s``: its encoded points are ``tb[s, start:end]``,
    their times and sizes ``tt[s]`` and ``tn[s]``, the places in ``tc[s]``). Returns the
    bytes written; -1 when a trail has no room (nothing changed: grow ``tb``, ``tt``, ``tn``
    and call again); or -n when ``out`` is shorter than the n bytes it may need (the trails
    updated: call again, without ``update``, with a longer ``out``)."""
    if update and not _take_points(ent, rob, intr, tb, tt, tn, tc, need, t_s, trail_s):
        return _GROW
    # The bound: every entity's parts, with room for its fields' keys and lengths.
    nh = head.shape[0]
    bound = 16 + nh + coff[_C_DOMAIN + 1] - coff[_C_DOMAIN] + var.shape[0]
    for e in range(ent.shape[0]):
        c = ent[e, _E_CELL]
        bound += 160 + nh + const.shape[0] + tc[ent[e, _E_SLOT], _T_END]
        bound += -tc[ent[e, _E_SLOT], _T_START] + (0 if c < 0 else _POINT_MAX * cnt[c])
    if bound > out.shape[0]:
        return -bound
    p = _ld_head(out, 0, 2, nh + coff[_C_DOMAIN + 1] - coff[_C_DOMAIN])  # the domain's entity
    p = _copy(out, p, head, 0, nh)
    p = _copy(out, p, const, coff[_C_DOMAIN], coff[_C_DOMAIN + 1])
    for e in range(ent.shape[0]):
        p = _entity(out, p, e, head, const, coff, var, ent, rob, intr, cells, cnt, lift, tb, tc)
    return p


class SceneWriter:
    """The scene of each sample over Q (``domain``, CCW, m), as SceneUpdate bytes.

    Keeps each robot's and intruder's trail (the last ``trail_s`` seconds of positions, each
    encoded once). Colours: RGBA tuples; ``frame_id``: the entities' frame."""

    def __init__(self, domain: np.ndarray, trail_s: float, frame_id: str, robot_rgba, intruder_rgba,
                 cell_rgba, domain_rgba, fault_rgba) -> None:  # fmt: skip
        # here: the CLI imports this module at start-up
        from .coverage import COINCIDENT_TOL, _cells_kernel, _domain

        self._cells = _cells_kernel
        self._tol = COINCIDENT_TOL
        self.domain = np.asarray(domain, dtype=float)
        self._dom = _domain(self.domain)
        self.trail_s = float(trail_s)
        self._frame = _str(2, frame_id)
        span = float((self.domain.max(axis=0) - self.domain.min(axis=0)).max())
        self.size = 0.03 * span
        self._lift = 1.2 * self.size
        # The constant parts, encoded once. A sphere: after its pose, size then colour.
        size = _ld(2, vec3(self.size, self.size, self.size))
        sphere = [size + _ld(3, colour(c)) for c in (robot_rgba, fault_rgba, intruder_rgba)]
        # A label's fields after its pose: billboard, font size 14, scale-invariant, colour.
        label = [_uint(2, 1) + _dbl(3, 14.0) + _uint(4, 1) + _ld(5, colour(c))
                 for c in (robot_rgba, fault_rgba)]  # fmt: skip
        # Lines: type and thickness before their points, colour after.
        trail_head = [_uint(1, LINE_STRIP) + _dbl(3, 0.01)] * 2
        trail_tail = [_ld(6, colour((*c[:3], 0.7))) for c in (robot_rgba, intruder_rgba)]
        cell = [_uint(1, LINE_LOOP) + _dbl(3, 0.015), _ld(6, colour(cell_rgba))]
        closed = np.vstack([self.domain, self.domain[:1]])
        dom = _str(3, "domain") + _ld(11, line(LINE_STRIP, 0.02, points(5, closed),
                                               colour(domain_rgba)))  # fmt: skip
        parts = [dom, _IDENTITY, *sphere, *label, *trail_head, *trail_tail, *cell]
        assert len(parts) == _C_N
        self._const = np.frombuffer(b"".join(parts), dtype=np.uint8)
        self._coff = np.cumsum([0, *map(len, parts)]).astype(np.int64)
        self._ids: dict[tuple[str, int], bytes] = {}  # entity id fields
        self._keys: dict[str, bytes] = {}  # metadata keys
        self._texts: dict[str, bytes] = {}  # label text fields
        self._slots: dict[tuple[str, int], int] = {}  # entity -> its trail's row
        self._robot: dict[int, tuple[bytes, int]] = {}  # sysid -> (id field, trail's row)
        self._intruder: dict[int, tuple[bytes, int]] = {}  # row -> (id field, trail's row)
        self._tb = np.zeros((0, 2048), dtype=np.uint8)
        self._tt = np.zeros((0, 128), dtype=np.float64)
        self._tn = np.zeros((0, 128), dtype=np.int64)
        self._tc = np.zeros((0, 4), dtype=np.int64)
        self._need = np.zeros(0, dtype=np.int64)
        self._grow(16, 2048, 128)
        self._out = np.zeros(1 << 16, dtype=np.uint8)
        self._no_cells = (np.zeros((0, 1, 2)), np.zeros(0, dtype=np.int64))
        # load the compiled kernels now, not mid-run (a scene of no entities changes nothing)
        self._cells(np.zeros((1, 2)), self._dom, self._tol)
        self._call(b"", np.zeros((0, 7), dtype=np.int64), b"", np.zeros((0, 2)), np.zeros((0, 2)),
                   self._no_cells, 0.0)  # fmt: skip

    def _grow(self, slots: int, nb: int, npts: int) -> None:
        """Room for ``slots`` trails of ``nb`` bytes and ``npts`` points each (kept as they are)."""
        s0 = self._tc.shape[0]
        tb = np.zeros((slots, nb), dtype=np.uint8)
        tt = np.zeros((slots, npts), dtype=np.float64)
        tn = np.zeros((slots, npts), dtype=np.int64)
        tc = np.zeros((slots, 4), dtype=np.int64)
        for s in range(s0):  # each trail to the front of its new row
            bs, be, ps, pe = self._tc[s].tolist()
            tb[s, : be - bs] = self._tb[s, bs:be]
            tt[s, : pe - ps] = self._tt[s, ps:pe]
            tn[s, : pe - ps] = self._tn[s, ps:pe]
            tc[s] = (0, be - bs, 0, pe - ps)
        self._tb, self._tt, self._tn, self._tc = tb, tt, tn, tc
        self._need = np.zeros(slots, dtype=np.int64)

    def _slot(self, key: tuple[str, int]) -> int:
        s = self._slots.get(key)
        if s is None:
            s = self._slots[key] = len(self._slots)
            if s >= self._tc.shape[0]:
                self._grow(2 * self._tc.shape[0], self._tb.shape[1], self._tt.shape[1])
        return s

    def _id(self, kind: str, n: int) -> bytes:
        b = self._ids.get((kind, n))
        if b is None:
            b = self._ids[kind, n] = _str(3, f"{kind}/{n}")
        return b

    def _text(self, text: str) -> bytes:
        b = self._texts.get(text)
        if b is None:
            if len(self._texts) > 4096:  # texts of labels: a few per robot; never unbounded
                self._texts.clear()
            b = self._texts[text] = _str(6, text)
        return b

    def pair(self, key: str, value: str) -> bytes:
        """One KeyValuePair of SceneEntity.metadata (tag 6)."""
        kb = self._keys.get(key)
        if kb is None:
            kb = self._keys[key] = _str(1, key)
        vb = value.encode()
        n = len(vb)
        if 0 < n and len(kb) + n < 0x7E:  # one-byte lengths: key, size, key field, value
            return b"\x32" + _BYTE[len(kb) + 2 + n] + kb + b"\x12" + _BYTE[n] + vb
        return _ld(6, kb + _str(2, value))

    def meta(self, pairs: list[tuple[str, str]]) -> bytes:
        """SceneEntity.metadata: the KeyValuePairs (tag 6) of (key, value) pairs."""
        return b"".join([self.pair(k, v) for k, v in pairs])

    def _call(self, head: bytes, ent: np.ndarray, var: bytes, rob: np.ndarray, intr: np.ndarray,
              cells: tuple[np.ndarray, np.ndarray], t_s: float) -> bytes:  # fmt: skip
        h = np.frombuffer(head, dtype=np.uint8)
        v = np.frombuffer(var, dtype=np.uint8)
        update = True
        while True:
            n = _write(self._out, h, self._const, self._coff, v, ent, rob, intr, cells[0],
                       cells[1], self._lift, self._tb, self._tt, self._tn, self._tc, self._need,
                       t_s, self.trail_s, update)  # fmt: skip
            if n >= 0:
                return self._out[:n].tobytes()
            if n == _GROW:
                self._grow(self._tc.shape[0], 2 * self._tb.shape[1], 2 * self._tt.shape[1])
            else:
                update = False  # the trails took their points
                self._out = np.zeros(max(2 * self._out.shape[0], -n), dtype=np.uint8)

    def update(self, t_us: int, robots: np.ndarray, intruders: np.ndarray, robot_ids: list[int],
               labels, faulty: dict[int, list[str]] | None = None) -> bytes:  # fmt: skip
        """The SceneUpdate at tlog time ``t_us``: every entity, replaced whole (so seeking works).

        ``robots`` (N, 2), rows of NaN not drawn; ``robot_ids`` their sysids; ``labels(sysid)``
        gives a robot's label text and metadata: (key, value) pairs, or their bytes
        (:meth:`meta`). ``faulty``: sysid -> kinds of the faults it is under (drawn grey, the
        kinds in the label)."""
        head = _ld(1, timestamp(t_us)) + self._frame  # every entity's timestamp and frame
        rob = np.ascontiguousarray(robots, dtype=float).reshape(-1, 2)
        ok = np.isfinite(rob).all(axis=1)
        cells = self._cells(rob[ok], self._dom, self._tol) if ok.any() else self._no_cells
        cell_row = (np.cumsum(ok) - 1).tolist()
        var: list[bytes] = []
        ent: list[int] = []  # the rows of ent, one after the other
        end = 0
        robot, texts = self._robot, self._texts
        for i, (sysid, good) in enumerate(zip(robot_ids, ok.tolist())):
            if not good:
                continue
            text, meta = labels(sysid)
            if type(meta) is not bytes:
                meta = self.meta(meta)
            look = 0
            kinds = faulty.get(sysid) if faulty else None
            if kinds:
                look = 1
                text = f"{text} [{' '.join(kinds)}]"
                meta += self.pair("faults", " ".join(kinds))
            r = robot.get(sysid)
            if r is None:
                r = robot[sysid] = (self._id("robot", sysid), self._slot(("robot", sysid)))
            txt = texts.get(text) or self._text(text)
            pre = end + len(r[0]) + len(meta)
            end = pre + len(txt)
            ent += (0, look, i, r[1], cell_row[i], pre, end)
            var += (r[0], meta, txt)
        intr = np.ascontiguousarray(intruders, dtype=float).reshape(-1, 2)
        for j, good in enumerate(np.isfinite(intr).all(axis=1).tolist()):
            if not good:
                continue
            r = self._intruder.get(j)
            if r is None:
                key = ("intruder", j + 1)
                r = self._intruder[j] = (self._id(*key), self._slot(key))
            end += len(r[0])
            ent += (1, 2, j, r[1], -1, end, end)
            var.append(r[0])
        e = np.array(ent, dtype=np.int64).reshape(-1, 7)
        return self._call(head, e, b"".join(var), rob, intr, cells, t_us * 1e-6)
