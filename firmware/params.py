"""The firmware's parameter table: one source of truth (PX4 ``*_params.yaml`` style).

Every tunable has a name of at most 16 characters with a module prefix (the
MAVLink ``param_id`` limit), a type, a default, a range, a unit and a
description, and says which configuration field it feeds (``feeds``). Values live in one
float32 array; the node copies them into its configuration on a set event, by a copy
built once from ``feeds`` (:func:`param_feeds`), never by name inside the step.
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass

import numpy as np

INT = "INT32"
REAL = "REAL32"


@dataclass(frozen=True)
class ParamDef:
    """One parameter: name (<= 16 chars), MAVLink type, default, range, unit, meaning."""

    name: str
    kind: str
    default: float
    lo: float
    hi: float
    unit: str
    description: str
    reboot: bool = False  # True: read at init only (it sizes buffers or the schedule)
    # The configuration field the value is copied into on a set event, as "group.field":
    # "ctl.<field>" the control step's configuration, "fd.<field>" the neighbour table's
    # failure detector. "" if no field takes the value as it is (FirmwareNode.refresh
    # derives those explicitly: RAFC beta, ms -> s, or the node reads it itself).
    feeds: str = ""


PARAMS: tuple[ParamDef, ...] = (
    ParamDef("CTL_MODE", INT, 0, 0, 2, "", "Control law: 0 lloyd (eq. (7)), 1 scat (eq. (18)), 2 rafc (eq. (21))"),
    ParamDef("CTL_RATE_HZ", INT, 100, 10, 1000, "Hz", "Base rate: control step and scheduler tick", True),
    ParamDef("CTL_VMAX", REAL, 2.0, 0.01, 20.0, "m/s", "Speed limit of the velocity setpoint",
             feeds="ctl.vmax"),
    ParamDef("CTL_LLOYD_K", REAL, 1.0, 0.01, 100.0, "1/s", "Gain of the Lloyd law u = k M (C - z)",
             feeds="ctl.lloyd_k"),
    # SCAT, the exact law (eq. (18)), and the intruder tracker that feeds its F_i (eq. (12)).
    ParamDef("SCAT_K", REAL, 20.0, 0.1, 1000.0, "1/s", "SCAT decay rate k: dE/dt = -k E (eqs. (17)–(19))",
             feeds="ctl.scat_k"),
    ParamDef("TRK_ALPHA", REAL, 0.05, 0.001, 1.0, "", "Intruder tracker position gain (alpha-beta filter)",
             feeds="ctl.trk_a"),
    ParamDef("TRK_BETA", REAL, 0.005, 0.0001, 1.0, "", "Intruder tracker velocity gain (alpha-beta filter)",
             feeds="ctl.trk_b"),
    # RAFC, the robust adaptive fuzzy law (eqs. (21), (33)–(36)); paper values as defaults.
    ParamDef("RAFC_K", REAL, 20.0, 0.1, 1000.0, "1/s", "Decay rate k of E_i (eqs. (17), (21))",
             feeds="ctl.rafc_k"),
    ParamDef("RAFC_GAMMA1", REAL, 15.0, 0.0, 1000.0, "", "Adaptation rate gamma1 of theta_F (eq. (34))",
             feeds="ctl.gamma1"),
    ParamDef("RAFC_GAMMA2", REAL, 15.0, 0.0, 1000.0, "", "Adaptation rate gamma2 of theta_G (eq. (35))",
             feeds="ctl.gamma2"),
    ParamDef("RAFC_RHO", REAL, 0.1, 0.001, 100.0, "", "Attenuation level rho (eqs. (36)–(37))",
             feeds="ctl.rho"),
    ParamDef("RAFC_R", REAL, 0.015, 1e-4, 100.0, "", "Robust-term weight r (eq. (33)); needs r <= 2 rho^2",
             feeds="ctl.r"),
    ParamDef("RAFC_ALPHA", REAL, 100.0, 0.001, 1.0e4, "", "alpha of eq. (36)", feeds="ctl.alpha"),
    ParamDef("RAFC_LEAK", REAL, 1.0, 0.0, 10.0, "1/s", "Sigma-leakage of theta_F and theta_G",
             feeds="ctl.leak"),
    ParamDef("RAFC_GCAP", REAL, 0.5, 0.0, 0.95, "", "Cap of the fuzzy correction of G-hat, x |2 M (C - z)|",
             feeds="ctl.gcap"),
    ParamDef("RAFC_EPS", REAL, 1e-3, 1e-6, 1.0, "m^3", "Guard: |G-hat| below this is held at it",
             feeds="ctl.eps"),
    ParamDef("RAFC_D_F", REAL, 10.0, 0.01, 1.0e4, "", "Projection radius of theta_F (eq. (28))",
             feeds="ctl.d_f"),
    ParamDef("RAFC_D_G", REAL, 10.0, 0.01, 1.0e4, "", "Projection radius of theta_G (eq. (29))",
             feeds="ctl.d_g"),
    ParamDef("NBR_CAPACITY", INT, 64, 1, 250, "", "Neighbour table capacity", True),
    ParamDef("NBR_TIMEOUT_MS", INT, 5000, 10, 60000, "ms",
             "Longest silence before a neighbour is presumed dead (failure detector's upper bound)"),
    ParamDef("COM_POS_HZ", INT, 20, 1, 1000, "Hz", "LOCAL_POSITION_NED broadcast rate", True),
    ParamDef("COM_GPOS_HZ", INT, 5, 1, 1000, "Hz", "GLOBAL_POSITION_INT rate", True),
    ParamDef("COM_COV_HZ", INT, 10, 1, 1000, "Hz", "COVERAGE_STATE telemetry rate", True),
    ParamDef("COM_HB_HZ", INT, 1, 1, 10, "Hz", "HEARTBEAT and COVERAGE_TIMING rate", True),
    ParamDef("DET_MAX", INT, 8, 1, 64, "", "Intruder detections kept per step", True),
    ParamDef("COM_PARAM_ENC", INT, 0, 0, 2, "",
             "Integer parameter encoding: 0 auto (from the autopilot's heartbeat), 1 bytewise, 2 C-cast", True),
    # Failure detector of the neighbour table (firmware/neighbours.py, docs/survival.md).
    ParamDef("NBR_FD_K", REAL, 6.0, 1.0, 100.0, "", "Dead after K x max(peak, mean) inter-arrival gap of silence",
             feeds="fd.k"),
    ParamDef("NBR_FD_MIN_MS", INT, 250, 10, 60000, "ms", "Lower bound of the failure detector's silence bound"),
    ParamDef("NBR_FD_MEM_S", REAL, 30.0, 0.1, 3600.0, "s", "Time constant over which the peak gap is forgotten",
             feeds="fd.mem_s"),
    ParamDef("NBR_FD_BOOT", INT, 40, 1, 1000, "", "Gaps heard before a neighbour's history is trusted",
             feeds="fd.boot"),
    ParamDef("NBR_EXTRAP_MS", INT, 200, 0, 10000, "ms", "Longest extrapolation of a late neighbour from its velocity"),
    # Flight manager (firmware/flight.py): the companion of a PX4 / ArduPilot autopilot.
    ParamDef("COV_VEHICLE", INT, 1, 0, 1, "",
             "Vehicle link: 1 companion of a MAVLink autopilot (component 191, flight manager); "
             "0 ideal vehicle driven directly (component 1)", True),
    ParamDef("COV_AUTO_START", INT, 0, 0, 1, "",
             "1: arm, take off and cover once ready; 0: wait for MAV_CMD_MISSION_START"),
    ParamDef("COV_ALT_M", REAL, 2.0, 0.5, 120.0, "m", "Cover altitude above home"),
    ParamDef("COV_RAMP_S", REAL, 2.0, 0.0, 60.0, "s", "Speed ramp from 0 to the law's velocity when covering starts"),
    ParamDef("COV_ALT_KP", REAL, 1.0, 0.1, 10.0, "1/s", "Altitude hold gain (vz = KP x altitude error)"),
    ParamDef("COV_VZ_MAX", REAL, 1.0, 0.1, 5.0, "m/s", "Climb / sink rate limit of the altitude hold"),
    ParamDef("COV_COVER_S", REAL, 0.0, 0.0, 86400.0, "s", "Covering time, then COV_END_ACT (0: until commanded)"),
    ParamDef("COV_END_ACT", INT, 0, 0, 1, "", "At the end of the mission: 0 land, 1 return to launch"),
    ParamDef("COV_AP_LOSS_MS", INT, 3000, 200, 60000, "ms",
             "Autopilot heartbeat unheard this long: stop commanding, report"),
    ParamDef("COV_POSLOSS_MS", INT, 2000, 0, 60000, "ms",
             "Own position lost: hold the last good position this long, then land"),
    ParamDef("COV_GCS_LOSS_MS", INT, 5000, 500, 600000, "ms", "Ground station unheard this long: COV_GCS_ACT"),
    ParamDef("COV_GCS_ACT", INT, 0, 0, 2, "", "Ground station lost: 0 continue, 1 hold, 2 land (COV_END_ACT)"),
    ParamDef("COV_NBR_ACT", INT, 0, 0, 1, "", "No neighbour in the cell: 0 cover alone, 1 hold"),
    ParamDef("COV_RETRY_MS", INT, 1000, 100, 10000, "ms", "A command unanswered or refused is sent again after this"),
    ParamDef("COV_TRIES", INT, 3, 1, 20, "", "Sends of a command before it is given up"),
    ParamDef("COV_PREOFF_MS", INT, 1500, 100, 10000, "ms", "PX4: setpoints streamed before asking for OFFBOARD"),
    ParamDef("COV_TKO_MS", INT, 30000, 1000, 300000, "ms", "Take-off not at altitude after this: land"),
)

# PARAM_VALUE / PARAM_SET carry every value in one float field. An integer goes in it one of
# two ways (https://mavlink.io/en/services/parameter.html#parameter-encoding): bytewise (its
# little-endian bytes fill the start of the field; PX4, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
# or C-cast (the float nearest the integer; ArduPilot, ..._PARAM_ENCODE_C_CAST). Which one a
# ground station expects it decides from the autopilot's heartbeat (docs/ground-stations.md);
# the node picks the encoding the same way (FirmwareNode.param_cast).
# MAV_PARAM_TYPE -> struct format of the integer in the field.
MAV_PARAM_TYPE_REAL32 = 9
MAV_PARAM_TYPE_INT32 = 6
_BYTEWISE = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}  # UINT8 .. INT32
_F32 = struct.Struct("<f")
ENC_AUTO, ENC_BYTEWISE, ENC_CAST = 0, 1, 2  # COM_PARAM_ENC


def encode_value(kind: str, value: float, cast: bool = False) -> float:
    """The PARAM_VALUE ``param_value`` float of a parameter of ``kind``: an INT32 bytewise, or
    with ``cast`` as the float of its value."""
    if kind == INT and not cast:
        return _F32.unpack(struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(param_type: int, wire: float, cast: bool = False) -> float | None:
    """The value a PARAM_SET of ``param_type`` carries in ``wire`` (integers bytewise, or with
    ``cast`` C-cast); None for a type not handled (64-bit types do not fit the field)."""
    if param_type == MAV_PARAM_TYPE_REAL32:
        return float(wire)
    fmt = _BYTEWISE.get(param_type)
    if fmt is None:
        return None
    if cast:
        return float(wire)
    raw = _F32.pack(wire)
    return float(struct.unpack_from(fmt, raw)[0])


_BY_NAME = {p.name: i for i, p in enumerate(PARAMS)}
assert all(len(p.name) <= 16 for p in PARAMS), "MAVLink param_id holds 16 characters"
assert len(_BY_NAME) == len(PARAMS), "parameter names are unique"
# Every integer in range is a finite float bit pattern (no NaN, which a float may not carry intact).
assert all(p.kind != INT or 0 <= p.lo <= p.hi < 0x7F800000 for p in PARAMS), "INT32 ranges fit bytewise"


FEED_GROUPS = ("ctl", "fd")  # the configuration targets a parameter may feed


@functools.cache
def param_feeds() -> tuple[tuple[int, str, str], ...]:
    """(parameter index, group, field) of every parameter that feeds a configuration field,
    in table order: what the node's generated copy is built from (the table is fixed: built
    once, not at every node's construction)."""
    return tuple((i, *p.feeds.split(".")) for i, p in enumerate(PARAMS) if p.feeds)


_FED = [p.feeds for p in PARAMS if p.feeds]
assert all(f.count(".") == 1 and f.split(".")[0] in FEED_GROUPS for f in _FED), "feeds is group.field"
assert len(set(_FED)) == len(_FED), "no two parameters feed one field"


class ParamError(ValueError):
    """A parameter name or value was refused; the message says why."""


def param_index(name: str) -> int:
    """Index of ``name`` in :data:`PARAMS` (raises :class:`ParamError` if unknown)."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ParamError(f"unknown parameter {name!r}") from None


def _remark1(get) -> str | None:
    """Remark 1: eq. (36) has a positive root beta for every k, alpha > 0 iff r <= 2 rho^2."""
    r, rho = get("RAFC_R"), get("RAFC_RHO")
    bound = 2.0 * rho * rho
    if r > bound * (1.0 + 1e-6):  # relative slack: both are float32
        return f"Remark 1: RAFC_R {r:g} > 2 RAFC_RHO^2 {bound:g}"
    return None


# Cross-parameter rules: each takes a getter (name -> value) and returns None or the reason.
CONSISTENCY_CHECKS = (_remark1,)


def check_consistency(values: np.ndarray) -> None:
    """Raise :class:`ParamError` if the candidate ``values`` (one per PARAMS row) break a rule."""

    def get(name: str) -> float:
        return float(values[_BY_NAME[name]])

    for rule in CONSISTENCY_CHECKS:
        reason = rule(get)
        if reason is not None:
            raise ParamError(reason)


class ParamTable:
    """Current values of :data:`PARAMS` for one robot.

    ``set`` validates: unknown names and non-finite values are refused,
    integers must be whole, values outside [min, max] are refused with the
    range in the message (the value is left unchanged, so a ground station
    that reads it back sees the truth). Every set also passes :func:`check_consistency` on the would-be table (e.g. Remark 1,
    r <= 2 rho^2) and is refused, value unchanged, if it breaks a rule.
    Construction overrides are checked one by one, then together, so their
    order does not matter.
    """

    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        self.values = np.array([p.default for p in PARAMS], dtype=np.float32)
        self.version = 0  # bumped on every accepted set; the node refreshes on change
        for name, value in (overrides or {}).items():
            self.values[param_index(name)] = self.validate(name, value)
        check_consistency(self.values)

    def __len__(self) -> int:
        return len(PARAMS)

    def get(self, name: str) -> float:
        i = param_index(name)
        v = float(self.values[i])
        return int(v) if PARAMS[i].kind == INT else v

    def validate(self, name: str, value: float) -> float:
        """Return ``value`` as stored (float32) or raise :class:`ParamError` saying why."""
        p = PARAMS[param_index(name)]
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"{name}: value {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ParamError(f"{name}: value {value!r} is not finite")
        if p.kind == INT and v != round(v):
            raise ParamError(f"{name}: {value!r} is not an integer")
        if not (np.float32(p.lo) <= np.float32(v) <= np.float32(p.hi)):  # in float32: the wire's and the table's
            raise ParamError(f"{name}: {value!r} is outside [{p.lo:g}, {p.hi:g}] {p.unit}".rstrip())
        return float(np.float32(v))

    def set(self, name: str, value: float) -> float:
        v = self.validate(name, value)
        i = param_index(name)
        candidate = self.values.copy()
        candidate[i] = v
        check_consistency(candidate)
        self.values[i] = v
        self.version += 1
        return v


DOC_BEGIN = "<!-- parameter table: generated by python -m firmware.params --into; do not edit -->"
DOC_END = "<!-- end of parameter table -->"


def _fmt(p: ParamDef, v: float) -> str:
    return str(int(v)) if p.kind == INT else f"{v:g}"


def markdown_table() -> str:
    """The parameter table of :data:`PARAMS` as Markdown (docs/parameters.md)."""
    rows = [
        "| name | type | default | min | max | unit | feeds | description |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p in PARAMS:
        desc = p.description.replace("|", "\\|") + (" (read at boot only)" if p.reboot else "")
        rows.append(
            f"| `{p.name}` | {p.kind} | {_fmt(p, p.default)} | {_fmt(p, p.lo)} | {_fmt(p, p.hi)}"
            f" | {p.unit} | {f'`{p.feeds}`' if p.feeds else ''} | {desc} |"
        )
    return "\n".join(rows) + "\n"


def with_table(text: str) -> str:
    """``text`` with the lines between :data:`DOC_BEGIN` and :data:`DOC_END` replaced."""
    try:
        a = text.index(DOC_BEGIN) + len(DOC_BEGIN)
        b = text.index(DOC_END, a)
    except ValueError:
        raise ValueError(f"no '{DOC_BEGIN}' ... '{DOC_END}' block") from None
    return text[:a] + "\n" + markdown_table() + text[b:]


def main(argv: list[str] | None = None) -> int:
    """``python -m firmware.params --markdown`` prints the table; ``--into FILE`` rewrites it."""
    import sys

    args = sys.argv[1:] if argv is None else argv
    if args == ["--markdown"]:
        sys.stdout.write(markdown_table())
        return 0
    if len(args) == 2 and args[0] == "--into":
        try:
            with open(args[1], encoding="utf-8") as f:
                text = with_table(f.read())
        except (OSError, ValueError) as e:
            print(f"firmware.params: error: {args[1]}: {e}", file=sys.stderr)
            return 2
        with open(args[1], "w", encoding="utf-8") as f:
            f.write(text)
        return 0
    print("firmware.params: error: usage: python -m firmware.params --markdown | --into FILE",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
