"""The compiled transmit path against pymavlink: the same bytes for any field values.

Each encoder is held to pymavlink 2.4.50's own packing (``MAVLink.*_send`` of the
generated dialect) for random values: every float32 bit pattern (zeros that get
trimmed, NaNs, infinities, denormals), integers over their whole field range,
random sequence numbers, system and component ids, and buffer offsets.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

import firmware
from firmware import txframe as T
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import FrameReader, endpoint

F32_BITS = st.one_of(
    st.integers(0, 2**32 - 1),  # any bit pattern: NaNs with payloads, signalling NaNs, denormals
    st.sampled_from(
        [0, 0x80000000, 0x7F800000, 0xFF800000, 0x7FC00000, 0x7F800001, 0x7F7FFFFF, 0x00000001]
    ),
)


def f32(bits: int) -> np.float32:
    return np.array([bits], dtype=np.uint32).view(np.float32)[0]


def u(n: int) -> st.SearchStrategy[int]:
    return st.one_of(st.integers(0, 2 ** (8 * n) - 1), st.sampled_from([0, 2 ** (8 * n) - 1]))


def i(n: int) -> st.SearchStrategy[int]:
    lo, hi = -(2 ** (8 * n - 1)), 2 ** (8 * n - 1) - 1
    return st.one_of(st.integers(lo, hi), st.sampled_from([0, lo, hi, -1]))


@njit(cache=False)
def lpn_from(buf, off, seqs, slot, sysid, compid, t, v):
    """A kernel's call: the float32 fields read from an array inside compiled code (a signalling
    NaN stays signalling there; at the Python boundary numba quiets it)."""
    return T.put_local_position_ned(
        buf, off, seqs, slot, sysid, compid, t, v[0], v[1], v[2], v[3], v[4], v[5]
    )


@njit(cache=False)
def cov_from(buf, off, seqs, slot, sysid, compid, t, v, rej, a, b, c, d, e):
    return T.put_coverage_state(
        buf,
        off,
        seqs,
        slot,
        sysid,
        compid,
        t,
        v[0],
        v[1],
        v[2],
        v[3],
        v[4],
        v[5],
        v[6],
        v[7],
        v[8],
        v[9],
        rej,
        a,
        b,
        c,
        d,
        e,
    )


IDS = st.tuples(u(1), u(1), u(1), st.integers(0, 40))  # seq, sysid, compid, offset


def pymavlink_frame(seq: int, sysid: int, compid: int, send: str, *values) -> bytes:
    out: list[bytes] = []
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.file = type("Sink", (), {"write": staticmethod(out.append)})()
    mav.seq = seq
    getattr(mav, send)(*values)
    assert len(out) == 1
    return bytes(out[0])


def compiled_frame(ids: tuple[int, int, int, int], put, *values) -> bytes:
    seq, sysid, compid, off = ids
    buf = np.full(off + T.FRAME_MAX + 8, 0xA5, dtype=np.uint8)
    seqs = np.array([7, seq, 9], dtype=np.uint8)
    end = put(buf, off, seqs, 1, sysid, compid, *values)
    assert end > off
    # the sequence number advanced in its slot only; nothing before the offset or past the
    # untrimmed frame was touched
    assert seqs.tolist() == [7, (seq + 1) % 256, 9]
    assert (buf[:off] == 0xA5).all() and (buf[off + T.FRAME_MAX :] == 0xA5).all()
    return buf[off:end].tobytes()


@settings(max_examples=400, deadline=None)
@given(ids=IDS, t=u(4), f=st.lists(F32_BITS, min_size=6, max_size=6))
def test_local_position_ned_is_pymavlinks_frame(ids, t, f):
    # Given any time, any six float32 values and any header ids
    v = [f32(b) for b in f]
    # When both encode LOCAL_POSITION_NED, Then the bytes are the same
    ref = pymavlink_frame(*ids[:3], "local_position_ned_send", t, *map(float, v))
    assert compiled_frame(ids, T.put_local_position_ned, t, *v) == ref
    assert (
        compiled_frame(ids, lpn_from, t, np.array(v, dtype=np.float32)) == ref
    )  # ...from a kernel


@settings(max_examples=400, deadline=None)
@given(
    ids=IDS,
    t=u(4),
    ll=st.lists(i(4), min_size=4, max_size=4),
    vel=st.lists(i(2), min_size=3, max_size=3),
    hdg=u(2),
)
def test_global_position_int_is_pymavlinks_frame(ids, t, ll, vel, hdg):
    # Given any integers in the wire ranges (negative latitudes, altitudes and speeds included)
    ref = pymavlink_frame(*ids[:3], "global_position_int_send", t, *ll, *vel, hdg)
    # Then the compiled frame is pymavlink's
    assert compiled_frame(ids, T.put_global_position_int, t, *ll, *vel, hdg) == ref


@settings(max_examples=400, deadline=None)
@given(
    ids=IDS,
    t=u(4),
    f=st.lists(F32_BITS, min_size=10, max_size=10),
    rej=u(2),
    small=st.lists(u(1), min_size=5, max_size=5),
)
def test_coverage_state_is_pymavlinks_frame(ids, t, f, rej, small):
    # Given any COVERAGE_STATE: a trailing flight_state of 0 (and more zeros) gets trimmed
    v = [f32(b) for b in f]
    ref = pymavlink_frame(*ids[:3], "coverage_state_send", t, *map(float, v), rej, *small)
    assert compiled_frame(ids, T.put_coverage_state, t, *v, rej, *small) == ref
    assert compiled_frame(ids, cov_from, t, np.array(v, dtype=np.float32), rej, *small) == ref


@settings(max_examples=300, deadline=None)
@given(ids=IDS, small=st.lists(u(1), min_size=3, max_size=3), custom=u(4), status=u(1))
def test_heartbeat_is_pymavlinks_frame(ids, small, custom, status):
    ref = pymavlink_frame(*ids[:3], "heartbeat_send", *small, custom, status)
    assert compiled_frame(ids, T.put_heartbeat, *small, custom, status) == ref


@settings(max_examples=300, deadline=None)
@given(ids=IDS, t=st.lists(u(4), min_size=2, max_size=2), c=st.lists(u(2), min_size=4, max_size=4))
def test_coverage_timing_is_pymavlinks_frame(ids, t, c):
    # Given any time, tick count and counters (zeros at the end get trimmed)
    ref = pymavlink_frame(*ids[:3], "coverage_timing_send", *t, *c)
    # Then the compiled frame is pymavlink's
    assert compiled_frame(ids, T.put_coverage_timing, *t, *c) == ref


def test_an_all_zero_payload_keeps_one_byte():
    # Given a HEARTBEAT whose fields are all zero but the protocol's version byte, and an
    # LOCAL_POSITION_NED whose payload is all zero
    z = np.float32(0.0)
    ids = (255, 1, 1, 0)
    hb = compiled_frame(ids, T.put_heartbeat, 0, 0, 0, 0, 0)
    lpn = compiled_frame(ids, T.put_local_position_ned, 0, z, z, z, z, z, z)
    # Then the heartbeat keeps up to its version byte and the position frame one zero byte
    assert hb == pymavlink_frame(255, 1, 1, "heartbeat_send", 0, 0, 0, 0, 0) and hb[1] == T.HB_SIZE
    assert lpn == pymavlink_frame(
        255, 1, 1, "local_position_ned_send", 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    )
    assert lpn[1] == 1 and len(lpn) == 13


def test_a_frame_that_does_not_fit_is_not_written_and_takes_no_sequence_number():
    # Given a buffer one byte short of an untrimmed COVERAGE_STATE at offset 5
    z = np.float32(0.0)
    args = (3, 25, 1, z, z, z, z, z, z, z, z, z, z, 0, 0, 0, 0, 0, 0)
    buf = np.full(5 + T.HEADER_LEN + T.COV_SIZE + T.CRC_LEN - 1, 0xA5, dtype=np.uint8)
    seqs = np.array([41], dtype=np.uint8)
    # When it is encoded there, or at a negative offset (a failed call before it in a chain)
    assert T.put_coverage_state(buf, 5, seqs, 0, *args) == -1
    assert T.put_coverage_state(np.zeros(200, np.uint8), -1, seqs, 0, *args) == -1
    # Then nothing is written and the sequence number is not used
    assert (buf == 0xA5).all() and seqs[0] == 41
    # ...while one byte more is enough
    assert T.put_coverage_state(np.zeros(len(buf) + 1, np.uint8), 5, seqs.copy(), 0, *args) > 5
    # ...and the next frame chains on the returned offset
    buf = np.zeros(len(buf) + 1 + T.FRAME_MAX, dtype=np.uint8)
    end = T.put_coverage_state(buf, 5, seqs, 0, *args)
    end2 = T.put_heartbeat(buf, end, seqs, 0, 3, 25, 0, 0, 0, 0, 0)
    frames = FrameReader(wanted=(T.COV_ID, T.HB_ID)).feed(buf[5:end2].tobytes())
    assert [(f.msgid, f.seq) for f in frames] == [(T.COV_ID, 41), (T.HB_ID, 42)]


def test_compiled_and_pymavlink_frames_of_one_endpoint_form_one_sequence():
    # Given a robot's endpoint and its coverage component's sharing one seq array with the
    # compiled encoders
    sent: list[bytes] = []
    seqs = np.zeros(2, dtype=np.uint8)
    mav = endpoint(4, 1, sent.append, seqs, 0)
    cmav = endpoint(4, 25, sent.append, seqs, 1)
    buf = np.zeros(T.FRAME_MAX, dtype=np.uint8)
    z = np.float32(1.25)
    rng = np.random.default_rng(3)
    # When 600 frames go out, each from pymavlink (PARAM_VALUE, STATUSTEXT, COMMAND_ACK,
    # COVERAGE_TIMING) or compiled, at random
    for k in range(600):
        which = int(rng.integers(0, 6))
        if which == 0:
            mav.param_value_send(b"COM_POS_HZ", 20.0, mavlink.MAV_PARAM_TYPE_REAL32, 40, k % 40)
        elif which == 1:
            mav.statustext_send(mavlink.MAV_SEVERITY_INFO, b"hello")
        elif which == 2:
            mav.command_ack_send(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_ACCEPTED)
        elif which == 3:
            cmav.coverage_timing_send(k, k, 0, 0, 0, k)
        elif which == 4:
            sent.append(
                buf[
                    : T.put_local_position_ned(buf, 0, seqs, 0, 4, 1, k, z, z, z, z, z, z)
                ].tobytes()
            )
        else:
            end = T.put_coverage_state(
                buf, 0, seqs, 1, 4, 25, k, z, z, z, z, z, z, z, z, z, z, 0, 1, 2, 3, 0, 0
            )
            sent.append(buf[:end].tobytes())
    # Then every frame checks, and each component's sequence numbers run on without a gap
    reader = FrameReader(datagram=True)
    frames = [f for fr in sent for f in reader.feed(fr)]
    assert len(frames) == 600 and reader.frames_bad == 0
    for comp in (1, 25):
        seq = [f.seq for f in frames if f.compid == comp]
        assert len(seq) > 200
        assert seq == [k % 256 for k in range(len(seq))], comp
    assert seqs.tolist() == [mav.seq, cmav.seq]


def test_a_changed_dialect_layout_fails_at_import_time():
    # Given the encoder's expectation of LOCAL_POSITION_NED checked against other layouts
    lpn = "time_boot_ms=I x=f y=f z=f vx=f vy=f vz=f"
    assert T._layout(mavlink.MAVLink_local_position_ned_message, lpn)["x"] == 4
    # Then a retyped field or a different set of fields is refused
    with pytest.raises(ImportError, match="is 'f', the encoder writes 'i'"):
        T._layout(mavlink.MAVLink_local_position_ned_message, lpn.replace("x=f", "x=i"))
    with pytest.raises(ImportError, match="fields changed"):
        T._layout(mavlink.MAVLink_global_position_int_message, lpn)


# ------------------------------------------------------------------ float32
@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="needs compiled kernels")
def test_no_float64_in_the_encoders():
    from tests.firmware.test_properties import float64_leaks

    # Given every encoder compiled for float32 field values, as the node calls them
    z = np.float32(0.5)
    buf = np.zeros(T.FRAME_MAX, dtype=np.uint8)
    seqs = np.zeros(1, dtype=np.uint8)
    T.put_local_position_ned(buf, 0, seqs, 0, 1, 1, 1, z, z, z, z, z, z)
    T.put_coverage_state(buf, 0, seqs, 0, 1, 25, 1, z, z, z, z, z, z, z, z, z, z, 1, 1, 1, 1, 1, 1)
    T.put_global_position_int(buf, 0, seqs, 0, 1, 1, 1, 2, 3, 4, 5, 6, 7, 8, 9)
    T.put_heartbeat(buf, 0, seqs, 0, 1, 1, 2, 3, 4, 5, 6)
    # Then no variable of any of them (or what they call) is float64
    top = [
        T.put_local_position_ned,
        T.put_coverage_state,
        T.put_global_position_int,
        T.put_heartbeat,
    ]
    leaks = [leak for k in top for leak in float64_leaks(k)]
    # (a fresh compile of the four types the helpers they call, which a cached build links)
    helpers = [T._f32, T._int, T._close, T._room]
    assert all(k.signatures for k in helpers)
    assert leaks + [leak for k in helpers for leak in float64_leaks(k)] == []


# ---------------------------------------------------------- allocation-free
_ALLOC_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from numba import njit
    from numba.core.runtime import rtsys
    sys.path.insert(0, {root!r})
    from firmware import txframe as T

    @njit(cache=False)
    def allocating_put(buf, off, seqs, slot, sysid, compid, t, x):  # the negative control
        tmp = np.zeros(4, dtype=np.uint8)  # a scratch array per frame
        tmp[0] = t
        buf[off] = tmp[0]
        return T.put_local_position_ned(buf, off, seqs, slot, sysid, compid, t, x, x, x, x, x, x)

    @njit(cache=False)
    def each(n, which, buf, seqs, x):
        o = 0
        for k in range(n):
            o = 0
            if which == 0:
                o = T.put_local_position_ned(buf, o, seqs, 0, 3, 1, k, x, x, x, x, x, x)
            elif which == 1:
                o = T.put_global_position_int(buf, o, seqs, 0, 3, 1, k, -k, k, -k, k, -1, 1, -1, 9)
            elif which == 2:
                o = T.put_coverage_state(buf, o, seqs, 1, 3, 25, k, x, x, x, x, x, x, x, x, x, x,
                                         k, 2, 8, 6, 1, 0)
            elif which == 3:
                o = T.put_heartbeat(buf, o, seqs, 0, 3, 1, 10, 8, 0, 1, 4)
            elif which == 4:
                o = T.put_coverage_timing(buf, o, seqs, 1, 3, 25, k, k, 0, 0, 3, k)
            else:
                o = allocating_put(buf, o, seqs, 0, 3, 1, k, x)
        return o

    def allocs(*args):
        s0 = rtsys.get_allocation_stats()
        each(*args)
        return rtsys.get_allocation_stats().alloc - s0.alloc

    buf = np.zeros(4 * T.FRAME_MAX, dtype=np.uint8)
    seqs = np.zeros(2, dtype=np.uint8)
    x = np.float32(1.5)
    res = {{}}
    for which, name in enumerate(["lpn", "gpi", "cov", "hb", "tim", "negative_control"]):
        each(1, which, buf, seqs, x)  # compiled and warm
        # (1000 frames) - (1 frame): the call boundary's own bookkeeping cancels out
        res[name] = allocs(1000, which, buf, seqs, x) - allocs(1, which, buf, seqs, x)
    print(json.dumps(res))
    """
)


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="needs compiled kernels")
def test_the_encoders_allocate_nothing():
    # Given the encoders called 1000 times from a compiled loop, numba's allocation counters on
    root = str(firmware.__path__[0]).rsplit(os.sep, 1)[0]
    env = dict(os.environ, NUMBA_NRT_STATS="1")
    p = subprocess.run(
        [sys.executable, "-c", _ALLOC_SCRIPT.format(root=root)],
        check=False,
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    # Then the counters see an encoder that allocates a scratch array per frame...
    assert res["negative_control"] >= 999
    # ...and not one allocation by any of the five
    assert {k: res[k] for k in ("lpn", "gpi", "cov", "hb", "tim")} == {
        "lpn": 0,
        "gpi": 0,
        "cov": 0,
        "hb": 0,
        "tim": 0,
    }


# ---------------------------------------------------------- without the JIT
_NOJIT_SCRIPT = textwrap.dedent(
    """
    import sys
    import numpy as np
    sys.path.insert(0, {root!r})
    from tests.firmware import test_txframe as t
    from firmware import txframe as T
    assert not hasattr(T.put_heartbeat, "signatures"), "the JIT is on"
    rng = np.random.default_rng(11)
    n = 0
    for _ in range(200):
        ids = tuple(int(v) for v in rng.integers(0, 256, 3)) + (int(rng.integers(0, 40)),)
        f = [t.f32(int(b)) for b in rng.integers(0, 2**32, 10, dtype=np.uint64)]
        k = int(rng.integers(0, 11))
        f[k:] = [np.float32(0.0)] * (10 - k)  # trailing zeros, trimmed off the wire
        tm = int(rng.integers(0, 2**32))
        ints = [int(v) for v in rng.integers(-2**31, 2**31, 4)]
        vel = [int(v) for v in rng.integers(-2**15, 2**15, 3)]
        small = [int(v) for v in rng.integers(0, 256, 5)]
        cases = [
            ("local_position_ned_send", T.put_local_position_ned, [tm, *f[:6]]),
            ("global_position_int_send", T.put_global_position_int, [tm, *ints, *vel, 65535]),
            ("coverage_state_send", T.put_coverage_state, [tm, *f, 65535, *small[:4], 0]),
            ("heartbeat_send", T.put_heartbeat, [*small[:3], tm, small[3]]),
            ("coverage_timing_send", T.put_coverage_timing, [tm, ints[0] % 2**32, vel[0] % 2**16, vel[1] % 2**16, 0, 0]),
        ]
        for send, put, vals in cases:
            py = [float(v) if isinstance(v, np.float32) else v for v in vals]
            assert t.compiled_frame(ids, put, *vals) == t.pymavlink_frame(*ids[:3], send, *py), send
            n += 1
    print(n)
    """
)


def test_the_encoders_give_pymavlinks_bytes_without_the_jit():
    # Given the encoders run as plain Python (NUMBA_DISABLE_JIT=1)
    root = str(firmware.__path__[0]).rsplit(os.sep, 1)[0]
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    p = subprocess.run(
        [sys.executable, "-c", _NOJIT_SCRIPT.format(root=root)],
        check=False,
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    # Then 1000 random frames are pymavlink's, byte for byte
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip().splitlines()[-1] == "1000"
