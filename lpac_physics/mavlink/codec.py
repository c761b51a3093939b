"""MAVLink 2 framing over UDP datagrams with pymavlink: decode with error accounting, encode
from one system/component, optional signing (a 32-byte key shared with the peers)."""

from __future__ import annotations

import functools
import hashlib
import re
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from fastcrc.crc16 import mcrf4xx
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


# --- many messages of one type at once ------------------------------------------------------------
_NUMPY_OF_STRUCT = {"Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2",
                    "B": "u1", "b": "i1", "f": "<f4", "d": "<f8", "c": "S1"}  # fmt: skip
Columns = Sequence  # per constructor field: one value for every message, or one per message


@dataclass(frozen=True)
class WireLayout:
    """A MAVLink message type's payload as a NumPy structured dtype in wire order (the order
    and types of pymavlink's own packer), with what its frames need besides."""

    message_class: type
    dtype: np.dtype
    crc_extra: bytes  # the one byte the CRC accumulates after the frame

    @staticmethod
    @functools.cache
    def of(message_class: type) -> WireLayout:
        fmt = message_class.unpacker.format
        fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
        tokens = re.findall(r"(\d*)([A-Za-z])", fmt.lstrip("<"))
        names = message_class.ordered_fieldnames
        if len(tokens) != len(names):
            raise ValueError(f"{message_class.__name__}: cannot map {fmt!r} onto {names}")
        fields = []
        for name, (count, code) in zip(names, tokens, strict=True):
            if code == "s":
                fields.append((name, f"S{count}"))
            elif count and int(count) > 1:
                fields.append((name, _NUMPY_OF_STRUCT[code], (int(count),)))
            else:
                fields.append((name, _NUMPY_OF_STRUCT[code]))
        return WireLayout(message_class, np.dtype(fields), bytes([message_class.crc_extra]))

    def payloads(self, columns: Columns, count: int) -> np.ndarray:
        """(count, payload size) bytes: the constructor's fields in ``columns`` (in the order
        of ``message_class.fieldnames``; fields left out are 0, as pymavlink's defaults)."""
        names = self.message_class.fieldnames
        if len(columns) > len(names):
            raise ValueError(f"{self.message_class.__name__}: {len(columns)} columns for "
                             f"{len(names)} fields")  # fmt: skip
        table = np.zeros(count, dtype=self.dtype)
        for name, column in zip(names, columns, strict=False):
            table[name] = _checked(column, self.dtype[name].base, self.message_class, name)
        return table.view(np.uint8).reshape(count, self.dtype.itemsize)


def _checked(column: Any, kind: np.dtype, message_class: type, name: str) -> Any:
    """``column`` if every value fits the field as struct.pack would take it; else the error
    pymavlink's packer raises (NumPy would wrap integers and overflow floats silently)."""
    values = np.asarray(column)
    if kind.kind in "iu":
        if values.dtype.kind not in "iub":
            raise struct.error(f"{message_class.msgname}.{name}: required argument is not an "
                               f"integer ({values.dtype})")  # fmt: skip
        info = np.iinfo(kind)
        if values.size and (values.min() < info.min or values.max() > info.max):
            raise struct.error(f"{message_class.msgname}.{name}: format requires {info.min} <= "
                               f"number <= {info.max}")  # fmt: skip
    elif kind.kind == "f" and kind.itemsize == 4:
        finite = values[np.isfinite(values)] if values.dtype.kind == "f" else values
        if finite.size and np.abs(finite).max() > np.finfo(np.float32).max:
            raise OverflowError(f"{message_class.msgname}.{name}: float too large to pack "
                                "with f format")  # fmt: skip
    return column


def encode_batch(codecs: Sequence[Codec], message_class: type, columns: Columns) -> list[bytes]:
    """One message of ``message_class`` through each of ``codecs`` (unsigned), the i-th made of
    row i of ``columns``: the frames ``codec.encode(message_class(*row))`` gives, byte for byte,
    each codec's sequence number moved on by one, at a fraction of the cost."""
    if any(c.signed for c in codecs):
        raise ValueError("encode_batch: signed links sign each frame; use Codec.encode")
    n = len(codecs)
    if n == 0:
        return []
    layout = WireLayout.of(message_class)
    body = layout.payloads(columns, n)
    size = body.shape[1]
    nonzero = body[:, ::-1] != 0  # MAVLink 2 drops the payload's trailing zeros (keeps one byte)
    lengths = np.where(nonzero.any(axis=1), size - nonzero.argmax(axis=1), 1)
    msg_id = message_class.id
    frames = np.zeros((n, 10 + size), dtype=np.uint8)
    frames[:, 0] = mavlink.PROTOCOL_MARKER_V2
    frames[:, 1] = lengths
    frames[:, 4] = [c.mav.seq for c in codecs]
    frames[:, 5] = [c.mav.srcSystem for c in codecs]
    frames[:, 6] = [c.mav.srcComponent for c in codecs]
    frames[:, 7:10] = (msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16)
    frames[:, 10:] = body
    extra = layout.crc_extra
    out = []
    for codec, row, length in zip(codecs, frames, lengths.tolist(), strict=True):
        data = row[: 10 + length].tobytes()
        out.append(data + struct.pack("<H", mcrf4xx(data[1:] + extra, 0xFFFF)))
        codec.mav.seq = (codec.mav.seq + 1) % 256
    return out

