"""MAVLink 2 framing over UDP datagrams with pymavlink: decode with error accounting, encode
from one system/component, optional signing (a 32-byte key shared with the peers)."""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from lpac_physics.interrupts import is_interrupt

# Signing timestamps count 10 us units since 2015-01-01 00:00 UTC (MAVLink's signing spec).
_SIGNING_EPOCH_S = 1420070400.0
KEY_HELP = "make one with: python -c 'import secrets; print(secrets.token_hex(32))' > KEYFILE"


def load_signing_key(path: str | Path) -> bytes:
    """A MAVLink signing key from a file: 64 hexadecimal digits (whitespace ignored) or 32 raw
    bytes; a ValueError saying how to make one otherwise."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ValueError(f"signing key {path}: {err.strerror}; {KEY_HELP}") from None
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == 32:
        return raw
    raise ValueError(f"signing key {path}: need 64 hex digits or 32 raw bytes; {KEY_HELP}")


def signing_timestamp() -> int:
    return int((time.time() - _SIGNING_EPOCH_S) * 1e5)


@dataclass
class RxCounters:
    """What one endpoint received and what it threw away (and why)."""

    datagrams: int = 0
    messages: int = 0
    malformed: int = 0  # bad prefix, length, CRC or payload
    unsigned: int = 0  # signing on, message not signed
    bad_signature: int = 0  # signed with another key, or replayed
    unknown: int = 0  # a message id this dialect does not know


class SeenSignatures:
    """The signed frames accepted by any endpoint of a group that shares one key (a server's
    vehicles): a frame one vehicle accepted is refused by the others, whose own timestamp
    tables have not seen it, so a captured broadcast command cannot be replayed to another
    vehicle. Frames are told apart by their signature block (link id, timestamp, signature).
    Bounded: past ``capacity`` the oldest are forgotten; by then they are minutes old, and
    MAVLink refuses a new stream's frames that are more than a minute old."""

    def __init__(self, capacity: int = 1 << 17) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._seen: dict[bytes, None] = {}

    def first_time(self, block: bytes) -> bool:
        """Whether ``block`` is new; it is remembered either way."""
        if block in self._seen:
            return False
        self._seen[block] = None
        if len(self._seen) > self.capacity:
            del self._seen[next(iter(self._seen))]
        return True


class _MAVLink(mavlink.MAVLink):
    """pymavlink's MAVLink with the signature checked before the replay timestamp is stored:
    pymavlink stores the timestamp of any signed frame first, so one forged frame with a
    timestamp far ahead would make every genuine frame after it look replayed. With ``seen``,
    a frame another endpoint of the group has accepted is refused too."""

    seen: SeenSignatures | None = None

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        assert key is not None
        if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            return False
        if not super().check_signature(msgbuf, srcSystem, srcComponent):
            return False
        return self.seen is None or self.seen.first_time(bytes(msgbuf[-13:]))


class Codec:
    """One MAVLink 2 endpoint: ``decode(datagram)`` -> messages, ``encode(message)`` -> bytes.

    Args:
      system, component: our ids in outgoing messages.
      key: signing key; with it every outgoing message is signed and only correctly signed
        incoming messages are accepted (the rest are counted).
      link_id: the signing link id of our outgoing stream.
      seen: with a key, the group's accepted frames (``SeenSignatures``), shared by endpoints
        that share the key, so a frame is accepted by one of them at most.
    """

    def __init__(self, system: int, component: int, key: bytes | None = None,
                 link_id: int = 0, seen: SeenSignatures | None = None) -> None:  # fmt: skip
        self.mav = _MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.seen = seen
        self.mav.robust_parsing = True
        self.rx = RxCounters()
        self.signed = key is not None
        if key is not None:
            if len(key) != 32:
                raise ValueError(f"signing key must be 32 bytes, got {len(key)}")
            s = self.mav.signing
            s.secret_key = key
            s.link_id = link_id & 0xFF
            s.timestamp = signing_timestamp()
            s.sign_outgoing = True
            s.allow_unsigned_callback = _reject_unsigned

    def encode(self, message: mavlink.MAVLink_message) -> bytes:
        data = message.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256  # pymavlink counts in send(), not in pack()
        return data

    def decode(self, datagram: bytes) -> list[mavlink.MAVLink_message]:
        """Every valid message in one datagram; anything else is counted and dropped."""
        self.rx.datagrams += 1
        out: list[mavlink.MAVLink_message] = []
        try:
            parsed = self.mav.parse_buffer(datagram) or []
        except Exception as err:  # pymavlink raises on some garbage even when robust
            if is_interrupt(err):  # Ctrl-C inside a kernel (``interrupts``) still stops
                raise
            parsed = []
            self.rx.malformed += 1
        for m in parsed:
            if isinstance(m, mavlink.MAVLink_bad_data):
                self._count_bad(m)
            elif isinstance(m, mavlink.MAVLink_unknown):
                self.rx.unknown += 1
            else:
                out.append(m)
        self._reset_parser()  # a datagram is whole: a partial frame left over is garbage
        self.rx.messages += len(out)
        return out

    def _count_bad(self, m: mavlink.MAVLink_bad_data) -> None:
        if "signature" in str(m.reason):
            data = bytes(m.data)
            signed = len(data) > 2 and data[0] == mavlink.PROTOCOL_MARKER_V2 and data[2] & 1
            if signed:
                self.rx.bad_signature += 1
            else:
                self.rx.unsigned += 1
        else:
            self.rx.malformed += 1

    def _reset_parser(self) -> None:
        m = self.mav
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = mavlink.HEADER_LEN_V1 + 2
        m.have_prefix_error = False


_reject_unsigned: Callable[[mavlink.MAVLink, int], bool] = lambda mav, msg_id: False  # noqa: E731
