"""MAVLink 2 message signing (mavlink.io "Message Signing"): keys, signing, verification, the per-link gates.

Wire format: a signed frame has incompat flag 0x01 set and 13 bytes after its CRC::

    link_id (1 byte) | timestamp (6 bytes, little endian) | signature (6 bytes)
    signature = first 6 bytes of SHA-256(secret_key + header + payload + CRC + link_id + timestamp)

`header` is the whole 10-byte MAVLink 2 header from the start byte 0xFD, flags included; the CRC
(CRC-16/MCRF4XX + CRC_EXTRA) covers the header after the start byte and the payload only, never the
signature, but it does cover the incompat flags, so setting the signed flag means a new CRC.

Timestamps are in 10 us units since 2015-01-01 00:00 UTC (`SIGNING_EPOCH_UNIX_S`), 48 bits. A sender's
timestamps strictly increase on each link (`TimestampClock`: the wall clock, but at least the last one + 1,
and never below the newest timestamp accepted from a peer). A receiver keeps the last timestamp of every
stream, a stream being (sysid, compid, link_id); a frame whose timestamp is not newer than its stream's is a
replay. A stream seen for the first time is accepted only if its timestamp is at most one minute
(`NEW_STREAM_WINDOW`, 6,000,000 units) behind the receiver's local timestamp. The signature is checked
before any timestamp is recorded (as the MAVLink C library does), so a forged frame cannot advance a
stream and lock its owner out.

Keys are 32-byte secrets: a key file holds the 32 raw bytes, or 64 hexadecimal digits; a passphrase file
holds one line whose SHA-256 is the key (MAVProxy's `signing setup PASSPHRASE` and QGroundControl derive
their keys this way).

The gates (the gateway's use of the primitives, one per link):

* `GcsGate` verifies every frame of one GCS link that has a key and, by `signing.gcs` (`GCS_MODES`), drops
  the frames that are not authenticated: `required` all of them, `required_for_control` those whose
  message the policy table does not classify `pass`, `optional` none (they travel marked unauthenticated).
  It is the link's admission in the router (`GcsGate.install`: `Router.set_admission`), so it judges each
  frame right before the router routes it; `authenticated(link, frame)` then says whether the frame being
  routed was verified, for guards that let only authenticated links relax something.
* The gateway's own frames to a GCS link with a key (STATUSTEXT, its parameters, the answers it gives) are
  signed with that key (`Router.set_own_signer`), so a client that refuses unsigned frames still hears it.
* `VehicleSigning` signs what the gateway rewrites or originates toward the vehicle with the vehicle link's
  key (link id `GATEWAY_LINK_ID`, its own timestamps); frames forwarded unchanged keep their signature.
  It notices a vehicle that signs its own frames; without a key for it (or with another key than the
  vehicle's), a frame the gateway would have to change cannot be made acceptable, and `can_rewrite()` is
  False: the caller drops it (fails closed). That includes setpoints the filter passes today: the gateway
  keeps them safe by re-judging and re-sending them (the held setpoint), which the vehicle would refuse.
  With the key it is also the vehicle link's admission: once the vehicle's frames verify, frames on that
  link that do not (unsigned, forged, replayed) are dropped, so the vehicle state is what the vehicle signed.

`SigningSettings` is the `signing:` section of the configuration; `setup` builds all of it on the router.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import math
import re
import time
import weakref
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping

from gateway.mavlink import messages
from gateway.mavlink.frames import (HEADER_LEN_V2, IFLAG_SIGNED, MESSAGES, SIGNATURE_LEN, STX_V2,
                                    x25_crc)
from gateway.safety.checks import ConfigError, section_fields

if TYPE_CHECKING:
    from gateway.mavlink.links import Link
    from gateway.mavlink.router import Router

KEY_LEN = 32
SIGNING_EPOCH_UNIX_S = 1420070400          # 2015-01-01 00:00:00 UTC, in seconds since the Unix epoch
UNITS_PER_S = 100_000                      # timestamp units (10 us) per second
NEW_STREAM_WINDOW = 60 * UNITS_PER_S       # a new stream may be this far behind the local timestamp
TIMESTAMP_MAX = (1 << 48) - 1
MAX_STREAMS = 64                           # streams remembered per verifier (the C library: 16)
GATEWAY_LINK_ID = messages.MAV_COMP_ID_ONBOARD_COMPUTER   # link id of the frames the gateway signs (its compid)
GCS_MODES = ("off", "optional", "required_for_control", "required")
DROP_NOTICE_PERIOD_S = 10.0                # at most one notice per drop reason and message per period,
NOTICE_GAP_S = 1.0                         # and at most one per gate per second (a flood is counted, not said)
#: What radios insert unsigned and ArduPilot accepts so (GCS_Signing.cpp accept_list).
UNSIGNED_RADIO_MSGIDS = frozenset((messages.MSG_IDS["RADIO_STATUS"], messages.MSG_IDS["RADIO"]))
VEHICLE_NOTICE_PERIOD_S = 10.0             # "signing key needed" repeated this often while it holds


class KeyFileError(ValueError):
    """A key or passphrase file that cannot be used; str(e) names the file and the reason."""


# ------------------------------------------------------------------------------------------------ keys

def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key of a passphrase: SHA-256 of its UTF-8 bytes (MAVProxy, QGroundControl)."""
    if not passphrase:
        raise ValueError("empty passphrase")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def read_key_file(path: str | Path) -> bytes:
    """A 32-byte secret from a file of exactly 32 bytes, or of 64 hex digits (surrounding whitespace
    allowed). Raises KeyFileError."""
    data = _read(path)
    if len(data) == KEY_LEN:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise KeyFileError(f"{path}: a key file holds 32 bytes or 64 hex digits, found {len(data)} bytes")


def read_passphrase_file(path: str | Path) -> bytes:
    """The key of the passphrase on the first line of a file (line end not included). Raises KeyFileError."""
    data = _read(path)
    line = data.split(b"\n", 1)[0].rstrip(b"\r")
    try:
        return key_from_passphrase(line.decode("utf-8"))
    except UnicodeDecodeError:
        raise KeyFileError(f"{path}: the passphrase is not UTF-8 text") from None
    except ValueError:
        raise KeyFileError(f"{path}: the first line (the passphrase) is empty") from None


def _read(path: str | Path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as e:
        raise KeyFileError(f"{path}: cannot read the key: {e.strerror or e}") from None


def _check_key(key: bytes) -> bytes:
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_LEN:
        raise ValueError("a MAVLink signing key is 32 bytes")
    return bytes(key)


# ------------------------------------------------------------------------------------------ timestamps

def unix_to_timestamp(unix_s: float) -> int:
    """Seconds since 1970-01-01 UTC -> signing timestamp (10 us units since 2015-01-01 UTC, >= 0)."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * UNITS_PER_S))


class TimestampClock:
    """A link's local signing timestamp: the wall clock `wall()` (s since 1970 UTC), but never going back.

    `next()` is the timestamp for the next frame signed: at least one more than the last one issued and than
    any accepted incoming timestamp (`observe`); `now()` is the local timestamp new streams are judged by.
    """

    def __init__(self, wall: Callable[[], float] = time.time) -> None:
        self.wall = wall
        self._last = 0

    def now(self) -> int:
        """The local timestamp: max(wall clock, last issued or observed)."""
        return max(unix_to_timestamp(self.wall()), self._last)

    def next(self) -> int:
        """A timestamp for a frame to sign: strictly greater than every one issued or observed before."""
        ts = max(unix_to_timestamp(self.wall()), self._last + 1)
        if ts > TIMESTAMP_MAX:
            raise OverflowError("MAVLink signing timestamp exhausted (48 bits)")
        self._last = ts
        return ts

    def observe(self, timestamp: int) -> None:
        """An accepted incoming timestamp: the local timestamp never falls behind it (the spec's rule)."""
        if timestamp > self._last:
            self._last = timestamp


# -------------------------------------------------------------------------------------- sign / verify

def signature_block(key: bytes, frame: bytes | bytearray | memoryview, link_id: int, timestamp: int) -> bytes:
    """The 13-byte block for `frame` (a MAVLink 2 frame with its signed flag set, ending at its CRC)."""
    if not 0 <= link_id <= 255:
        raise ValueError("link_id must be 0..255")
    if not 0 <= timestamp <= TIMESTAMP_MAX:
        raise ValueError("timestamp must fit in 48 bits")
    head = bytes((link_id,)) + timestamp.to_bytes(6, "little")
    return head + hashlib.sha256(key + bytes(frame) + head).digest()[:6]


def sign(frame: bytes, key: bytes, link_id: int, timestamp: int) -> bytes:
    """`frame` signed: the signed incompat flag set, the CRC recomputed for that header, a signature block
    for (`key`, `link_id`, `timestamp`) appended. An existing signature is replaced. Header fields, payload
    and its length are kept as they are. Raises ValueError for a MAVLink 1 frame (it cannot be signed) or a
    frame without the flag whose message the dialect does not know (its CRC cannot be recomputed)."""
    key = _check_key(key)
    if len(frame) < HEADER_LEN_V2 + 2 or frame[0] != STX_V2:
        raise ValueError("only MAVLink 2 frames can be signed")
    end = HEADER_LEN_V2 + frame[1]
    if len(frame) < end + 2:
        raise ValueError("truncated frame")
    body = bytearray(frame[:end])
    crc = bytes(frame[end:end + 2])
    if not body[2] & IFLAG_SIGNED:
        msgid = body[7] | (body[8] << 8) | (body[9] << 16)
        info = MESSAGES.get(msgid)
        if info is None:
            raise ValueError(f"msgid {msgid} is not in the dialect: its CRC cannot be recomputed")
        body[2] |= IFLAG_SIGNED
        crc = x25_crc(body[1:], info.crc_extra).to_bytes(2, "little")
    unsigned = bytes(body) + crc
    return unsigned + signature_block(key, unsigned, link_id, timestamp)


class Result(enum.Enum):
    """What `Verifier.verify` found."""

    OK = "ok"                          # signed with the key, newer than its stream
    UNSIGNED = "unsigned"              # MAVLink 1, or MAVLink 2 without the signed flag
    BAD_SIGNATURE = "bad_signature"    # flag set but the signature does not match the key (or is cut short)
    REPLAY = "replay"                  # timestamp not newer than the last one of its stream
    OLD_STREAM = "old_stream"          # a new stream more than one minute behind the local timestamp
    TOO_MANY_STREAMS = "too_many_streams"


class Verifier:
    """Checks signed frames against one key, with replay protection per (sysid, compid, link_id) stream.

    `clock` is the link's local timestamp (new streams are judged against `clock.now()`; accepted timestamps
    advance it). At most `max_streams` streams are remembered; a further new stream is refused. `counts`
    holds one count per Result value. Without a key (None) no signature is ever good.
    """

    def __init__(self, key: bytes | None, clock: TimestampClock | None = None,
                 max_streams: int = MAX_STREAMS) -> None:
        self.key = None if key is None else _check_key(key)
        self.clock = clock if clock is not None else TimestampClock()
        self.max_streams = max_streams
        self.streams: dict[tuple[int, int, int], int] = {}
        self.counts: Counter[str] = Counter()

    def verify(self, frame: bytes | bytearray | memoryview) -> Result:
        """Judge one whole frame (as the splitter cut it). Records the stream's timestamp only when OK."""
        r = self._verify(frame)
        self.counts[r.value] += 1
        return r

    def _verify(self, frame: bytes | bytearray | memoryview) -> Result:
        if len(frame) < HEADER_LEN_V2 or frame[0] != STX_V2 or not frame[2] & IFLAG_SIGNED:
            return Result.UNSIGNED
        end = HEADER_LEN_V2 + frame[1] + 2
        if len(frame) != end + SIGNATURE_LEN or self.key is None:
            return Result.BAD_SIGNATURE
        expected = hashlib.sha256(self.key + bytes(frame[:end + 7])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(frame[end + 7:end + 13])):
            return Result.BAD_SIGNATURE
        timestamp = int.from_bytes(frame[end + 1:end + 7], "little")
        stream = (frame[5], frame[6], frame[end])
        last = self.streams.get(stream)
        if last is None:
            if len(self.streams) >= self.max_streams:
                return Result.TOO_MANY_STREAMS
            if timestamp + NEW_STREAM_WINDOW < self.clock.now():
                return Result.OLD_STREAM
        elif timestamp <= last:
            return Result.REPLAY
        self.streams[stream] = timestamp
        self.clock.observe(timestamp)
        return Result.OK


class Signer:
    """Signs frames for one link: `key`, the link id, and the link's `TimestampClock`."""

    def __init__(self, key: bytes, link_id: int = GATEWAY_LINK_ID, clock: TimestampClock | None = None) -> None:
        if not 0 <= link_id <= 255:
            raise ValueError("link_id must be 0..255")
        self.key = _check_key(key)
        self.link_id = link_id
        self.clock = clock if clock is not None else TimestampClock()
        self.signed = 0

    def sign(self, frame: bytes) -> bytes:
        """`frame` signed with the next timestamp (see `sign`)."""
        out = sign(frame, self.key, self.link_id, self.clock.next())
        self.signed += 1
        return out


# -------------------------------------------------------------------------------------------- the gates

_GATES: "weakref.WeakKeyDictionary[Link, GcsGate]" = weakref.WeakKeyDictionary()


def authenticated(link: "Link", frame: bytes) -> bool:
    """True if `frame`, the frame from `link` being routed now, carried a valid, fresh signature of the
    link's key. False for links without a key or with `signing.gcs: off`, and for any other frame."""
    gate = _GATES.get(link)
    return gate is not None and gate.is_current(frame)


class GcsGate:
    """Verifies the frames of one GCS link and drops those `mode` requires to be authenticated.

    mode: "optional" | "required_for_control" | "required" (`GCS_MODES`; "off" installs no gate).
    pass_msgids: message ids the policy table classifies `pass` (required_for_control lets those through
    unauthenticated). notify(text): says why frames are dropped, at most once per reason and message per
    `DROP_NOTICE_PERIOD_S` and once per `NOTICE_GAP_S` of `clock()` (monotonic s). Counters:
    `verifier.counts` (every verdict) and `dropped` (reason -> frames dropped).
    """

    def __init__(self, name: str, verifier: Verifier, mode: str, pass_msgids: Iterable[int],
                 notify: Callable[[str], None] | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        if mode not in GCS_MODES[1:]:
            raise ValueError(f"signing mode must be one of {', '.join(GCS_MODES[1:])}, got {mode!r}")
        self.name = name
        self.verifier = verifier
        self.mode = mode
        self.pass_msgids = frozenset(pass_msgids)
        self.notify = notify
        self.clock = clock
        self.dropped: Counter[str] = Counter()
        self._current: bytes | None = None
        self._noticed: dict[tuple[str, int], float] = {}
        self._last_notice = -math.inf

    def admit(self, frame: bytes, msgid: int) -> bool:
        """Verify `frame` (of `msgid`); True if it is to be routed. It becomes the current frame, the one
        `is_current` recognises while it is routed, only when it is authenticated."""
        r = self.verifier.verify(frame)
        if r is Result.OK:
            self._current = frame
            return True
        self._current = None
        if self.mode == "optional" or (self.mode == "required_for_control" and msgid in self.pass_msgids):
            return True
        self.dropped[r.value] += 1
        self._notice(r, msgid)
        return False

    def is_current(self, frame: bytes) -> bool:
        """True if `frame` is the authenticated frame being routed."""
        cur = self._current
        return cur is not None and (frame is cur or frame == cur)

    def install(self, router: "Router", link: "Link") -> None:
        """Judge every frame read from `link` first (`Router.set_admission`, before the router runs) and
        register the gate for `authenticated`. A link has at most one gate."""
        if link in _GATES:
            raise ValueError(f"{self.name}: the link has a signing gate already")
        router.set_admission(link, self.admit)
        _GATES[link] = self

    def _notice(self, r: Result, msgid: int) -> None:
        if self.notify is None:
            return
        now = self.clock()
        info = MESSAGES.get(msgid)
        key = (r.value, msgid if info is not None else -1)    # bounded: unknown ids share one entry
        last = self._noticed.get(key)
        if (last is not None and now - last < DROP_NOTICE_PERIOD_S) or now - self._last_notice < NOTICE_GAP_S:
            return
        self._noticed[key] = self._last_notice = now
        name = info.name if info is not None else "unknown message"
        self.notify(f"{self.name}: {r.value.replace('_', ' ')} {name} dropped (signing {self.mode})")

    def status(self) -> str:
        """`NAME sig ok N unsigned N bad N replay N drop N` for the status line."""
        c = self.verifier.counts
        bad = c["bad_signature"] + c["old_stream"] + c["too_many_streams"]
        return (f"{self.name} sig ok {c['ok']} unsigned {c['unsigned']} bad {bad} replay {c['replay']}"
                f" drop {sum(self.dropped.values())}")


class VehicleSigning:
    """Signing toward the vehicle: `signer` (the vehicle link's key) or None when the gateway holds no key.

    `observe(frame)` is fed the vehicle's frames: a signed one shows that the vehicle signs, and so may refuse
    unsigned frames; with a key, its signature is checked too (a vehicle signing with another key refuses
    ours). `sign(frame)` signs a frame the gateway rewrote or made, when there is a key. `can_rewrite()` is
    False when the vehicle signs and the gateway has no key it accepts: a changed frame would be refused, so
    the caller drops what it cannot forward unchanged (fail closed), never the original instead. `refused`
    counts the frames the caller dropped for that reason.

    With a key, `admit` is the vehicle link's admission: once the vehicle's frames verified with the key,
    what comes over the vehicle link unsigned, badly signed or replayed is dropped (`dropped`, by reason),
    RADIO_STATUS/RADIO excepted (radios insert them unsigned, ArduPilot accepts them so): the vehicle's
    state then comes only from frames the vehicle signed. `notify(text)`, at most every
    `DROP_NOTICE_PERIOD_S` of `clock()`, says so.
    """

    def __init__(self, signer: Signer | None, notify: Callable[[str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.signer = signer
        self.vehicle_signs = False
        self.key_mismatch = False
        self.refused = 0
        self.verifier = Verifier(signer.key, signer.clock) if signer is not None else None
        self.verified = False
        self.dropped: Counter[str] = Counter()
        self.notify = notify
        self.clock = clock
        self._noticed = -math.inf

    def admit(self, frame: bytes, msgid: int) -> bool:
        """The vehicle link's admission (see the class docstring): True to route `frame` (of `msgid`)."""
        if self.verifier is None:
            return True
        r = self.verifier.verify(frame)
        if r is Result.OK:
            self.verified = True
            return True
        if not self.verified or msgid in UNSIGNED_RADIO_MSGIDS:
            return True
        self.dropped[r.value] += 1
        now = self.clock()
        if self.notify is not None and now - self._noticed >= DROP_NOTICE_PERIOD_S:
            self._noticed = now
            self.notify(f"vehicle link: {r.value.replace('_', ' ')} frame dropped (the vehicle signs)")
        return False

    def observe(self, frame: bytes) -> str:
        """Judge one vehicle frame; return a notice when what the gateway can do changed ('' otherwise)."""
        if frame[0] != STX_V2 or not frame[2] & IFLAG_SIGNED:
            return ""
        was = self.can_rewrite()
        self.vehicle_signs = True
        if self.signer is not None:
            end = HEADER_LEN_V2 + frame[1] + 2
            ok = len(frame) == end + SIGNATURE_LEN and hmac.compare_digest(
                hashlib.sha256(self.signer.key + bytes(frame[:end + 7])).digest()[:6], bytes(frame[end + 7:]))
            if ok:
                self.signer.clock.observe(int.from_bytes(frame[end + 1:end + 7], "little"))
            self.key_mismatch = not ok
        return self.notice() if was != self.can_rewrite() else ""

    def can_rewrite(self) -> bool:
        """False when a frame changed by the gateway would be refused by the vehicle (it signs; no key, or
        not its key)."""
        return not self.vehicle_signs or (self.signer is not None and not self.key_mismatch)

    def sign(self, frame: bytes) -> bytes:
        """`frame` signed with the vehicle key, or unchanged without a key (or for MAVLink 1)."""
        if self.signer is None or frame[0] != STX_V2:
            return frame
        return self.signer.sign(frame)

    def reason(self) -> str:
        """Why a changed frame cannot be sent ('' when it can)."""
        if self.can_rewrite():
            return ""
        return "signing key needed" if self.signer is None else "vehicle signs with another key"

    def notice(self) -> str:
        """What the gateway says about the vehicle's signing ('' when it can sign what it changes)."""
        reason = self.reason()
        return f"vehicle signs MAVLink: {reason}; setpoints and changed commands dropped" if reason else ""

    def start_notice(self) -> str:
        """What the gateway says at start."""
        if self.signer is None:
            return "no vehicle signing key: if the vehicle signs, setpoints and changed commands are dropped"
        return "frames the gateway changes or sends to the vehicle are signed with the vehicle key"

    def status(self) -> str:
        """For the status line."""
        state = "SIGNS" if self.vehicle_signs else "unsigned"
        key = "no key" if self.signer is None else ("KEY MISMATCH" if self.key_mismatch else "key")
        signed = 0 if self.signer is None else self.signer.signed
        return (f"vehicle sig {state} {key} signed {signed} refused {self.refused}"
                f" drop {sum(self.dropped.values())}")


# ------------------------------------------------------------------------------------- configuration

_SECTION = "signing"
_LINK_NAME = re.compile(r"vehicle|gcs[0-9]*")


@dataclass(frozen=True)
class SigningSettings:
    """The `signing:` section of the configuration.

    gcs: what GCS frames must be (`GCS_MODES`): "off" (not verified), "optional" (verified, unauthenticated
    ones still routed), "required_for_control" (frames the policy does not `pass` must be authenticated),
    "required" (every frame). YAML reads a bare `off` as false, which is taken as "off".
    keys: link name -> key file (32 bytes, or 64 hex digits); passphrases: link name -> passphrase file (the
    key is the SHA-256 of its first line). Link names: "vehicle", and "gcs" for every GCS link or "gcsN" for
    the Nth of several (a "gcsN" entry wins over "gcs"). The required modes need a GCS key.
    Every file is read when the settings are made, so a missing or malformed one is a ConfigError.
    """

    gcs: str = "off"
    keys: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))
    passphrases: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self) -> None:
        p = _SECTION
        given: object = self.gcs
        mode = "off" if given is False else given             # YAML reads a bare off as false
        if mode not in GCS_MODES:
            raise ConfigError(f"{p}.gcs", f"must be one of {', '.join(GCS_MODES)}, got {self.gcs!r}")
        object.__setattr__(self, "gcs", mode)
        tables = {}
        for kind in ("keys", "passphrases"):
            table = getattr(self, kind)
            if table is None:
                table = {}
            if not isinstance(table, Mapping):
                raise ConfigError(f"{p}.{kind}", "must be a mapping of link names (vehicle, gcs, gcsN) to files")
            for name, path in table.items():
                if not isinstance(name, str) or not _LINK_NAME.fullmatch(name):
                    raise ConfigError(f"{p}.{kind}.{name}", "unknown link name (vehicle, gcs or gcsN)")
                if not isinstance(path, str) or not path:
                    raise ConfigError(f"{p}.{kind}.{name}", f"must be a file path, got {path!r}")
            tables[kind] = MappingProxyType(dict(table))
            object.__setattr__(self, kind, tables[kind])
        both = sorted(set(tables["keys"]) & set(tables["passphrases"]))
        if both:
            raise ConfigError(f"{p}.passphrases.{both[0]}", f"{p}.keys.{both[0]} is set too: give one of them")
        for name in (*tables["keys"], *tables["passphrases"]):
            self.key(name)                     # read once now: a bad file is a ConfigError at start
        if mode.startswith("required") and not any(n != "vehicle" for n in (*tables["keys"], *tables["passphrases"])):
            raise ConfigError(f"{p}.gcs", f"{mode} needs a GCS key ({p}.keys.gcs or {p}.passphrases.gcs)")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "SigningSettings":
        """Build from the YAML section; unknown keys and bad values raise ConfigError."""
        return cls(**section_fields(cls, _SECTION, data))

    def key(self, link_name: str) -> bytes | None:
        """The key of a link by its name ("gcsN" falls back to "gcs"), or None. Raises ConfigError."""
        names = [link_name] + (["gcs"] if link_name.startswith("gcs") and link_name != "gcs" else [])
        for name in names:
            for kind, read in (("keys", read_key_file), ("passphrases", read_passphrase_file)):
                path = getattr(self, kind).get(name)
                if path is not None:
                    try:
                        return read(path)
                    except KeyFileError as e:
                        raise ConfigError(f"{_SECTION}.{kind}.{name}", str(e)) from None
        return None


# ----------------------------------------------------------------------------------------------- wiring

@dataclass
class Signing:
    """The gateway's signing: `vehicle` (toward the vehicle) and one `GcsGate` per verified GCS link."""

    vehicle: VehicleSigning
    gates: list[GcsGate]
    other_keys: list[str] = field(default_factory=list)    # GCS links whose key is not the vehicle's

    def start_notices(self) -> list[str]:
        """What to say at start (stderr and STATUSTEXT)."""
        return ([self.vehicle.start_notice()] + [f"{g.name}: signature {g.mode}" for g in self.gates]
                + [f"{name}: key is not the vehicle key: a signing vehicle refuses its frames forwarded unchanged"
                   for name in self.other_keys])

    def status(self) -> str:
        """For the status line: `signing off` while nothing is signed or verified."""
        v = self.vehicle
        if not self.gates and v.signer is None and not v.vehicle_signs:
            return "signing off"
        return " ".join([v.status(), *(g.status() for g in self.gates)])


def setup(settings: SigningSettings, router: "Router", pass_msgids: Iterable[int],
          notify: Callable[[str], None] | None = None, clock: Callable[[], float] = time.monotonic) -> Signing:
    """Make the gateway's signing from the settings, on `router` (before it runs): with a vehicle key, the
    vehicle link's admission (`VehicleSigning.admit`); a gate on every GCS link that has a key (and, under a
    required mode, on every GCS link: one without a key authenticates nothing, so what it must authenticate
    is dropped: fail closed); own-frame signers for the GCS links with a key; an observer of the vehicle's
    HEARTBEATs that
    tells `Signing.vehicle` whether the vehicle signs (`notify` says what changes, and repeats a missing key
    every `VEHICLE_NOTICE_PERIOD_S` of `clock()`)."""
    vkey = settings.key(router.vehicle.name)
    signing = Signing(VehicleSigning(Signer(vkey) if vkey is not None else None, notify, clock), [])
    if vkey is not None:
        router.set_admission(router.vehicle, signing.vehicle.admit)

    said = [-math.inf]

    def on_vehicle_heartbeat(_link: object, _header: object, frame: bytes) -> None:
        text = signing.vehicle.observe(frame)
        now = clock()
        if not text and signing.vehicle.notice() and now - said[0] >= VEHICLE_NOTICE_PERIOD_S:
            text = signing.vehicle.notice()           # repeated, for GCSs that connect later
        if text and notify is not None:
            said[0] = now
            notify(text)

    router.add_observer(messages.HEARTBEAT, on_vehicle_heartbeat, from_vehicle=True)
    if settings.gcs == "off":
        return signing
    passes = frozenset(pass_msgids)
    for link in router.gcs_links:
        key = settings.key(link.name)
        if key is not None and vkey is not None and key != vkey:
            signing.other_keys.append(link.name)
        if key is not None:
            router.set_own_signer(link, Signer(key).sign)   # what the gateway says to that GCS is signed
        if key is None and settings.gcs == "optional":
            continue
        gate = GcsGate(link.name, Verifier(key), settings.gcs, passes, notify, clock)
        gate.install(router, link)
        signing.gates.append(gate)
    return signing
