"""The firmware's onboard-code properties: float32, allocation-free, deterministic.

Each property has a checker, and each checker is shown to fail on a kernel
that breaks the property, so a passing test means something.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numba
import numpy as np
import pytest
from numba import njit, types

import firmware
from firmware import control, state, telemetry
from firmware.batch import TxBuffer, tick_batch
from firmware.control import MODE_NAMES
from firmware.node import FirmwareNode, Mission
from firmware.params import PARAMS, param_index

SQUARE = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
R9 = np.array([(-2.2, 0.8), (-2.0, -0.4), (-2.0, -1.2), (-0.9, 0.1), (0.0, 1.0),
               (1.1, 0.9), (1.1, 0.1), (1.0, -0.5), (1.0, -1.0)])  # fmt: skip
I3 = np.array([(1.1, 0.0), (-1.0, 0.0), (0.0, 1.0)])
# Kernels at the sensor edge that convert caller input (any dtype) into float32 buffers.
EDGE_KERNELS = {"copy_points"}


def controllers() -> list[str]:
    return list(MODE_NAMES[: int(PARAMS[param_index("CTL_MODE")].hi) + 1])


def drive(node: FirmwareNode, steps: int, t0: int = 0, robot: int = 3) -> None:
    """Given a robot of 9R3I with its eight neighbours heard, run ``steps`` control ticks."""
    for k in range(steps):
        t = t0 + k * node.period_us
        for j, (x, y) in enumerate(R9):
            if j != robot:
                node.hear_position(t, j + 1, float(x), float(y))
                node.hear_centroid(t, j + 1, float(x), float(y))
        node.set_position(t, float(R9[robot, 0]) + 1e-4 * k, float(R9[robot, 1]))
        node.set_detections(t, I3 + 1e-3 * k)
        node.control_now(t)


def make_node(controller: str, out=None, robot: int = 3) -> FirmwareNode:
    return FirmwareNode(robot + 1, Mission(SQUARE), out or (lambda b: None),
                        {"CTL_MODE": MODE_NAMES.index(controller)})  # fmt: skip


def batch_args(node: FirmwareNode, t: int, tick: int) -> tuple:
    """firmware.batch.tick_batch's arguments for ``node`` as a batch of one, at its own position
    and with its three detections, and its transmit buffer."""
    tx = TxBuffer(1)
    return (node.records, np.zeros(1, dtype=np.int64), t, tick, node.z[None].copy(), np.ones(1, dtype=np.bool_),
            node.intr[:3][None].copy(), 3, np.float32(1e5), np.zeros((1, 2), dtype=np.float32), tx.buf, tx.ends, tx.first,
            tx.act)  # fmt: skip


# ------------------------------------------------------------------ float32
def _is_float64(ty) -> bool:
    if ty in (types.float64, types.complex128):
        return True
    if isinstance(ty, types.Array):
        return ty.dtype in (types.float64, types.complex128)
    if isinstance(ty, (types.UniTuple, types.Tuple)):
        return any(_is_float64(t) for t in ty.types)
    return False


def float64_leaks(dispatcher) -> list[str]:
    """Variables typed float64 in any compiled signature of ``dispatcher``."""
    leaks = []
    for sig in dispatcher.signatures:
        fresh = njit(cache=False)(dispatcher.py_func)
        fresh.compile(sig)
        typemap = fresh.overloads[sig].type_annotation.typemap
        leaks += [f"{dispatcher.__name__}.{v}: {t}" for v, t in typemap.items() if _is_float64(t)]
    return leaks


def firmware_kernels() -> list:
    import importlib
    import pkgutil

    found = {}
    for mod in pkgutil.iter_modules(firmware.__path__):
        m = importlib.import_module(f"firmware.{mod.name}")
        for obj in vars(m).values():
            if isinstance(obj, numba.core.registry.CPUDispatcher) and obj.__name__ not in EDGE_KERNELS:
                found[obj.__name__] = obj
    return [found[k] for k in sorted(found)]


def test_float32_checker_catches_a_float64_literal():
    # Given a kernel that multiplies a float32 by a Python float literal (numba makes that float64)
    @njit(cache=False)
    def leaky(a):
        a[0] = a[0] * 0.5
        return a[0]

    leaky(np.ones(1, dtype=np.float32))
    # Then the checker reports it
    assert float64_leaks(leaky)


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="needs compiled kernels")
def test_no_float64_in_the_control_step():
    # Given every controller run for some steps, and a batched tick of each on a tick where
    # every hot stream is due (so every kernel has its signatures)
    for c in controllers():
        node = make_node(c)
        drive(node, 20)
        tick_batch(*batch_args(node, 20 * node.period_us, 0))
    kernels = firmware_kernels()
    assert any(k.__name__ == "control_step" for k in kernels)
    # Fresh compiles type every nested call, which gives nested kernels (linked from the
    # cache otherwise) their signatures: check until no new kernel turns up.
    checked: set[str] = set()
    leaks: list[str] = []
    while True:
        todo = [k for k in kernels if k.signatures and k.__name__ not in checked]
        if not todo:
            break
        for k in todo:
            checked.add(k.__name__)
            leaks += float64_leaks(k)
    assert {"control_step", "voronoi_cell", "clip_halfplane", "cell_moments", "lloyd_law", "tick_batch",
            "tx_streams", *telemetry.FLOAT64_KERNELS} <= checked  # fmt: skip
    # Then no variable of any firmware kernel is float64, but in the geodetic conversion of
    # GLOBAL_POSITION_INT, float64 by design (docs/telemetry.md), which does use it
    exempt = [v for v in leaks if v.split(".")[0] in telemetry.FLOAT64_KERNELS]
    assert {v.split(".")[0] for v in exempt} == set(telemetry.FLOAT64_KERNELS)
    assert [v for v in leaks if v not in exempt] == []


def float_fields_not_float32(dtype: np.dtype, prefix: str = "") -> list[str]:
    """Fields of a structured dtype (nested included) that are floating point but not float32."""
    bad = []
    for name, (ft, _) in dtype.fields.items():
        base = ft.base
        if base.fields is not None:
            bad += float_fields_not_float32(base, prefix + name + ".")
        elif base.kind == "f" and base != np.float32:
            bad.append(prefix + name)
    return bad


def test_float32_field_checker_catches_a_float64_field():
    # Given a record with one float64 field nested in a float32 one
    inner = np.dtype([("a", np.float32), ("b", np.float64, (2,))])
    # Then the checker names it
    assert float_fields_not_float32(np.dtype([("c", inner), ("d", np.float32)])) == ["c.b"]


def test_control_buffers_are_float32():
    # Given a node: every float field of its state record (configuration, outputs, law state,
    # buffers) is float32, and the node's arrays are views of the record
    n = make_node("lloyd")
    # (but the geodetic origin of GLOBAL_POSITION_INT, float64 by design, docs/telemetry.md;
    # outside the part the laws take)
    assert float_fields_not_float32(n.records.dtype) == list(state.FLOAT64_FIELDS) == ["geo"]
    assert float_fields_not_float32(state.CTL) == []
    for name in ("z", "intr", "intr_v", "nbr_xy", "nbr_cen", "cell", "scratch", "setpoint", "out"):
        assert getattr(n, name).dtype == np.float32, name
        assert np.shares_memory(getattr(n, name), n.records), name


# ---------------------------------------------------------- allocation-free
_ALLOC_SCRIPT = textwrap.dedent(
    """
    import json, sys, tracemalloc
    import numpy as np
    from numba import njit
    from numba.core.runtime import rtsys
    sys.path.insert(0, {root!r})
    from firmware.batch import tick_batch
    from firmware.control import control_task
    from tests.firmware.test_properties import batch_args, drive, make_node

    @njit(cache=False)
    def allocating(a):  # the negative control: a new array per call
        b = np.empty_like(a)
        b[:] = a
        return b[0]

    @njit(cache=False)
    def negative_loop(n, a):
        s = a[0]
        for _ in range(n):
            s += allocating(a)
        return s

    @njit(cache=False)
    def step_loop(n, records, i, t_us, tick):
        f = 0
        for _ in range(n):
            f = control_task(records, i, t_us, tick)
        return f

    @njit(cache=False)
    def tick_loop(n, records, robots, t_us, tick, z, z_ok, det, n_det, lim, u, buf, ends, first, act):
        nb = 0
        for k in range(n):  # every tick of 10 s: every hot stream comes due
            nb += tick_batch(records, robots, t_us, tick + k, z, z_ok, det, n_det, lim, u, buf, ends,
                             first, act)[0]  # fmt: skip
        return nb

    def allocs(fn, *args):
        s0 = rtsys.get_allocation_stats()
        fn(*args)
        return rtsys.get_allocation_stats().alloc - s0.alloc

    results = {{}}
    a = np.ones(4, dtype=np.float32)
    negative_loop(1, a)
    # allocations inside compiled code: (1000 iterations) - (1 iteration); the call
    # boundary's own bookkeeping (one meminfo per array argument) cancels out
    results["negative_control"] = allocs(negative_loop, 1000, a) - allocs(negative_loop, 1, a)
    for c in sys.argv[1:]:
        node = make_node(c)
        drive(node, 50)  # warm-up: neighbours heard, position and detections set
        t = 10**6
        node.set_position(t, float(node.z[0]), float(node.z[1]))
        node.rec["timeout_us"] += t  # the neighbours heard during warm-up stay trusted
        node.rec["fd"]["max_s"] += 1e-6 * t  # (the failure detector's bound too)
        args = (node.records, node.index, t, node.ticks)
        step_loop(1, *args)
        kernel = allocs(step_loop, 1000, *args) - allocs(step_loop, 1, *args)
        valid = int(step_loop(1, *args))
        # the whole batched tick: control task and hot streams of one robot, frames written
        targs = batch_args(node, t, node.ticks)
        tick_loop(1, *targs)
        tick_allocs = allocs(tick_loop, 1000, *targs) - allocs(tick_loop, 1, *targs)
        tick_bytes = int(tick_loop(1000, *targs))
        drive(node, 1000, t0=2 * 10**6)
        tracemalloc.start()
        drive(node, 1000, t0=3 * 10**6)
        m1 = tracemalloc.get_traced_memory()[0]
        drive(node, 1000, t0=4 * 10**6)
        m2 = tracemalloc.get_traced_memory()[0]
        tracemalloc.stop()
        results[c] = {{"kernel_allocs": kernel, "flags": valid, "py_growth": m2 - m1,
                       "tick_allocs": tick_allocs,
                       "tick_bytes": tick_bytes}}
    print(json.dumps(results))
    """
)


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="needs compiled kernels")
def test_control_step_allocates_nothing_after_warm_up():
    # Given a warmed-up node per controller, in a process with numba's allocation counters on
    root = str(firmware.__path__[0]).rsplit(os.sep, 1)[0]
    env = dict(os.environ, NUMBA_NRT_STATS="1")
    p = subprocess.run([sys.executable, "-c", _ALLOC_SCRIPT.format(root=root), *controllers()],
                       capture_output=True, text=True, env=env, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    # Then the counters see the negative control allocate once per iteration...
    assert res["negative_control"] >= 999
    # ...and 1000 control tasks (failure detector, control step, flags) of every controller
    # (with a valid cell) allocate nothing
    # in compiled code, and the node's Python glue does not grow from 1000 steps to 2000.
    for c in controllers():
        assert res[c]["flags"] & control.FLAG_VALID, (c, res[c])
        assert res[c]["kernel_allocs"] == 0, (c, res[c])
        # and so do 1000 batched ticks (control task and every hot stream, frames written)
        assert res[c]["tick_allocs"] == 0 and res[c]["tick_bytes"] > 1000 * 36 // 5, (c, res[c])
        assert res[c]["py_growth"] <= 0, (c, res[c])


# -------------------------------------------------------------- determinism
def _trace(controller: str) -> tuple[bytes, bytes]:
    sent: list[bytes] = []
    node = make_node(controller, sent.append)
    outs = []
    for k in range(300):
        t = k * node.period_us
        drive(node, 1, t0=t)
        node.tick(t)
        outs.append(node.out.tobytes())
    return b"".join(outs), b"".join(sent)


def test_same_inputs_give_the_same_bits():
    for c in controllers():
        a = _trace(c)
        b = _trace(c)
        assert a[0] == b[0] and a[1] == b[1], c
        assert len(a[1]) > 1000  # it did talk
