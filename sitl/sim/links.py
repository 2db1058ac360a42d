"""The scenario's ``[links]`` table (and the run's overrides of it), resolved per directed link.

A scenario says how every directed link behaves, in layers (later wins)::

    [links]
    default = { delay_ms = 20, loss = 0.05 }       # every link
    robot_to_robot = { rate_bps = 46080 }          # class tables (optional):
    robot_to_gcs = { range_m = 50 }                #   robot_to_robot, robot_to_gcs,
    gcs_to_robot = { loss = 0 }                    #   gcs_to_robot
    radio = "per_sender"                           # where rate_bps serialises (see below)

    [[links.override]]                             # one directed link, or a fan:
    from = 3                                       #   from and/or to: a sysid 1..N or "gcs";
    to = 5                                         #   an omitted side matches every address
    loss = 0.5

    [[links.partition]]                            # robots in different groups cannot
    start_s = 2.0                                  # hear each other in [start_s, end_s)
    end_s = 5.0
    groups = [[1, 2, 3], [4, 5]]

``radio`` says where ``rate_bps`` (with ``limit_frames``) serialises frames, because
a broadcast radio puts a frame on the air once for all its receivers:

* ``"per_sender"`` (default): each sender's radio has one transmit queue; a frame is
  serialised once, then every receiver's link (loss, delay, ...) sees it when its
  last bit is out. Links of one sender with different rates are different radios.
  Senders do not contend with each other (one frequency or time slot each).
* ``"channel"``: one queue for every sender with that rate: a single shared channel
  (an ideal TDMA or collision-free CSMA mesh), so the swarm's total traffic must
  fit in ``rate_bps``.
* ``"per_link"``: netem's own rate stage on each directed link, as with one
  ``tc qdisc`` per link (each receiver has a private pipe).

Layering: ``default`` < class table < every matching ``[[links.override]]`` in file
order < the run's overrides (``RunOptions.links``: the command line's ``--loss``, ``--latency`` ...,
sitl/app/link_flags.py). Every field is a
:class:`~protocol.netem.NetemConfig` field; a layer that sets ``loss`` replaces a
``ge`` below it and vice versa (netem has one loss model).

Addresses here are MAVLink sysids: robots 1..N, the ground station 255 (``"gcs"``).
Everything is checked when the scenario is loaded, so a bad value is one
:class:`~sitl.sim.trajectories.ScenarioError` naming the file and the key, before any run.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from protocol.netem import NetemConfig, PartitionSchedule

from .trajectories import ScenarioError

GCS_SYSID = 255
CLASSES = ("robot_to_robot", "robot_to_gcs", "gcs_to_robot")
_TOP_KEYS = ("default", *CLASSES, "override", "partition", "radio")
RADIO_MODES = ("per_sender", "channel", "per_link")
_OVERRIDE_ADDR = ("from", "to")


def sysid_of(address: int) -> int:
    """MAVLink sysid of a network address (robot index 0..N-1, or -1 for the ground station)."""
    return GCS_SYSID if address < 0 else address + 1


def _link_class(src: int, dst: int) -> str:
    if src == GCS_SYSID:
        return "gcs_to_robot"
    return "robot_to_gcs" if dst == GCS_SYSID else "robot_to_robot"


@dataclass(frozen=True)
class LinkOverride:
    """``[[links.override]]``: settings for the links from ``src`` to ``dst`` (None: any)."""

    src: int | None
    dst: int | None
    settings: Mapping[str, Any]
    where: str

    def matches(self, src: int, dst: int) -> bool:
        return (self.src is None or self.src == src) and (self.dst is None or self.dst == dst)


@dataclass
class LinkPlan:
    """The validated ``[links]`` table: how to build the model of every directed link."""

    n_robots: int = 0
    default: Mapping[str, Any] = field(default_factory=dict)
    classes: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    overrides: tuple[LinkOverride, ...] = ()
    partitions: PartitionSchedule = field(default_factory=PartitionSchedule)
    radio: str = "per_sender"  # one of RADIO_MODES
    source: str = "<scenario>"
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ resolve
    def _signature(self, src: int, dst: int) -> tuple[str, tuple[int, ...]]:
        cls = _link_class(src, dst)
        return cls, tuple(i for i, o in enumerate(self.overrides) if o.matches(src, dst))

    def _resolve(self, sig: tuple[str, tuple[int, ...]], cli: Mapping[str, Any] | None) -> NetemConfig:
        key = (sig, tuple(sorted(cli.items())) if cli else None)
        cfg = self._cache.get(key)
        if cfg is not None:
            return cfg
        cls, idx = sig
        layers: list[tuple[Mapping[str, Any], str]] = [(self.default, f"{self.source}.links.default")]
        if cls in self.classes:
            layers.append((self.classes[cls], f"{self.source}.links.{cls}"))
        layers += [(self.overrides[i].settings, self.overrides[i].where) for i in idx]
        if cli:
            layers.append((cli, "command line"))
        try:
            cfg = NetemConfig.from_layers(*layers)
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None
        self._cache[key] = cfg
        return cfg

    def config(self, src: int, dst: int, cli: Mapping[str, Any] | None = None) -> NetemConfig:
        """The model of the directed link ``src -> dst`` (sysids), CLI flags on top."""
        return self._resolve(self._signature(src, dst), _hashable(cli))

    def addresses(self) -> list[int]:
        return [*range(1, self.n_robots + 1), GCS_SYSID]

    def check(self, cli: Mapping[str, Any] | None = None) -> None:
        """Resolve every directed link once: raises the first :class:`ScenarioError`."""
        cli = _hashable(cli)
        seen: set = set()
        for a in self.addresses():
            for b in self.addresses():
                if a != b:
                    sig = self._signature(a, b)
                    if sig not in seen:
                        seen.add(sig)
                        self._resolve(sig, cli)

    @property
    def is_perfect(self) -> bool:
        return not self.default and not self.classes and not self.overrides and not self.partitions.windows


def _hashable(cli: Mapping[str, Any] | None) -> dict[str, Any] | None:
    if not cli:
        return None
    return {k: tuple(v) if isinstance(v, list) else v for k, v in cli.items()}


# --------------------------------------------------------------------------- parsing


def _settings(value: Any, where: str) -> dict[str, Any]:
    # Keys and values are checked when every directed link is resolved (LinkPlan.check):
    # a layer alone may lean on a lower one (reorder needs a delay set by the default).
    if not isinstance(value, dict):
        raise ScenarioError(f"{where}: expected a table of link settings, got {value!r}")
    return dict(value)


def _address(value: Any, where: str, n: int) -> int:
    if value == "gcs":
        return GCS_SYSID
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= n:
        raise ScenarioError(f'{where}: expected a robot sysid 1..{n} or "gcs", got {value!r}')
    return value


def parse_links(data: Any, source: str, n_robots: int) -> LinkPlan:
    """Validate a scenario's ``[links]`` table (``data``) for ``n_robots`` robots."""
    where = f"{source}.links"
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: expected a table")
    for key in data:
        if key not in _TOP_KEYS:
            raise ScenarioError(f"{where}: unknown key '{key}' (known keys: {', '.join(_TOP_KEYS)})")
    plan = LinkPlan(n_robots=n_robots, source=source)
    if "default" in data:
        plan.default = _settings(data["default"], f"{where}.default")
    plan.classes = {c: _settings(data[c], f"{where}.{c}") for c in CLASSES if c in data}
    radio = data.get("radio", "per_sender")
    if radio not in RADIO_MODES:
        raise ScenarioError(f"{where}.radio: expected one of {', '.join(RADIO_MODES)}, got {radio!r}")
    plan.radio = radio

    items = data.get("override", [])
    if not isinstance(items, list):
        raise ScenarioError(f"{where}.override: expected an array of tables ([[links.override]])")
    overrides = []
    for i, item in enumerate(items):
        at = f"{where}.override[{i}]"
        if not isinstance(item, dict):
            raise ScenarioError(f"{at}: expected a table")
        if not any(k in item for k in _OVERRIDE_ADDR):
            raise ScenarioError(f"{at}: needs 'from' and/or 'to' (a sysid 1..{n_robots} or \"gcs\")")
        src = _address(item["from"], f"{at}.from", n_robots) if "from" in item else None
        dst = _address(item["to"], f"{at}.to", n_robots) if "to" in item else None
        if src is not None and src == dst:
            raise ScenarioError(f"{at}: 'from' and 'to' are the same address ({item['from']!r})")
        settings = {k: v for k, v in item.items() if k not in _OVERRIDE_ADDR}
        overrides.append(LinkOverride(src, dst, _settings(settings, at), at))
    plan.overrides = tuple(overrides)

    parts = data.get("partition")
    if parts is not None:
        if not isinstance(parts, list):
            raise ScenarioError(f"{where}.partition: expected an array of tables ([[links.partition]])")
        fixed = []
        for i, item in enumerate(parts):
            if isinstance(item, dict) and "groups" in item:
                item = dict(item)
                item["groups"] = _partition_groups(item["groups"], f"{where}.partition[{i}].groups", n_robots)
            fixed.append(item)
        try:
            plan.partitions = PartitionSchedule.from_list(fixed, f"{where}.partition")
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None
    plan.check()
    return plan


def _partition_groups(groups: Any, where: str, n: int) -> Any:
    """Map "gcs" to its sysid and check robot sysids against N (the rest: PartitionSchedule)."""

    def fix(group: Any) -> Any:
        if not isinstance(group, list):
            return group
        out = []
        for s in group:
            if s == "gcs":
                s = GCS_SYSID
            elif isinstance(s, int) and not isinstance(s, bool) and not 1 <= s <= n:
                raise ScenarioError(f'{where}: expected robot sysids 1..{n} or "gcs", got {s!r}')
            out.append(s)
        return out

    if isinstance(groups, dict):
        return {k: fix(v) for k, v in groups.items()}
    if isinstance(groups, list):
        return [fix(g) for g in groups]
    return groups


def describe(cfg: NetemConfig) -> str:
    """Short human description of a link (netem arguments plus range/outages)."""
    parts = [cfg.netem_args()] if cfg.netem_args() else []
    if cfg.range_m is not None:
        parts.append(f"range {cfg.range_m:g}m")
    if cfg.outages:
        parts.append(f"{len(cfg.outages)} outage(s)")
    return " ".join(parts) or "perfect"


__all__ = [
    "CLASSES",
    "GCS_SYSID",
    "RADIO_MODES",
    "LinkOverride",
    "LinkPlan",
    "describe",
    "parse_links",
    "sysid_of",
]
