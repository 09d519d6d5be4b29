"""The two ends of the radio link: leader broadcaster and wingman receiver.

:class:`WingmanRadio` is what the wingman firmware holds: UART bytes in,
:class:`~wingguard.types.LeaderState` out. It needs only the frame reader
and the payload codec, not the channel model. :class:`LeaderRadio` is the
leader side of a simulation: it broadcasts the leader's state at the radio
rate into a :class:`~wingguard.radio.channel.RadioChannel`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from wingguard.radio.payload import (PayloadError, decode_checked, decode_payload, encode_fields, encode_payload,
                                    payload_ok)
from wingguard.radio.xbee import LEADER_ADDR64, FrameReader
from wingguard.types import LeaderState

__all__ = ["WingmanRadio", "LeaderRadio", "SEQ_MODULUS"]

SEQ_MODULUS = 2**16
_SEQ_HALF = SEQ_MODULUS // 2
_RATE_EPS = 1e-9  # periods of slack in the send schedule


MAX_SPEED = 30.0  # m/s, beyond any ground robot of ours
MAX_ACCEL = 30.0  # m/s^2
MAX_POSITION = 1e5  # m


def plausible(state: LeaderState, last: LeaderState | None = None) -> bool:
    """Physical sanity of a decoded leader state: finite and in range.

    (Whether its time stamp fits the wingman's clock is the firmware's call.)
    """
    isfinite = math.isfinite  # not NaN, not +-inf
    if not (isfinite(state.t) and isfinite(state.x) and isfinite(state.y) and isfinite(state.heading)
            and isfinite(state.speed) and isfinite(state.accel_cmd)):
        return False
    if abs(state.speed) > MAX_SPEED or abs(state.accel_cmd) > MAX_ACCEL or abs(state.heading) > 1e3:
        return False
    return abs(state.x) <= MAX_POSITION and abs(state.y) <= MAX_POSITION and state.maneuver <= 16


class WingmanRadio:
    """Wingman side: decode leader states from the XBee's UART bytes.

    Parameters
    ----------
    leader64 : int or None
        64-bit address of the leader's XBee; Receive Packets from other
        sources are ignored (None: accept any source).
    reader : FrameReader, optional
        Frame reader to use instead of a fresh one (``leader64`` is then
        ignored: the reader's own ``source64`` applies).

    Attributes
    ----------
    last : LeaderState or None
        Most recent state received.
    received : int
        States decoded and returned.
    payload_errors : int
        Valid Receive Packets whose RF data is not a leader payload (with the
        default reader a payload whose CRC-16 fails is counted by the reader,
        in ``reader.checksum_errors``, and never gets here).
    frames_lost_seq : int
        Frames missing according to the sequence numbers (gaps), mod 2**16.
    duplicates : int
        States with the same seq as the previous one (dropped).
    seq_jumps : int
        Backward or implausibly large seq jumps (over 2**15; the leader
        restarted): accepted, not counted as loss.
    implausible : int
        States refused by :func:`plausible`: a second line of defence
        behind the payload's CRC-16 (payload v2), which already drops
        the corrupted frames whose 8-bit checksum still matched.
    """

    def __init__(self, leader64: int | None = LEADER_ADDR64, reader: FrameReader | None = None) -> None:
        # the payload's CRC-16 is checked by the reader: a frame that fails it counts as corrupt
        self.reader = reader if reader is not None else FrameReader(source64=leader64, rf_check=payload_ok)
        self.last: LeaderState | None = None
        self.received = 0
        self.payload_errors = 0
        self.frames_lost_seq = 0
        self.duplicates = 0
        self.seq_jumps = 0
        self.implausible = 0

    def feed(self, data: bytes) -> list[LeaderState]:
        """Consume UART bytes; return the leader states they complete, in order."""
        states: list[LeaderState] = []
        reader = self.reader
        checked = reader.rf_check is payload_ok  # the reader has checked length and CRC: decode_payload cannot fail
        for payload in reader.feed(data):
            if checked:
                state = decode_checked(payload)
            else:
                try:
                    state = decode_payload(payload)
                except PayloadError:
                    self.payload_errors += 1
                    continue
            if not plausible(state, self.last):
                self.implausible += 1
                continue
            if self.last is not None:
                gap = (state.seq - self.last.seq) % SEQ_MODULUS
                if gap == 0:
                    self.duplicates += 1
                    continue
                if gap < _SEQ_HALF:
                    self.frames_lost_seq += gap - 1
                else:
                    self.seq_jumps += 1
            self.last = state
            self.received += 1
            states.append(state)
        return states


class LeaderRadio:
    """Leader side: broadcast the leader's state at the radio rate.

    The radio owns the sequence number (the caller's ``seq`` is replaced)
    and adds the leader's own measurement noise from the radio config:
    ``position_noise_std`` (m) on x and y, ``speed_noise_std`` (m/s) on
    speed. Heading and commanded acceleration are sent as given.

    Parameters
    ----------
    channel : RadioChannel
        The link to send into; its ``cfg.rate`` (Hz) sets the schedule.
    rng : numpy.random.Generator or None
        Source of the measurement noise; may be None only if both noise
        standard deviations are zero.

    Attributes
    ----------
    seq : int
        Sequence number of the next broadcast, mod 2**16.
    sent : int
        Broadcasts made.
    """

    def __init__(self, channel: Any, rng: np.random.Generator | None = None) -> None:
        cfg = channel.cfg
        self.channel = channel
        self.rate = cfg.rate  # Hz
        self.position_noise_std = cfg.position_noise_std  # m
        self.speed_noise_std = cfg.speed_noise_std  # m/s
        self._noisy = self.position_noise_std > 0.0 or self.speed_noise_std > 0.0
        if self._noisy and rng is None:
            raise ValueError("LeaderRadio: radio.position_noise_std/speed_noise_std > 0 need an rng")
        self._rng: Any = rng
        self._noise: list[list[float]] = []
        self._next_tick = 0  # index k of the next send time k / rate
        self.seq = 0
        self.sent = 0

    def drop_drawn(self) -> None:
        """Forget the broadcast noise fetched ahead: the next noisy broadcast refills from the generator."""
        self._noise = []

    def due(self, t: float) -> bool:
        """True if a broadcast is due at time ``t`` (s)."""
        return t * self.rate + _RATE_EPS >= self._next_tick

    def step(self, t: float, state: LeaderState) -> LeaderState | None:
        """Broadcast ``state`` if one is due at ``t`` (s).

        Broadcasts fall at k / rate; a caller stepping more coarsely than the
        radio period gets one broadcast per call, never a burst.

        Returns
        -------
        LeaderState or None
            The state as broadcast (noise and seq applied), or None if no
            broadcast was due.
        """
        if not self.due(t):
            return None
        return self.broadcast(t, state.t, state.x, state.y, state.heading, state.speed, state.accel_cmd,
                              state.maneuver, state=True)

    def broadcast(self, t: float, ts: float, x: float, y: float, heading: float, speed: float, accel_cmd: float,
                  maneuver: int, state: bool = False) -> LeaderState | None:
        """:meth:`step` once it is due, from the state's fields.

        The world's loop calls it with ``state=False``: the payload is encoded
        from a plain record of the same fields (no frozen dataclass to build),
        and nothing is returned; ``state=True`` returns the sent
        :class:`LeaderState`.
        """
        self._next_tick = math.floor(t * self.rate + _RATE_EPS) + 1
        if self._noisy:
            if not self._noise:
                self._noise = self._rng.standard_normal((256, 3)).tolist()
            nx, ny, nv = self._noise.pop()
            sp, sv = self.position_noise_std, self.speed_noise_std
            x, y, speed = x + sp * nx, y + sp * ny, speed + sv * nv
        if state:
            sent = LeaderState(ts, x, y, heading, speed, accel_cmd, maneuver, self.seq)
            self.channel.send(t, encode_payload(sent))
        else:  # the same bytes from the fields (payload.encode_fields)
            self.channel.send(t, encode_fields(ts, x, y, heading, speed, accel_cmd, maneuver, self.seq))
        self.seq = (self.seq + 1) % SEQ_MODULUS
        self.sent += 1
        return sent if state else None
