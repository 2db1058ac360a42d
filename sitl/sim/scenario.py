"""Scenario files: TOML in, a validated :class:`Scenario` out.

Built-in scenarios live in ``sitl/sim/scenarios/NAME.toml``; a path to any TOML
file works the same way. Every problem is reported as one
:class:`~sitl.sim.trajectories.ScenarioError` naming the file and the key.
"""

from __future__ import annotations

import math
import pathlib
import tomllib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.signing import SigningConfig, SigningError

from .autopilot import APM_PARAMS, PX4_PARAMS
from .faults import Fault, parse_table
from .links import LinkPlan, parse_links
from .trajectories import Circle, Density, ScenarioError, Static, Trajectory, Waypoints, check_convex_polygon

SCENARIO_DIR = pathlib.Path(__file__).resolve().parent / "scenarios"


@dataclass
class Scenario:
    """A validated scenario. Coordinates: plane x east, y north, metres."""

    name: str
    description: str
    domain: np.ndarray  # (K, 2) convex, CCW
    density: Density
    origin: tuple[float, float, float]
    robots: np.ndarray  # (N, 2) initial positions
    intruders: list[Trajectory]
    duration_s: float = 10.0
    controller: str = "lloyd"
    seed: int = 1
    vmax_mps: float = 2.0
    noise_m: float = 0.0  # own-position measurement noise (1-sigma, per axis)
    detect_noise_m: float = 0.0  # intruder detection noise (1-sigma, per axis)
    disturbance_mps: float = 0.0  # additive velocity disturbance amplitude
    wind_mps: tuple[float, float] = (0.0, 0.0)  # constant part of the disturbance
    sample_hz: int = 10  # ground-station sampling of coverage.csv / truth.csv
    # [vehicle] autopilot side (sitl/sim/autopilot.py): one profile per robot ("ideal": today's direct vehicle).
    autopilots: list[str] = field(default_factory=list)  # empty: every robot "ideal"
    start: str = "ground"  # "ground" (disarmed, landed) | "airborne" (armed, in OFFBOARD / GUIDED)
    alt_m: float = 2.0  # altitude of an airborne start, m above home
    ekf_offset_m: float = 30.0  # each autopilot's EKF origin is up to this far from [origin] (seeded; 0: none)
    tau_s: float = 0.25  # first-order velocity response of an autopilot's airframe
    climb_mps: float | None = None  # climb / descent limits (None: the autopilot's own defaults)
    descent_mps: float | None = None
    autopilot_params: dict[str, dict[str, float]] = field(default_factory=dict)  # [vehicle.px4] / [vehicle.ardupilot]
    clock_offset_ms: float = 0.0  # robots boot up to this much apart (uniform, seeded)
    clock_drift_ppm: float = 0.0  # each robot's clock runs fast or slow by up to this (uniform, seeded)
    params: dict[str, float] = field(default_factory=dict)  # firmware parameter overrides
    links: dict[str, Any] = field(default_factory=dict)  # the [links] table, verbatim
    faults: list[Fault] = field(default_factory=list)  # [[faults]] (sitl/sim/faults.py)
    link_plan: LinkPlan = field(default_factory=LinkPlan)  # ... validated (sitl/sim/links.py)
    signing: SigningConfig | None = None  # the [signing] table: every party signs and verifies
    source: str = ""


def builtin_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


class _Table:
    """Typed access to one TOML table that remembers which keys were read."""

    def __init__(self, data: Any, where: str) -> None:
        if not isinstance(data, dict):
            raise ScenarioError(f"{where}: expected a table")
        self.data = data
        self.where = where
        self.seen: set[str] = set()

    def _get(self, key: str, required: bool) -> Any:
        self.seen.add(key)
        if key not in self.data:
            if required:
                raise ScenarioError(f"{self.where}: missing required key '{key}'")
            return None
        return self.data[key]

    def number(self, key: str, default: float | None = None, lo: float = -math.inf, hi: float = math.inf) -> float:
        v = self._get(key, default is None)
        if v is None:
            return float(default)  # type: ignore[arg-type]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ScenarioError(f"{self.where}.{key}: expected a finite number, got {v!r}")
        if not lo <= v <= hi:
            raise ScenarioError(f"{self.where}.{key}: {v!r} is outside [{lo:g}, {hi:g}]")
        return float(v)

    def integer(self, key: str, default: int | None = None, lo: int = -(2**31), hi: int = 2**31) -> int:
        v = self._get(key, default is None)
        if v is None:
            return int(default)  # type: ignore[arg-type]
        if isinstance(v, bool) or not isinstance(v, int):
            raise ScenarioError(f"{self.where}.{key}: expected an integer, got {v!r}")
        if not lo <= v <= hi:
            raise ScenarioError(f"{self.where}.{key}: {v!r} is outside [{lo}, {hi}]")
        return v

    def string(self, key: str, default: str | None = None, choices: tuple[str, ...] = ()) -> str:
        v = self._get(key, default is None)
        if v is None:
            return str(default)
        if not isinstance(v, str):
            raise ScenarioError(f"{self.where}.{key}: expected a string, got {v!r}")
        if choices and v not in choices:
            raise ScenarioError(f"{self.where}.{key}: {v!r} is not one of {', '.join(choices)}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self._get(key, False)
        if v is None:
            return default
        if not isinstance(v, bool):
            raise ScenarioError(f"{self.where}.{key}: expected true or false, got {v!r}")
        return v

    def points(self, key: str, min_len: int = 1) -> np.ndarray:
        v = self._get(key, True)
        where = f"{self.where}.{key}"
        if not isinstance(v, list) or len(v) < min_len:
            raise ScenarioError(f"{where}: expected a list of at least {min_len} [x, y] pairs")
        for i, p in enumerate(v):
            if (
                not isinstance(p, list)
                or len(p) != 2
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in p)
                or not all(math.isfinite(c) for c in p)
            ):
                raise ScenarioError(f"{where}[{i}]: expected [x, y] with finite numbers, got {p!r}")
        return np.array(v, dtype=float)

    def point(self, key: str) -> np.ndarray:
        v = self._get(key, True)
        ok = isinstance(v, list) and len(v) == 2
        ok = ok and all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in v)
        if not ok:
            raise ScenarioError(f"{self.where}.{key}: expected [x, y] with finite numbers, got {v!r}")
        return np.array(v, dtype=float)

    def table(self, key: str, required: bool = False) -> _Table | None:
        v = self._get(key, required)
        return None if v is None else _Table(v, f"{self.where}.{key}")

    def done(self) -> None:
        extra = sorted(set(self.data) - self.seen)
        if extra:
            raise ScenarioError(f"{self.where}: unknown key '{extra[0]}'")


def _intruder(t: _Table) -> Trajectory:
    model = t.string("model", choices=("static", "circle", "waypoints"))
    if model == "static":
        p = t.point("start")
        traj: Trajectory = Static(float(p[0]), float(p[1]))
    elif model == "circle":
        # The circle passes through `start`; `center` fixes its radius and phase.
        p = t.point("start")
        c = t.point("center")
        r = float(np.hypot(*(p - c)))
        if r <= 0:
            raise ScenarioError(f"{t.where}: start and center coincide")
        period = t.number("period_s", lo=1e-3)
        traj = Circle(float(c[0]), float(c[1]), r, period, math.atan2(p[1] - c[1], p[0] - c[0]),
                      t.boolean("clockwise", False))  # fmt: skip
    else:
        pts = t.points("points", min_len=2)
        traj = Waypoints(pts, t.number("speed_mps", lo=0.0, hi=100.0))
    t.done()
    return traj


# --------------------------------------------------------------------------- [robots]

ROBOT_LAYOUTS = ("random", "grid")


def _inside(pts: np.ndarray, domain: np.ndarray, margin: float) -> np.ndarray:
    """Mask of the points at least ``margin`` inside the convex CCW polygon ``domain``."""
    a = domain
    d = np.roll(a, -1, axis=0) - a  # edges
    length = np.hypot(d[:, 0], d[:, 1])
    r = pts[:, None, :] - a[None, :, :]
    dist = (d[None, :, 0] * r[:, :, 1] - d[None, :, 1] * r[:, :, 0]) / length[None, :]
    return np.all(dist >= margin, axis=1)


def generate_robots(t: _Table, domain: np.ndarray) -> np.ndarray:
    """Initial positions from a ``[robots]`` table instead of a list of coordinates.

    ``count`` robots (1..250); ``layout = "random"`` (uniform, rejection-sampled from the
    layout's own ``seed``, so another run seed does not move the robots) or ``"grid"``
    (row by row from the south-west, at the centres of the most nearly square cells that
    fill the area); ``area = [[x_min, y_min], [x_max, y_max]]`` (default: Q's bounding box)
    and ``margin_m`` (default 0.5: distance kept from Q's edges) bound where they start.
    """
    count = t.integer("count", lo=1, hi=250)
    layout = t.string("layout", "random", ROBOT_LAYOUTS)
    seed = t.integer("seed", 1, 0, 2**63 - 1)
    margin = t.number("margin_m", 0.5, 0.0, 1e4)
    if "area" in t.data:
        box = t.points("area", min_len=2)
        if len(box) != 2 or not np.all(box[1] > box[0]):
            raise ScenarioError(f"{t.where}.area: expected [[x_min, y_min], [x_max, y_max]] with min < max")
    else:
        box = np.array([domain.min(axis=0), domain.max(axis=0)])
    t.done()
    lo, hi = box
    w, h = hi - lo
    if layout == "grid":
        cols = max(1, math.ceil(math.sqrt(count * w / h)))
        rows = math.ceil(count / cols)
        while True:
            gx, gy = np.meshgrid((np.arange(cols) + 0.5) * (w / cols), (np.arange(rows) + 0.5) * (h / rows))
            pts = lo + np.stack([gx.ravel(), gy.ravel()], axis=1)
            pts = pts[_inside(pts, domain, margin)]
            if len(pts) >= count:
                return np.ascontiguousarray(pts[:count])
            if cols * rows > 64 * count:
                break
            cols, rows = cols + 1, rows + 1
        raise ScenarioError(f"{t.where}: no grid of {count} robots fits inside the domain {margin:g} m from its edges")
    rng = np.random.default_rng(seed)
    out = np.empty((0, 2))
    for _ in range(1000):
        pts = rng.uniform(lo, hi, (2 * count, 2))
        out = np.concatenate([out, pts[_inside(pts, domain, margin)]])
        if len(out) >= count:
            return np.ascontiguousarray(out[:count])
    raise ScenarioError(f"{t.where}: the area holds no room for robots {margin:g} m inside the domain")


def _signing(t: _Table) -> SigningConfig:
    """``[signing]``: ``key`` (64 hex digits or a passphrase), ``window_s``, ``allow_unsigned`` (message names)."""
    key = t.string("key")
    window = t.number("window_s", 60.0, 0.0, 86400.0)
    allow = t._get("allow_unsigned", False) or []
    if not isinstance(allow, list) or not all(isinstance(m, str) for m in allow):
        raise ScenarioError(f"{t.where}.allow_unsigned: expected a list of message names, e.g. [\"RADIO_STATUS\"]")
    t.done()
    try:
        return SigningConfig.from_text(key, allow_unsigned=allow, window_s=window)
    except SigningError as e:
        raise ScenarioError(f"{t.where}: {e}") from None


AUTOPILOT_CHOICES = ("ideal", "px4", "ardupilot")


def _vehicle_autopilot(t: _Table, sc: Scenario, n: int) -> None:
    """``[vehicle]`` autopilot keys: ``autopilot`` (one name, or a list with one per robot),
    ``start``, ``alt_m``, ``ekf_offset_m``, ``tau_s``, ``climb_mps``, ``descent_mps``, and the
    tables ``[vehicle.px4]`` / ``[vehicle.ardupilot]`` of that autopilot's parameters."""
    v = t._get("autopilot", False)
    where = f"{t.where}.autopilot"
    if v is None:
        v = "ideal"
    if isinstance(v, str):
        names = [v] * n
    elif isinstance(v, list) and all(isinstance(x, str) for x in v):
        if len(v) != n:
            raise ScenarioError(f"{where}: expected one autopilot per robot ({n}), got {len(v)}")
        names = list(v)
    else:
        raise ScenarioError(f"{where}: expected a string or a list of strings, got {v!r}")
    for i, name in enumerate(names):
        if name not in AUTOPILOT_CHOICES:
            at = "" if isinstance(v, str) else f"[{i}]"
            raise ScenarioError(f"{where}{at}: {name!r} is not one of {', '.join(AUTOPILOT_CHOICES)}")
    sc.autopilots = [] if all(x == "ideal" for x in names) else names
    sc.start = t.string("start", "ground", ("ground", "airborne"))
    sc.alt_m = t.number("alt_m", 2.0, 0.5, 500.0)
    sc.ekf_offset_m = t.number("ekf_offset_m", 30.0, 0.0, 10_000.0)
    sc.tau_s = t.number("tau_s", 0.25, 0.0, 10.0)
    if "climb_mps" in t.data:
        sc.climb_mps = t.number("climb_mps", lo=0.1, hi=50.0)
    if "descent_mps" in t.data:
        sc.descent_mps = t.number("descent_mps", lo=0.1, hi=50.0)
    for prof, known in (("px4", PX4_PARAMS), ("ardupilot", APM_PARAMS)):
        sub = t.table(prof)
        if sub is None:
            continue
        vals = {}
        for k in sub.data:
            if k not in known:
                raise ScenarioError(f"{sub.where}: unknown {prof} parameter '{k}' (one of: {', '.join(known)})")
            vals[k] = sub.number(k, lo=0.0, hi=1e6)
        sub.done()
        sc.autopilot_params[prof] = vals


def parse_signing(data: dict, where: str) -> SigningConfig:
    """A ``[signing]`` table on its own (``swarmcov firmware --signing-key-file FILE.toml``)."""
    return _signing(_Table(data, where))


def _settings(top: _Table, sc: Scenario, n_robots: int) -> None:
    """The run's settings tables into ``sc``: [vehicle], [clocks], [sensors], [groundstation]
    and [firmware] (each optional)."""
    veh = top.table("vehicle")
    if veh is not None:
        sc.vmax_mps = veh.number("vmax_mps", sc.vmax_mps, 0.01, 100.0)
        sc.noise_m = veh.number("noise_m", 0.0, 0.0, 10.0)
        sc.disturbance_mps = veh.number("disturbance_mps", 0.0, 0.0, 100.0)
        if "wind_mps" in veh.data:
            sc.wind_mps = tuple(veh.point("wind_mps"))  # type: ignore[assignment]
        _vehicle_autopilot(veh, sc, n_robots)
        veh.done()
    clk = top.table("clocks")
    if clk is not None:
        sc.clock_offset_ms = clk.number("offset_ms", 0.0, 0.0, 1e6)
        sc.clock_drift_ppm = clk.number("drift_ppm", 0.0, 0.0, 1e5)
        clk.done()
    sen = top.table("sensors")
    if sen is not None:
        sc.detect_noise_m = sen.number("detect_noise_m", 0.0, 0.0, 10.0)
        sen.done()
    gcs = top.table("groundstation")
    if gcs is not None:
        sc.sample_hz = gcs.integer("sample_hz", 10, 1, 100)
        gcs.done()
    fw = top.table("firmware")
    if fw is not None:
        for k in fw.data:
            sc.params[k] = fw.number(k)
        fw.done()


def parse(data: dict, source: str = "<scenario>") -> Scenario:
    """Validate a scenario mapping (the parsed TOML) into a :class:`Scenario`."""
    top = _Table(data, source)
    name = top.string("name")
    desc = top.string("description", "")
    dom_t = top.table("domain", required=True)
    domain = check_convex_polygon(dom_t.points("vertices", min_len=3), f"{dom_t.where}.vertices")
    dom_t.string("note", "")
    dom_t.done()
    den_t = top.table("density")
    if den_t is None:
        density = Density()
    else:
        density = Density(den_t.number("A", 0.64, 0.0, 1e3), den_t.number("sigma", 0.5, 1e-3, 1e3),
                          den_t.number("base", 1.0, 1e-6, 1e3))  # fmt: skip
        den_t.done()
    org_t = top.table("origin")
    origin = (47.397742, 8.545594, 488.0)
    if org_t is not None:
        origin = (org_t.number("lat", lo=-89.9, hi=89.9), org_t.number("lon", lo=-180.0, hi=180.0),
                  org_t.number("alt_m", 0.0, -1e3, 1e5))  # fmt: skip
        org_t.done()
    if isinstance(top.data.get("robots"), dict):
        robots = generate_robots(top.table("robots", required=True), domain)  # type: ignore[arg-type]
    else:
        robots = top.points("robots", min_len=1)
    if len(robots) > 250:
        raise ScenarioError(f"{source}.robots: at most 250 robots (MAVLink sysids 1..250), got {len(robots)}")
    intr_list = top._get("intruders", False) or []
    if not isinstance(intr_list, list):
        raise ScenarioError(f"{source}.intruders: expected an array of tables ([[intruders]])")
    intruders = [_intruder(_Table(d, f"{source}.intruders[{i}]")) for i, d in enumerate(intr_list)]
    sc = Scenario(name=name, description=desc, domain=domain, density=density, origin=origin,
                  robots=robots, intruders=intruders, source=source)  # fmt: skip
    sc.duration_s = top.number("duration_s", 10.0, 0.01, 1e6)
    sc.controller = top.string("controller", "lloyd")
    sc.seed = top.integer("seed", 1, 0, 2**63 - 1)
    _settings(top, sc, len(robots))
    sig = top.table("signing")
    if sig is not None:
        sc.signing = _signing(sig)
    faults = top._get("faults", False)
    if faults is not None:
        sc.faults = parse_table(faults, f"{source}.faults")
        for f in sc.faults:
            if f.sysid is not None and f.sysid > len(robots):
                raise ScenarioError(f"{source}.faults: {f.spec()}: no robot {f.sysid} ({len(robots)} robots)")
    links = top._get("links", False)
    if links is not None:
        sc.link_plan = parse_links(links, source, len(robots))
        sc.links = links
    else:
        sc.link_plan = LinkPlan(n_robots=len(robots), source=source)
    top.done()
    return sc


def locate(spec: str) -> tuple[pathlib.Path, str]:
    """The file of a scenario spec (built-in name or path) and the name errors use for it."""
    path = pathlib.Path(spec)
    if not path.suffix and not path.exists():
        path = SCENARIO_DIR / f"{spec.lower()}.toml"
        if not path.exists():
            raise ScenarioError(f"unknown scenario '{spec}' (built-in: {', '.join(builtin_names())})")
    shown = path.name if path.parent == SCENARIO_DIR else str(path)
    return path, shown


def read_text(spec: str) -> tuple[str, str]:
    """The TOML text of a scenario spec and its shown name (what :func:`loads` takes)."""
    path, shown = locate(spec)
    try:
        return path.read_text(encoding="utf-8"), shown
    except FileNotFoundError:
        raise ScenarioError(f"{shown}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{shown}: cannot read ({e.__class__.__name__})") from None


def loads(text: str, shown: str = "<scenario>") -> Scenario:
    """Parse and validate scenario TOML text; ``shown`` names it in errors."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{shown}: malformed TOML: {e}") from None
    return parse(data, shown)


def load(spec: str) -> Scenario:
    """Load a built-in scenario by name, or a TOML file by path."""
    return loads(*read_text(spec))
