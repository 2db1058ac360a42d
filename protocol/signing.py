"""MAVLink 2 message signing: a shared key, signed sends, and a verifier that checks in the right order.

A signed MAVLink 2 frame carries 13 more bytes after its CRC: ``link_id`` (1),
``timestamp`` (6, little-endian, units of 10 µs since 2015-01-01 00:00 UTC)
and ``signature`` (6): the first 48 bits of
SHA-256(secret_key + header + payload + CRC + link_id + timestamp).

Sending uses pymavlink's own signing on the endpoint (:class:`Signer` sets
``mav.signing``), but the timestamp comes from the caller's clock: in lockstep
SITL a fixed epoch plus simulated time, so signed runs stay byte-for-byte
deterministic; on a real link the wall clock (:func:`wall_timestamp`).

Receiving uses :class:`Verifier`, not pymavlink's ``check_signature``. pymavlink
stores a stream's timestamp *before* it checks the signature, so one forged frame
with a huge timestamp makes every later legitimate frame of that stream look like
a replay. Here the signature is checked first; only a correctly signed frame has
its timestamp compared with its stream's last one (stream = sysid, compid,
link_id), and the stream state changes only after both checks pass.
"""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from . import mavlink_swarmcov as mavlink

KEY_LEN = 32
SIGNATURE_LEN = 13  # link_id + timestamp + signature
IFLAG_SIGNED = 0x01
TICKS_PER_S = 100_000  # signing timestamp unit: 10 µs
UNIX_2015 = 1_420_070_400  # 2015-01-01 00:00:00 UTC, the signing epoch
# Lockstep SITL: simulated t = 0 is 2025-01-01 00:00:00 UTC. Fixed, so signed runs repeat exactly.
SITL_EPOCH = (1_735_689_600 - UNIX_2015) * TICKS_PER_S
DEFAULT_WINDOW_S = 60.0  # the spec: a new stream may be at most one minute behind the receiver
# Link ids, each party its own: on the radio the ground station is 0 and robot i its sysid
# (1..250); on a robot's vehicle link the firmware (companion side) and the autopilot or
# simulator have these two.
GCS_LINK_ID = 0
COMPANION_LINK_ID = 251
AUTOPILOT_LINK_ID = 252
FINGERPRINT_LEN = 8  # bytes of a key fingerprint (16 hex digits)
_TS_MAX = (1 << 48) - 1


class SigningError(ValueError):
    """A signing key or option that cannot be used."""


def key_from_text(text: str) -> bytes:
    """A 32-byte secret from 64 hex digits, or from a passphrase as MAVProxy does (SHA-256 of its UTF-8)."""
    if not isinstance(text, str) or not text.strip():
        raise SigningError("signing key: expected 64 hex digits or a non-empty passphrase")
    s = text.strip()
    if len(s) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(s)
        except ValueError:
            pass
    return hashlib.sha256(text.encode("utf-8")).digest()


def key_fingerprint(key: bytes) -> str:
    """A short public name of a key (16 hex digits): SHA-256 of a fixed prefix and the key.

    Recordings of signed runs store this instead of the key, so a replay can tell a
    wrong key from a damaged recording. It reveals no more than the signed frames
    next to it, which already let anyone test a guessed key."""
    return hashlib.sha256(b"swarmcov signing key fingerprint\0" + bytes(key)).digest()[:FINGERPRINT_LEN].hex()


def wall_timestamp() -> int:
    """The signing timestamp of the wall clock now (for real-time links, never lockstep)."""
    return int((time.time() - UNIX_2015) * TICKS_PER_S)


def _msgid(name_or_id: int | str) -> int:
    if isinstance(name_or_id, int) and not isinstance(name_or_id, bool):
        if name_or_id not in mavlink.mavlink_map:
            raise SigningError(f"allow_unsigned: unknown message id {name_or_id}")
        return name_or_id
    mid = getattr(mavlink, f"MAVLINK_MSG_ID_{str(name_or_id).upper()}", None)
    if mid is None:
        raise SigningError(f"allow_unsigned: unknown message {name_or_id!r}")
    return mid


@dataclass(frozen=True)
class SigningConfig:
    """What one party needs to sign and verify.

    ``key``: the shared 32-byte secret. ``link_id``: this party's link id (each
    party its own). ``epoch``: the signing timestamp at local time ``t_us = 0``
    (:data:`SITL_EPOCH` in lockstep). ``require``: reject unsigned frames, except
    the ids in ``allow_unsigned`` (the spec allows e.g. RADIO_STATUS from a
    radio that cannot sign). ``window_s``: how far behind the receiver's clock a
    new stream's first timestamp may be.
    """

    key: bytes
    link_id: int = 0
    epoch: int = SITL_EPOCH
    require: bool = True
    allow_unsigned: frozenset[int] = frozenset()
    window_s: float = DEFAULT_WINDOW_S

    def __post_init__(self) -> None:
        if not isinstance(self.key, (bytes, bytearray)) or len(self.key) != KEY_LEN:
            raise SigningError(f"signing key: expected {KEY_LEN} bytes")
        if not (isinstance(self.link_id, int) and 0 <= self.link_id <= 255):
            raise SigningError(f"signing link_id: expected 0..255, got {self.link_id!r}")
        if not (isinstance(self.epoch, int) and 0 <= self.epoch <= _TS_MAX):
            raise SigningError(f"signing epoch: expected 0..2^48-1, got {self.epoch!r}")
        if not (isinstance(self.window_s, (int, float)) and 0 <= self.window_s < 1e6):
            raise SigningError(f"signing window_s: expected a number of seconds in [0, 1e6), got {self.window_s!r}")
        object.__setattr__(self, "key", bytes(self.key))
        object.__setattr__(self, "allow_unsigned", frozenset(_msgid(m) for m in self.allow_unsigned))

    @classmethod
    def from_text(cls, text: str, allow_unsigned: Iterable[int | str] = (), **kw) -> SigningConfig:
        return cls(key_from_text(text), allow_unsigned=frozenset(allow_unsigned), **kw)

    def for_link(self, link_id: int) -> SigningConfig:
        """The same key and options for another party."""
        return dataclasses.replace(self, link_id=link_id)

    def on_wall_clock(self, t_us_now: int = 0) -> SigningConfig:
        """The same configuration for a real-time party whose local clock reads ``t_us_now``
        now: its timestamps then follow the wall clock (never use this in lockstep)."""
        return dataclasses.replace(self, epoch=wall_timestamp() - t_us_now // 10)

    def timestamp(self, t_us: int) -> int:
        """Signing timestamp (10 µs units since 2015) at local time ``t_us``."""
        return self.epoch + t_us // 10

    def attach(self, mav: mavlink.MAVLink) -> Signer:
        return Signer(mav, self)

    def verifier(self, clock: Callable[[], int] | None = None) -> Verifier:
        return Verifier(self, clock)


class Signer:
    """Makes an endpoint sign everything it sends, with timestamps from the caller's clock.

    pymavlink adds 1 to the timestamp after every signed frame; :meth:`at` moves it
    up to the caller's time and never back, so a stream's timestamps strictly
    increase however many frames share one 10 µs tick.
    """

    __slots__ = ("cfg", "mav")

    def __init__(self, mav: mavlink.MAVLink, cfg: SigningConfig) -> None:
        self.mav = mav
        self.cfg = cfg
        s = mav.signing
        s.secret_key = cfg.key
        s.link_id = cfg.link_id
        s.timestamp = cfg.epoch
        s.sign_outgoing = True

    def at(self, t_us: int) -> None:
        s = self.mav.signing
        s.timestamp = max(s.timestamp, self.cfg.epoch + t_us // 10)


class Verifier:
    """Checks incoming frames: signature first, then the stream's timestamp, then updates state.

    :meth:`check` takes one whole CRC-valid frame and the receiver's clock (a
    signing timestamp; ``clock()`` when not given, the wall clock by default).
    Counters: ``unsigned`` (unsigned and not allowed), ``bad_signature``,
    ``replayed`` (timestamp not above the stream's last, or a new stream further
    behind the receiver's clock than the window), ``accepted`` (signed and
    accepted), ``allowed_unsigned`` (unsigned, let through by configuration).
    """

    def __init__(self, cfg: SigningConfig, clock: Callable[[], int] | None = None) -> None:
        self.cfg = cfg
        self._h0 = hashlib.sha256(cfg.key)
        self._require = cfg.require
        self._allow = cfg.allow_unsigned
        self._window = round(cfg.window_s * TICKS_PER_S)
        self.clock = clock or wall_timestamp
        self.streams: dict[tuple[int, int, int], int] = {}  # (sysid, compid, link_id) -> last timestamp
        self.unsigned = 0
        self.bad_signature = 0
        self.replayed = 0
        self.accepted = 0
        self.allowed_unsigned = 0

    @property
    def rejected(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed

    def counters(self) -> dict[str, int]:
        return {"accepted": self.accepted, "unsigned": self.unsigned, "bad_signature": self.bad_signature,
                "replayed": self.replayed, "allowed_unsigned": self.allowed_unsigned}  # fmt: skip

    def check(self, raw: bytes, now: int | None = None) -> bool:
        """True if ``raw`` (one whole frame, CRC already checked) may be used."""
        if not raw[2] & IFLAG_SIGNED:
            if not self._require or (raw[7] | (raw[8] << 8) | (raw[9] << 16)) in self._allow:
                self.allowed_unsigned += 1
                return True
            self.unsigned += 1
            return False
        if len(raw) != 10 + raw[1] + 2 + SIGNATURE_LEN:
            self.bad_signature += 1
            return False
        # 1. The signature, before anything in the frame is believed.
        h = self._h0.copy()
        h.update(raw[:-6])
        if not hmac.compare_digest(h.digest()[:6], raw[-6:]):
            self.bad_signature += 1
            return False
        # 2. The timestamp, now known to come from a key holder.
        ts = int.from_bytes(raw[-12:-6], "little")
        stream = (raw[5], raw[6], raw[-13])
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                self.replayed += 1
                return False
        else:
            if now is None:
                now = self.clock()
            if ts + self._window < now:
                self.replayed += 1
                return False
        # 3. Only now the state.
        self.streams[stream] = ts
        self.accepted += 1
        return True
