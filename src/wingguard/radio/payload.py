"""Fixed binary payload of the leader's broadcast: one :class:`LeaderState`.

The payload is the RF data of the XBee frames (see :mod:`wingguard.radio.xbee`).
Payload v2 is 29 bytes: a little-endian C struct without padding, ``struct``
format ``"<IfffffBH"`` (27 bytes), followed by its CRC-16:

======  =====  =========  ==============================================
offset  size   type       field
======  =====  =========  ==============================================
0       4      uint32     ``t`` in milliseconds (1 ms resolution, 49.7 days)
4       4      float32    ``x``, m, world frame
8       4      float32    ``y``, m, world frame
12      4      float32    ``heading``, rad, counter-clockwise from +x
16      4      float32    ``speed``, m/s
20      4      float32    ``accel_cmd``, m/s^2
24      1      uint8      ``maneuver`` flag (0 = cruise)
25      2      uint16     ``seq``, sequence number modulo 2**16
27      2      uint16     ``crc``: CRC-16/CCITT-FALSE of bytes 0..26
======  =====  =========  ==============================================

The CRC is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection,
xorout 0; check value 0x29B1 for ``b"123456789"``), in Python
``binascii.crc_hqx(data[:27], 0xFFFF)``, stored little-endian. The XBee
frame's own 8-bit checksum misses every error that keeps the byte sum (two
flips of the same bit in different bytes, in opposite directions); the
CRC-16 detects every error of up to three bits and every burst of up to 16
bits in the 27 bytes. A payload whose CRC fails raises
:class:`PayloadCRCError` and is counted as a corrupt frame.

Encoding rounds ``t`` to the nearest millisecond and the floats to float32
(relative error below 6e-8, i.e. 0.06 mm at 1 km). Values that do not fit
their field are refused with :class:`PayloadError`, never wrapped or clipped.
"""

from __future__ import annotations

import binascii
import math
import struct

from wingguard.types import LeaderState

__all__ = [
    "PayloadError",
    "PayloadCRCError",
    "PAYLOAD_FORMAT",
    "PAYLOAD_SIZE",
    "STATE_SIZE",
    "PAYLOAD_VERSION",
    "crc16",
    "payload_ok",
    "T_RESOLUTION",
    "T_MAX",
    "encode_payload",
    "encode_fields",
    "decode_payload",
    "decode_checked",
]

PAYLOAD_FORMAT = "<IfffffBH"
_STRUCT = struct.Struct(PAYLOAD_FORMAT)
STATE_SIZE = _STRUCT.size  # bytes, 27: the leader state
_CRC = struct.Struct("<H")
PAYLOAD_SIZE = STATE_SIZE + _CRC.size  # bytes, 29: state + CRC-16
PAYLOAD_VERSION = 2
T_RESOLUTION = 1e-3  # s, one count of the time stamp field
T_MAX = (2**32 - 1) * T_RESOLUTION  # s, largest time stamp that fits
_T_MS_MAX = 2**32 - 1
_pack = _STRUCT.pack
_unpack = _STRUCT.unpack
_unpack_from = _STRUCT.unpack_from


class PayloadError(ValueError):
    """A payload has the wrong length, or a state does not fit the payload."""


class PayloadCRCError(PayloadError):
    """A payload of the right length whose CRC-16 does not match: corrupted on the way."""


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, xorout 0) of ``data``."""
    return binascii.crc_hqx(data, 0xFFFF)


def payload_ok(data: bytes) -> bool:
    """True if ``data`` has the payload's length and its CRC-16 matches (the frame reader's check)."""
    return len(data) == PAYLOAD_SIZE and binascii.crc_hqx(data[:STATE_SIZE], 0xFFFF) == _CRC.unpack_from(
        data, STATE_SIZE)[0]


def encode_payload(state: LeaderState) -> bytes:
    """Pack a leader state into the 29-byte radio payload (27-byte state + CRC-16).

    Parameters
    ----------
    state : LeaderState
        The state to broadcast. ``t`` must lie in [0, ``T_MAX``] s,
        ``maneuver`` in [0, 255], ``seq`` in [0, 65535] and the floats
        within float32 range.

    Returns
    -------
    bytes
        ``PAYLOAD_SIZE`` bytes, laid out as in the module docstring.

    Raises
    ------
    PayloadError
        If a field does not fit its slot.
    """
    t = state.t
    if not math.isfinite(t):
        raise PayloadError(f"payload field t: {t!r} s is not finite")
    t_ms = round(t * 1000.0)
    if not 0 <= t_ms <= _T_MS_MAX:
        raise PayloadError(f"payload field t: {t!r} s is outside [0, {T_MAX}] s")
    if not 0 <= state.maneuver <= 0xFF:
        raise PayloadError(f"payload field maneuver: {state.maneuver!r} is outside [0, 255]")
    if not 0 <= state.seq <= 0xFFFF:
        raise PayloadError(f"payload field seq: {state.seq!r} is outside [0, 65535]")
    try:
        body = _pack(
            t_ms, state.x, state.y, state.heading, state.speed, state.accel_cmd, state.maneuver, state.seq
        )
    except (struct.error, OverflowError) as exc:
        raise PayloadError(f"cannot encode {state!r}: {exc}") from None
    return body + _CRC.pack(binascii.crc_hqx(body, 0xFFFF))


def encode_fields(t: float, x: float, y: float, heading: float, speed: float, accel_cmd: float, maneuver: int,
                  seq: int) -> bytes:
    """:func:`encode_payload` of ``LeaderState(t, x, y, heading, speed, accel_cmd, maneuver, seq)``, without the object.

    The same checks and the same bytes (tests/test_fast_paths.py); a state
    that does not fit goes through :func:`encode_payload`, which raises what
    it always raised.
    """
    try:
        t_ms = round(t * 1000.0)  # a non-finite t raises here: encode_payload below says which
        if 0 <= t_ms <= _T_MS_MAX and 0 <= maneuver <= 0xFF and 0 <= seq <= 0xFFFF:
            body = _pack(t_ms, x, y, heading, speed, accel_cmd, maneuver, seq)
            return body + _CRC.pack(binascii.crc_hqx(body, 0xFFFF))
    except Exception:  # noqa: BLE001 - the reference path raises the error, with its message
        pass
    return encode_payload(LeaderState(t, x, y, heading, speed, accel_cmd, maneuver, seq))


def decode_checked(data: bytes) -> LeaderState:
    """:func:`decode_payload` of a payload that passed :func:`payload_ok` (its length and CRC are not checked again)."""
    t_ms, x, y, heading, speed, accel_cmd, maneuver, seq = _unpack_from(data)
    return LeaderState(t_ms / 1000.0, x, y, heading, speed, accel_cmd, maneuver, seq)


def decode_payload(data: bytes) -> LeaderState:
    """Check and unpack a 29-byte radio payload into a leader state.

    Parameters
    ----------
    data : bytes
        Exactly ``PAYLOAD_SIZE`` bytes (the RF data of a Receive Packet).

    Returns
    -------
    LeaderState
        ``t`` in s (a multiple of 1 ms), floats widened from float32.

    Raises
    ------
    PayloadError
        If ``data`` is not ``PAYLOAD_SIZE`` bytes long.
    PayloadCRCError
        If its CRC-16 does not match its first 27 bytes.
    """
    if len(data) != PAYLOAD_SIZE:
        raise PayloadError(f"payload is {len(data)} bytes, expected {PAYLOAD_SIZE}")
    body = bytes(data[:STATE_SIZE])
    (crc,) = _CRC.unpack_from(data, STATE_SIZE)
    if binascii.crc_hqx(body, 0xFFFF) != crc:
        raise PayloadCRCError(f"payload CRC-16 0x{binascii.crc_hqx(body, 0xFFFF):04x} != 0x{crc:04x}")
    t_ms, x, y, heading, speed, accel_cmd, maneuver, seq = _unpack(body)
    return LeaderState(t_ms / 1000.0, x, y, heading, speed, accel_cmd, maneuver, seq)
