"""The parameter table says which configuration field each parameter feeds; the node's copy
on a set event is built from it (firmware/params.py ``feeds``, FirmwareNode.refresh)."""

from __future__ import annotations

import numpy as np
import pytest

from firmware.node import FirmwareNode, Mission
from firmware.params import INT, PARAMS, ParamError, ParamTable, param_feeds
from firmware.state import CONFIG_FIELDS, FD_FIELDS, new_records

SQUARE = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
FED = [(PARAMS[i].name, g, f) for i, g, f in param_feeds()]


def _field(node: FirmwareNode, group: str, field: str) -> float:
    """The configuration field ``group.field`` where the control step and the failure detector
    read it: the state record's ``ctl`` and ``fd`` fields by name."""
    return float(node.rec[group][field])


def _new_value(name: str) -> float:
    """A value of ``name`` other than its default that the table accepts (range, Remark 1)."""
    p = next(q for q in PARAMS if q.name == name)
    for factor in (1.25, 0.8, 2.0, 0.5):
        v = min(max(p.default * factor, p.lo), p.hi)
        v = float(round(v)) if p.kind == INT else float(np.float32(v))
        if v == p.default:
            continue
        try:
            ParamTable().set(name, v)
        except ParamError:
            continue
        return v
    raise AssertionError(f"no other valid value of {name}")


def test_every_feeds_names_a_field_of_the_control_or_detector_configuration():
    # Given the parameter table's feeds
    # Then each is in a known group and names a configuration field of the record (state.CTL)
    # or of the failure detector's (state.FD)
    assert len(FED) >= 19
    for _name, group, field in FED:
        assert group in ("ctl", "fd")
        if group == "ctl":
            assert field in CONFIG_FIELDS
        else:
            assert field in FD_FIELDS


def test_every_configuration_field_is_fed_or_derived():
    # Given the record's control configuration and the failure detector's
    fed = {(g, f) for _, g, f in FED}
    derived_ctl = {"amp", "sigma", "floor", "dt", "beta"}  # mission, CTL_RATE_HZ, eq. (36)
    derived_fd = {"min_s", "max_s", "extrap_s"}  # ms -> s
    # Then each field is either fed by exactly one parameter or derived in refresh, not both
    assert {f for g, f in fed if g == "ctl"} | derived_ctl == set(CONFIG_FIELDS)
    assert not {f for g, f in fed if g == "ctl"} & derived_ctl
    assert {f for g, f in fed if g == "fd"} | derived_fd == set(FD_FIELDS)
    assert not {f for g, f in fed if g == "fd"} & derived_fd


@pytest.mark.parametrize("name,group,field", FED, ids=[n for n, _, _ in FED])
def test_a_set_parameter_reaches_the_field_it_feeds(name: str, group: str, field: str):
    # Given a node at its defaults, its field holding the default
    node = FirmwareNode(1, Mission(SQUARE), lambda b: None)
    p = next(q for q in PARAMS if q.name == name)
    assert _field(node, group, field) == float(np.float32(p.default))
    # When the parameter is set to another valid value
    v = _new_value(name)
    assert node.set_param(name, v)
    # Then the field the table names holds the new value, as float32
    assert _field(node, group, field) == float(np.float32(v))


def test_derived_fields_follow_their_parameters():
    # Given a node with non-default failure-detector times and RAFC gains
    node = FirmwareNode(1, Mission(SQUARE), lambda b: None,
                        {"NBR_FD_MIN_MS": 400, "NBR_TIMEOUT_MS": 3000, "NBR_EXTRAP_MS": 150,
                         "CTL_RATE_HZ": 200})  # fmt: skip
    # Then the detector's seconds, the control period and RAFC's beta are derived from them
    assert node.fd["min_s"] == np.float32(0.4)
    assert node.fd["max_s"] == np.float32(3.0)
    assert node.fd["extrap_s"] == np.float32(0.15)
    assert node.timeout_us == 3_000_000
    assert node.ctl["dt"] == np.float32(0.005)
    beta0 = float(node.ctl["beta"])
    # When a gain of eq. (36) changes, beta is solved again
    assert node.set_param("RAFC_ALPHA", 50.0)
    assert float(node.ctl["beta"]) != beta0


def test_a_node_that_adopts_a_shared_record_feeds_its_new_row():
    # Given a node whose state has moved into row 1 of a shared array of records
    node = FirmwareNode(1, Mission(SQUARE), lambda b: None)
    shared = new_records(node.rec.dtype, 2)
    node.adopt_record(shared, 1)
    # When parameters of both groups are set
    assert node.set_param("CTL_VMAX", 3.5) and node.set_param("NBR_FD_K", 8.0)
    # Then the values land in the shared row the batched step reads, not in the old record
    assert shared[1]["ctl"]["vmax"] == np.float32(3.5)
    assert shared[1]["fd"]["k"] == np.float32(8.0)
