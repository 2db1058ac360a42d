"""Robots built apart share one record dtype object per layout.

numba's dispatcher recognises an array argument quickly only by its dtype object; a node
whose record has an equal but distinct structured dtype pays microseconds of typing on
every compiled call (docs/performance.md measures the control step through a node that is
not the first one built)."""

from __future__ import annotations

import numpy as np

from firmware.node import FirmwareNode, Mission

SQUARE = np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]])


def _node(sysid: int, **params: float) -> FirmwareNode:
    return FirmwareNode(sysid, Mission(SQUARE, 1.0, 1.0, 0.1), lambda b: None, params or None)


def test_nodes_of_one_layout_share_the_dtype_object():
    # Given two robots of the same layout, built one after the other, running different laws
    a, b = _node(1, CTL_MODE=0), _node(2, CTL_MODE=1)
    # Then their records have the very same dtype object, not merely equal ones
    assert a.records.dtype is b.records.dtype


def test_a_different_layout_gets_its_own_dtype():
    # Given a robot whose neighbour table is larger
    a, b = _node(1), _node(2, NBR_CAPACITY=128)
    # Then its record layout, and dtype, differ
    assert a.records.dtype != b.records.dtype
