"""XBee API frames (API mode 2, escaped) and a streaming frame reader.

The frames this system writes (Transmit Request 0x10, Receive Packet 0x90)
are laid out and escaped here directly, byte for byte as digi-xbee's packet
classes (:class:`~digi.xbee.packets.common.TransmitPacket`,
:class:`~digi.xbee.packets.common.ReceivePacket`) output them: building every
frame through digi's objects took a fifth of a simulated run. The digi-built
twins (:func:`digi_transmit_request_frame`, :func:`digi_receive_packet_frame`,
:func:`digi_rf_data`) stay here as the reference, and tests/test_fast_paths.py
checks with hypothesis that both give the same bytes on arbitrary payloads,
frame ids, sources and streams. :func:`parse_frame` (any frame type) is
digi-xbee's :func:`~digi.xbee.packets.factory.build_frame`. The byte-stream
framing is ours: digi-xbee's own (``XBeeSerialPort.wait_for_frame``) needs a
blocking serial port and, trusting the length field, can swallow the frame
after a corrupted one, so :class:`FrameReader` splits the stream itself and
takes the RF data out of each complete unescaped Receive Packet as
digi-xbee's ``ReceivePacket`` parser would.

An API frame on the UART, before escaping::

    0x7E | length (uint16, big-endian) | frame data (length bytes) | checksum

with ``checksum = 0xFF - (sum(frame data) & 0xFF)``. In API mode 2 every
byte after the start delimiter that is one of 0x7E, 0x7D, 0x11, 0x13 is sent
as 0x7D followed by the byte XOR 0x20, so a raw 0x7E always starts a frame.

=====================  ====  ===============================================
frame                  type  frame data after the type byte
=====================  ====  ===============================================
Transmit Request       0x10  frame id, dest 64-bit (8), dest 16-bit (2),
                             broadcast radius, options, RF data
Receive Packet         0x90  source 64-bit (8), source 16-bit (2), options,
                             RF data
=====================  ====  ===============================================

Unescaped, a Transmit Request is ``TX_OVERHEAD`` = 18 bytes plus the RF data
and a Receive Packet ``RX_OVERHEAD`` = 16 bytes plus the RF data; escaping
adds one byte per special byte.
"""

from __future__ import annotations

import zlib
from functools import lru_cache

from digi.xbee.exception import InvalidOperatingModeException, InvalidPacketException
from digi.xbee.models.address import XBee16BitAddress, XBee64BitAddress
from digi.xbee.models.mode import OperatingMode
from digi.xbee.models.options import ReceiveOptions, TransmitOptions
from digi.xbee.packets.base import XBeeAPIPacket
from digi.xbee.packets.common import ReceivePacket, TransmitPacket
from digi.xbee.packets.factory import build_frame
from mypy_extensions import mypyc_attr

__all__ = [
    "FrameError",
    "FrameReader",
    "LEADER_ADDR64",
    "BROADCAST_ADDR64",
    "node_address",
    "TX_OVERHEAD",
    "RX_OVERHEAD",
    "frame_id_for",
    "transmit_request_frame",
    "receive_packet_frame",
    "digi_transmit_request_frame",
    "digi_receive_packet_frame",
    "digi_rf_data",
    "parse_frame",
    "unescape",
]

START = 0x7E  # start delimiter
ESCAPE = 0x7D  # API mode 2 escape byte
TRANSMIT_REQUEST = 0x10  # frame type
RECEIVE_PACKET = 0x90  # frame type
LEADER_ADDR64 = 0x0013A20040A1B2C3  # leader XBee serial number (Digi OUI 0013A2)
BROADCAST_ADDR64 = 0x000000000000FFFF


def node_address(i: int) -> int:
    """64-bit address of agent i's XBee in a formation (0 = the leader, i = wingman i)."""
    return LEADER_ADDR64 + i
UNKNOWN_ADDR16 = 0xFFFE
TX_OVERHEAD = 18  # bytes: delimiter, length 2, type, id, dest64 8, dest16 2, radius, options, checksum
RX_OVERHEAD = 16  # bytes: delimiter, length 2, type, source64 8, source16 2, options, checksum
MODE = OperatingMode.ESCAPED_API_MODE


class FrameError(ValueError):
    """A byte string is not one valid XBee API frame."""


@lru_cache(maxsize=16)
def _addr64(value: int) -> XBee64BitAddress:
    return XBee64BitAddress(bytearray(value.to_bytes(8, "big")))


_BROADCAST64 = _addr64(BROADCAST_ADDR64)
_UNKNOWN16 = XBee16BitAddress(bytearray(UNKNOWN_ADDR16.to_bytes(2, "big")))
_TX_OPTIONS = TransmitOptions.NONE.value
_RX_OPTIONS = ReceiveOptions.BROADCAST_PACKET.value


def frame_id_for(seq: int) -> int:
    """Frame id of the Transmit Request carrying frame number ``seq``.

    Cycles through 1..255; 0 is skipped because it would suppress the
    Transmit Status frame the leader's XBee returns.
    """
    return 1 + seq % 255


# the fixed head of every frame this system writes (frame data after the type byte, up to the RF data)
_TX_HEAD = BROADCAST_ADDR64.to_bytes(8, "big") + UNKNOWN_ADDR16.to_bytes(2, "big") + bytes((0, _TX_OPTIONS))
_TX_HEAD_SUM = TRANSMIT_REQUEST + sum(_TX_HEAD)


@lru_cache(maxsize=64)
def _rx_head(source64: int) -> tuple[bytes, int]:
    head = bytes((RECEIVE_PACKET,)) + source64.to_bytes(8, "big") + UNKNOWN_ADDR16.to_bytes(2, "big") + \
        bytes((_RX_OPTIONS,))
    return head, sum(head)


def _escape(body: bytes) -> bytes:
    """API mode 2 escaping of everything after the start delimiter: 0x7D first, its output is not re-read."""
    return body.replace(b"\x7d", b"\x7d\x5d").replace(b"\x7e", b"\x7d\x5e").replace(
        b"\x11", b"\x7d\x31").replace(b"\x13", b"\x7d\x33")


def _frame(data: bytes, data_sum: int, escaped: bool) -> bytes:
    """0x7E, length, frame data, checksum; escaped (API 2) or not (API 1)."""
    n = len(data)
    body = bytes((n >> 8, n & 0xFF)) + data + bytes((0xFF - (data_sum & 0xFF),))
    return b"\x7e" + (_escape(body) if escaped else body)


def transmit_request_frame(payload: bytes, seq: int, escaped: bool = True) -> bytes:
    """Escaped Transmit Request (0x10) broadcasting ``payload``.

    The bytes are those of digi-xbee's ``TransmitPacket(...).output(escaped=True)``
    for this frame (built here directly, ten times faster;
    tests/test_fast_paths.py checks byte equality with digi-xbee on arbitrary
    payloads and frame ids, API 1 and API 2).

    Parameters
    ----------
    payload : bytes
        RF data, at most the module's maximum payload (NP).
    seq : int
        Frame counter of the sender; sets the frame id (:func:`frame_id_for`).
    escaped : bool
        API mode 2 (escaped, the default) or API mode 1.

    Returns
    -------
    bytes
        The frame as the leader's host writes it on its UART (API mode 2).
    """
    fid = frame_id_for(seq)
    payload = bytes(payload)
    data = bytes((TRANSMIT_REQUEST, fid)) + _TX_HEAD + payload
    return _frame(data, _TX_HEAD_SUM + fid + sum(payload), escaped)


def receive_packet_frame(payload: bytes, source64: int = LEADER_ADDR64, escaped: bool = True) -> bytes:
    """Escaped Receive Packet (0x90) delivering a broadcast ``payload``.

    The bytes are those of digi-xbee's ``ReceivePacket(...).output(escaped=True)``
    (built directly; tests/test_fast_paths.py checks byte equality with digi-xbee).

    Parameters
    ----------
    payload : bytes
        RF data as received over the air.
    source64 : int
        64-bit address of the sending XBee.
    escaped : bool
        API mode 2 (escaped, the default) or API mode 1.

    Returns
    -------
    bytes
        The frame the wingman's XBee writes on its UART (API mode 2).
    """
    head, head_sum = _rx_head(source64)
    payload = bytes(payload)
    return _frame(head + payload, head_sum + sum(payload), escaped)


# API 2 escaping maps each byte on its own (0x7D first, and what it inserts is never special), so a frame's
# escaped bytes are its pieces' escaped bytes one after the other: the fixed heads are escaped once
_SPECIAL = b"\x7d\x7e\x11\x13"
_BYTE = tuple(bytes((b,)) for b in range(256))
_ESC_BYTE = tuple(_escape(bytes((b,))) for b in range(256))


@lru_cache(maxsize=256)
def _rx_prefix(source64: int, n_payload: int) -> tuple[bytes, int]:
    """0x7E and the escaped length, type, source 64/16 and options of a Receive Packet; the frame data's sum so far."""
    head, head_sum = _rx_head(source64)
    n = n_payload + 12  # frame data: type, source64, source16, options, RF data
    return b"\x7e" + _escape(bytes((n >> 8, n & 0xFF)) + head), head_sum


@lru_cache(maxsize=256)
def _tx_fixed_len(n_payload: int) -> int:
    """Escaped bytes of a Transmit Request of ``n_payload`` bytes of RF data, but for its id, RF data and checksum."""
    n = n_payload + 14
    return 1 + len(_escape(bytes((n >> 8, n & 0xFF, TRANSMIT_REQUEST)) + _TX_HEAD))


def tx_frame_len(payload: bytes, payload_sum: int, seq: int) -> int:
    """``len(transmit_request_frame(payload, seq))`` (escaped), without building it; ``payload_sum`` = sum(payload).

    Every special byte of the frame (in its length, id, RF data and
    checksum, and in the fixed head) takes two bytes (tests/test_fast_paths.py).
    """
    fid = 1 + seq % 255  # frame_id_for(seq)
    cks = 0xFF - ((_TX_HEAD_SUM + fid + payload_sum) & 0xFF)
    return (_tx_fixed_len(len(payload)) + len(_ESC_BYTE[fid]) + 2 * len(payload)
            - len(payload.translate(None, _SPECIAL)) + len(_ESC_BYTE[cks]))


def rx_frame_of_sum(payload: bytes, payload_sum: int, source64: int) -> bytes:
    """:func:`receive_packet_frame` (escaped) of ``payload`` (bytes) whose byte sum the caller has taken.

    The simulated channel writes a Transmit Request and, for each delivery, a
    Receive Packet of the same payload: its sum is taken once for both. The
    same bytes as :func:`receive_packet_frame` (tests/test_fast_paths.py).
    """
    prefix, head_sum = _rx_prefix(source64, len(payload))
    return prefix + _escape(payload) + _ESC_BYTE[0xFF - ((head_sum + payload_sum) & 0xFF)]


def digi_transmit_request_frame(payload: bytes, seq: int, escaped: bool = True) -> bytes:
    """:func:`transmit_request_frame` through digi-xbee's ``TransmitPacket`` (the reference of the fast path)."""
    packet = TransmitPacket(
        frame_id_for(seq), _BROADCAST64, _UNKNOWN16, 0, _TX_OPTIONS, rf_data=bytearray(payload), op_mode=MODE
    )
    return bytes(packet.output(escaped=escaped))


def digi_receive_packet_frame(payload: bytes, source64: int = LEADER_ADDR64, escaped: bool = True) -> bytes:
    """:func:`receive_packet_frame` through digi-xbee's ``ReceivePacket`` (the reference of the fast path)."""
    packet = ReceivePacket(
        _addr64(source64), _UNKNOWN16, _RX_OPTIONS, rf_data=bytearray(payload), op_mode=MODE
    )
    return bytes(packet.output(escaped=escaped))


def unescape(data: bytes) -> bytes:
    """Undo API mode 2 escaping with digi-xbee's rule: 0x7D, b -> b ^ 0x20.

    Exactly digi-xbee's ``XBeeAPIPacket.unescape_data`` on any input (an
    0x7D is dropped and the byte after it XOR-ed, a run of 0x7D counts as
    one, a trailing one vanishes), computed on the pieces between the 0x7D
    bytes instead of byte by byte (tests/test_fast_paths.py compares the two
    on arbitrary bytes).
    """
    parts = bytes(data).split(b"\x7d")
    if len(parts) == 1:
        return parts[0]
    out = [parts[0]]
    byte = _BYTE
    for part in parts[1:]:
        if part:
            out.append(byte[part[0] ^ 0x20])
            out.append(part[1:])
    return b"".join(out)


def parse_frame(frame: bytes) -> XBeeAPIPacket:
    """Parse one complete escaped API frame with digi-xbee's factory.

    Raises
    ------
    FrameError
        If the frame is truncated, its length field is wrong, its checksum
        fails, its frame type is unknown or digi-xbee cannot parse its
        fields. This is the only exception it raises (for ``bytes`` input):
        digi-xbee's own (InvalidPacketException, and the IndexError,
        ValueError, TypeError, UnicodeDecodeError, struct.error that some
        frame types raise on odd contents) are wrapped.
    """
    try:
        data = bytearray(unescape(bytes(frame)))
    except (TypeError, ValueError, IndexError) as exc:
        raise FrameError(f"not an API frame ({type(exc).__name__}: {exc})") from None
    try:
        return build_frame(data, MODE)
    except Exception as exc:  # digi-xbee's parsers raise many types on malformed input; the contract is one
        shown = bytes(frame)[:64].hex() + ("..." if len(frame) > 64 else "")
        raise FrameError(f"invalid XBee API frame {shown}: {type(exc).__name__}: {exc}") from None


def _byte_sum(data: bytes) -> int:
    """``sum(data)``; up to 256 bytes from zlib's Adler-32 (C speed, exact).

    Adler-32's low 16 bits are 1 + the byte sum modulo 65521, and 256 bytes
    sum to at most 256 * 255 = 65280, so below the modulus nothing wraps.
    """
    if len(data) <= 256:
        return (zlib.adler32(data) & 0xFFFF) - 1
    return sum(data)


# the pieces between start delimiters already taken apart, by their escaped bytes: every receiver of one broadcast
# reads the same bytes (a chain's N agents hear each frame), and _take_apart is a function of the bytes alone (each
# reader's own state, source filter and counts are applied after it); shared by every reader, bounded
_PIECES: dict[bytes, tuple[bytes, int, bool, bytes | None, bytes | None]] = {}
_PIECES_MAX = 512


def _take_apart(piece: bytes) -> tuple[bytes, int, bool, bytes | None, bytes | None]:
    """The bytes after one start delimiter up to the next: (unescaped, length field or -1, checksum passed, source,
    source if alone).

    The checksum (the frame data and the checksum byte sum to 0xFF mod 256)
    is taken only for a piece that holds its whole frame (length + 3 bytes
    unescaped); otherwise False. The source is the 64-bit source address of a
    Receive Packet whose checksum passed and which is long enough to hold one
    (None otherwise); the last item is that source again if the piece is
    exactly that frame, nothing after it (None otherwise). Kept in
    ``_PIECES`` for the other readers of the same bytes
    (:meth:`FrameReader.feed` looks there first).
    """
    raw = unescape(piece)  # length, frame data, checksum (and whatever follows until the next delimiter)
    n = len(raw)
    length = (raw[0] << 8) | raw[1] if n >= 2 else -1
    ok = 0 < length and n >= length + 3 and _byte_sum(raw[2:length + 3]) & 0xFF == 0xFF
    source = raw[3:11] if ok and raw[2] == RECEIVE_PACKET and length + 3 >= 14 else None
    if len(_PIECES) >= _PIECES_MAX:
        _PIECES.clear()
    hit = _PIECES[piece] = (raw, length, ok, source, source if n == length + 3 else None)
    return hit


@mypyc_attr(allow_interpreted_subclasses=True)  # subclassed by interpreted code (see wingguard/_compiled.py)
class FrameReader:
    """Streaming API mode 2 reader: bytes in, Receive Packet payloads out.

    Bytes may arrive in any chunking. A raw 0x7E always starts a new frame
    (API mode 2 escapes it elsewhere), so a frame cut short by the next
    delimiter is dropped and the reader resynchronizes on that delimiter.
    A complete frame is handed out as soon as its checksum byte arrives.
    Nothing raises: every problem is counted.

    Parameters
    ----------
    source64 : int or None
        Accept only Receive Packets from this 64-bit address (None: any).
        Besides ignoring other nodes, this rejects most of the corrupted
        frames that pass the 8-bit checksum: the escape of the 0x13 in
        Digi's address prefix 0013A2 is in every frame, and a hit on it
        shifts the frame by one byte.
    max_length : int
        Largest accepted length field, bytes; larger ones are taken as a
        false start (garbage that happens to contain 0x7E).
    rf_check : callable, optional
        End-to-end integrity check of a Receive Packet's RF data (the
        leader payload's CRC-16, :func:`wingguard.radio.payload.payload_ok`):
        a frame whose RF data fails it is dropped and counted in
        ``checksum_errors`` (and ``rf_check_errors``), exactly as a frame
        whose 8-bit checksum fails: both are frames corrupted on the way.

    Attributes
    ----------
    frames_ok : int
        Valid Receive Packets whose RF data was returned.
    other_frames : int
        Valid frames of other types (Transmit Status, Modem Status...), ignored.
    foreign_frames : int
        Valid Receive Packets from a source other than ``source64``, ignored.
    checksum_errors : int
        Complete frames whose checksum failed, or whose RF data failed ``rf_check``.
    rf_check_errors : int
        Of those, the frames whose 8-bit checksum passed but ``rf_check`` failed.
    malformed : int
        Truncated frames, bad length fields, invalid Receive Packets and runs
        of garbage between frames (one count per run).
    bytes_in : int
        Bytes fed.
    bytes_discarded : int
        Garbage bytes skipped outside any frame.
    """

    def __init__(self, source64: int | None = None, max_length: int = 1024, rf_check=None) -> None:
        self.source64 = source64
        self.rf_check = rf_check
        self.rf_check_errors = 0
        self._source = None if source64 is None else source64.to_bytes(8, "big")
        self.max_length = max_length
        self._buf = b""  # empty, or starts with a start delimiter (a frame not complete yet)
        self._in_garbage = False  # inside a run of garbage already counted
        self.frames_ok = 0
        self.other_frames = 0
        self.foreign_frames = 0
        self.checksum_errors = 0
        self.malformed = 0
        self.bytes_in = 0
        self.bytes_discarded = 0

    def _garbage(self, n: int) -> None:
        self.bytes_discarded += n
        if not self._in_garbage:
            self.malformed += 1
            self._in_garbage = True

    def feed(self, data: bytes) -> list[bytes]:
        """Consume UART bytes; return the RF data of each valid Receive Packet.

        The stream (what an earlier read left incomplete, then ``data``) is
        cut at every start delimiter: each piece but the last is a frame
        whose end the next delimiter marks; the last one waits for more bytes
        while it may still grow into its frame.

        Parameters
        ----------
        data : bytes
            The next bytes of the stream, any length (may be empty).

        Returns
        -------
        list of bytes
            Payloads of the Receive Packets completed by ``data``, in order.
        """
        if not self._buf and data and data[0] == START and data.find(b"\x7e", 1) < 0:
            # the pair's common read: one whole frame, nothing before or after it. What the loop below does then,
            # without cutting the stream or keeping the piece for other readers (a pair has none)
            raw = unescape(data[1:])
            if len(raw) >= 2:
                length = (raw[0] << 8) | raw[1]
                end = length + 3
                if 0 < length <= self.max_length and len(raw) == end:
                    self.bytes_in += len(data)
                    self._in_garbage = False
                    payload = self._check(raw, end, _byte_sum(raw[2:end]) & 0xFF == 0xFF)
                    return [] if payload is None else [payload]
        self.bytes_in += len(data)
        stream = self._buf + bytes(data) if self._buf else bytes(data)
        self._buf = b""
        out: list[bytes] = []
        if not stream:
            return out
        if stream[0] != START:
            i = stream.find(b"\x7e")
            self._garbage(len(stream) if i < 0 else i)
            if i < 0:
                return out
            stream = stream[i:]
        pieces = stream.split(b"\x7e")  # pieces[0] is the empty bytes before the first delimiter
        last = len(pieces) - 1
        max_length, taken, own = self.max_length, _PIECES, self._source
        foreign, fast_j = 0, 0
        for j in range(1, last + 1):
            piece = pieces[j]
            hit = taken.get(piece)  # _take_apart(piece), looked up here first (in a chain most pieces were)
            raw, length, ok, source, alone = hit if hit is not None else _take_apart(piece)
            if alone is not None and alone != own and own is not None and length <= max_length:
                # another agent's valid Receive Packet, whole and alone between its delimiters (a chain's reader
                # gets N-1 of them for each of its own): what the checks below conclude, counted at once; the
                # garbage flag each piece clears is read only inside a later piece after it clears it again, so
                # only the last piece's clearing is kept (below)
                foreign += 1
                fast_j = j
                continue
            self._in_garbage = False
            if length < 0:  # not even the length field
                if j == last:
                    self._buf = b"\x7e" + piece  # wait for the length field
                else:
                    self.malformed += 1
                continue
            if length == 0 or length > max_length:
                self.malformed += 1
                if j == last:
                    self._in_garbage = True  # the rest of this run is garbage
                continue
            end = length + 3
            if len(raw) < end:
                if j == last:
                    self._buf = b"\x7e" + piece  # wait for the rest of the frame
                else:
                    self.malformed += 1  # truncated by the next start delimiter
                continue
            if source is not None and own is not None and source != own:
                self.foreign_frames += 1  # _check's verdict on another agent's valid Receive Packet, without the call
            else:
                payload = self._check(raw, end, ok)
                if payload is not None:
                    out.append(payload)
            extra = len(raw) - end
            if extra:
                self._garbage(extra)
        if foreign:
            self.foreign_frames += foreign
            if fast_j == last:
                self._in_garbage = False
        return out

    def _check(self, raw: bytes, end: int, ok: bool) -> bytes | None:
        # ok: the checksum passed, sum(frame data) + checksum == 0xFF (mod 256)
        if not ok:
            self.checksum_errors += 1
            return None
        if raw[2] != RECEIVE_PACKET:
            self.other_frames += 1
            return None
        if self._source is not None and end >= 14 and raw[3:11] != self._source:
            self.foreign_frames += 1  # another agent's broadcast: not parsed at all (cheap in a convoy)
            return None
        data = self._rf_data(raw, end)
        if data is None:
            self.malformed += 1  # e.g. a Receive Packet shorter than its header
            return None
        if self._source is not None and raw[3:11] != self._source:
            self.foreign_frames += 1
            return None
        if self.rf_check is not None and not self.rf_check(data):
            self.checksum_errors += 1
            self.rf_check_errors += 1
            return None
        self.frames_ok += 1
        return data

    @staticmethod
    def _rf_data(raw: bytes, end: int) -> bytes | None:
        """RF data of a Receive Packet whose checksum and type byte passed; None if it is malformed.

        ``raw`` is the unescaped frame after the start delimiter (length, frame
        data, checksum, maybe more), ``end`` = length + 3. What digi-xbee's
        ``ReceivePacket.create_packet`` returns for such a frame, without
        building its objects: it refuses a frame shorter than its 16-byte
        header and gives the bytes between the 16-bit address + options and
        the checksum (tests/test_fast_paths.py compares the two readers on
        arbitrary streams).
        """
        if end < RX_OVERHEAD - 1:
            return None
        return bytes(raw[RX_OVERHEAD - 2:end - 1])


def digi_rf_data(raw: bytes, end: int) -> bytes | None:
    """:meth:`FrameReader._rf_data` through digi-xbee's ``ReceivePacket`` parser (the reference of the fast path)."""
    try:
        packet = ReceivePacket.create_packet(bytearray(b"\x7e" + raw[:end]), MODE)
    except (InvalidPacketException, InvalidOperatingModeException, IndexError):
        return None
    data = packet.rf_data
    return b"" if data is None else bytes(data)
