"""A node built without warming its kernels (warm=False, as the lockstep simulator builds
them) starts in exactly the state of a warmed one, and sends the same bytes."""

from __future__ import annotations

import numpy as np
import pytest

from firmware.node import FirmwareNode, Mission

DOMAIN = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]])


def _state(node: FirmwareNode) -> dict[str, bytes]:
    out = {"records": node.records.tobytes()}
    for k, v in vars(node).items():
        if isinstance(v, np.ndarray):
            out[k] = v.tobytes()
        elif isinstance(v, (int, float, bool, str, type(None))):
            out[k] = repr(v).encode()
    return out


@pytest.mark.parametrize("mode", [0, 1, 2])
@pytest.mark.parametrize("companion", [False, True])
def test_an_unwarmed_node_starts_in_the_warmed_state(mode: int, companion: bool) -> None:
    # Given two nodes of one configuration, one warmed at construction and one not
    params = {"CTL_MODE": mode, "COV_VEHICLE": int(companion)}
    sent: list[list[bytes]] = [[], []]
    nodes = [FirmwareNode(3, Mission(DOMAIN), sent[j].append, params, boot_us=1234,
                          vehicle_out=(lambda b: None) if companion else None, warm=w)
             for j, w in enumerate((True, False))]  # fmt: skip
    # Then their records, arrays and scalars are the same
    a, b = (_state(n) for n in nodes)
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []
    # When both run their first second at one position, with one detection
    for nd in nodes:
        for k in range(100):
            t = 1234 + k * nd.period_us
            nd.set_position(t, 1.0, 1.5)
            nd.set_detections(t, np.array([[2.0, 2.0]], dtype=np.float32))
            nd.tick(t)
    # Then they sent the same bytes (and some)
    assert sent[0] and sent[0] == sent[1]
    assert nodes[0].records.tobytes() == nodes[1].records.tobytes()
