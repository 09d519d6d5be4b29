r"""The XBee radio channel: latency, bursty loss, corruption and, with several nodes, collisions.

:class:`SharedChannel` is the one channel of a formation (every agent's
XBee on it, each broadcast reaching every other node, carrier sense and
collisions on the shared air); :class:`RadioChannel` is its one-link view,
the leader-to-wingman pair. Per directed link:

A frame sent at time :math:`t` goes through three serial resources, each
busy with one frame at a time (a frame that finds one busy waits for it):

1. the leader's UART: the escaped Transmit Request, :math:`10 n_{tx} / B`
   (8N1: 10 bit per byte at ``baud`` :math:`B`);
2. the air: random access delay :math:`d \sim U[0, d_{max}]` (CSMA-CA
   backoff), then the 802.15.4 frame, :math:`8 (n_p + 23) / R_{air}`;
3. the wingman's UART: the escaped Receive Packet, :math:`10 n_{rx} / B`,
   byte by byte, so a frame may straddle two reads.

.. math::

    \text{latency} = \frac{10 (n_{tx} + n_{rx})}{B}
                   + \frac{8 (n_p + 23)}{R_{air}} + d + \text{queueing}

The air overhead of 23 bytes is the 802.15.4 PHY (preamble 4, SFD 1,
PHR 1 = 6 bytes) and MAC (frame control 2, sequence 1, destination PAN 2,
destination short address 2, source 64-bit address 8, FCS 2 = 17 bytes).

Loss follows a Gilbert-Elliott chain advanced once per frame (transition
first, then a loss draw with the new state's loss probability); during a
scheduled outage every frame is lost. A delivered frame is corrupted with
probability ``corrupt_prob`` by XOR-ing one uniformly chosen byte of the
Receive Packet with a random non-zero mask, which the wingman's checksum
(or its framing) rejects.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from wingguard.config import RadioConfig
from wingguard.radio.xbee import (
    LEADER_ADDR64,
    RX_OVERHEAD,
    TX_OVERHEAD,
    rx_frame_of_sum,
    transmit_request_frame,
    tx_frame_len,
)

__all__ = [
    "PHY_OVERHEAD",
    "MAC_OVERHEAD",
    "UART_BITS_PER_BYTE",
    "air_time",
    "uart_time",
    "frame_latency",
    "RadioChannel",
    "SharedChannel",
]

PHY_OVERHEAD = 6  # bytes: preamble 4, SFD 1, PHR 1
MAC_OVERHEAD = 17  # bytes: frame control 2, seq 1, dest PAN 2, dest short 2, source 64-bit 8, FCS 2
UART_BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit
CCA_TIME = 320e-6  # s: a frame is heard by carrier sense only this long after it started (8-symbol CCA + 12-symbol turnaround at 16 us)
# frames of random draws fetched at once, over all links together: each link fetches its share (at least 16). A pair's
# one link fetches 256 frames a call; a chain of 8 (72 links) 16 each, where 64 each cost more in cache misses on
# the rows held than they saved in calls (benchmarks/convoy_speed.py). Any block size gives the same stream.
_DRAWS_HELD = 1024
_EPS = 1e-6  # byte periods of slack when counting the bytes delivered by t


def uart_time(n_bytes: int, baud: float) -> float:
    """Serialization time of ``n_bytes`` on an 8N1 UART at ``baud`` bit/s, in s."""
    return n_bytes * UART_BITS_PER_BYTE / baud


def air_time(payload_len: int, air_bitrate: float) -> float:
    """On-air time of an 802.15.4 frame carrying ``payload_len`` bytes, in s."""
    return (payload_len + PHY_OVERHEAD + MAC_OVERHEAD) * 8 / air_bitrate


def frame_latency(payload_len: int, baud: float, air_bitrate: float) -> float:
    """Deterministic latency of one frame on an idle link, in s.

    Both UART transfers plus the air time, for frames without escaped
    bytes (each escaped byte adds ``uart_time(1, baud)``) and without the
    random access delay.

    Parameters
    ----------
    payload_len : int
        RF data length, bytes.
    baud : float
        UART rate at both ends, bit/s.
    air_bitrate : float
        Radio bit rate, bit/s (250 kbit/s for 802.15.4 at 2.4 GHz).
    """
    n_uart = 2 * payload_len + TX_OVERHEAD + RX_OVERHEAD
    return uart_time(n_uart, baud) + air_time(payload_len, air_bitrate)


class _Link:
    """One directed radio link (transmitter -> receiver): its loss chain and its random draws.

    It keeps no counts of its own: the channel counts frames over all links
    (``sent``, ``lost``, ``delivered``, ...), which is what runs report.
    """

    __slots__ = ("rng", "draws", "bad", "block")

    def __init__(self, rng: np.random.Generator, block: int = 64) -> None:
        self.rng, self.bad, self.block = rng, False, block
        self.draws: list[Any] = []

    def drop_drawn(self) -> None:
        """Forget the rows fetched ahead: the next frame refills from the generator."""
        self.draws = []

    def refill(self) -> list[list[float]]:
        """Fetch the next block of rows (the next frame's row last); returns ``draws``."""
        # one row per frame: GE transition, loss, access delay, corruption, byte position, mask; the stream is
        # the same in any block size: rows are drawn in order
        draws = self.draws = self.rng.random((self.block, 6)).tolist()
        draws.reverse()
        return draws

    def next_draws(self) -> list[float]:
        """The next frame's row of draws."""
        return (self.draws or self.refill()).pop()


class SharedChannel:
    """One 802.15.4 channel shared by every agent's XBee: each broadcast reaches every other node.

    The per-link model is :class:`RadioChannel`'s (a Gilbert-Elliott chain,
    corruption and the receiver's UART, per directed link), and the
    transmitter's UART and air time are as there. What sharing adds:

    * **carrier sense**: a node whose frame is ready (its UART done) waits
      while the air is busy with any frame it can hear (one that started at
      least ``CCA_TIME`` before), and while its own
      previous frame is on the air, then backs off ``U[0, access_delay_max]``
      and transmits (1-persistent CSMA with a random backoff);
    * **collisions**: two frames whose air times overlap (one started during
      the other's backoff) are both lost at every receiver (802.15.4
      broadcasts are not acknowledged or retried);
    * **receive filtering** is the firmware's business: every receiver's UART
      carries every frame it received, from every source.

    Frames are resolved in the order they are sent; a frame that would have
    started on the air before an earlier-sent one (a shorter UART transfer)
    and overlaps it counts as a collision rather than deferring, which
    slightly overstates losses.

    Parameters
    ----------
    cfg : RadioConfig
    rngs : dict
        ``{(tx, rx): Generator}`` for every directed link; the transmitter's
        backoff is drawn from its first link's row (so one link reproduces
        :class:`RadioChannel` draw for draw).
    addresses : list of int
        64-bit address of node i's XBee (written as the source of its frames).
    """

    def __init__(self, cfg: RadioConfig, rngs: dict, addresses: list[int]) -> None:
        self.cfg = cfg
        self.addresses = addresses
        self.links: dict[int, list[tuple[int, _Link]]] = {}
        block = min(256, max(16, _DRAWS_HELD // max(1, len(rngs))))
        for (tx, rx), rng in rngs.items():
            self.links.setdefault(tx, []).append((rx, _Link(rng, block)))
        n = len(addresses)
        self._rx_queue: list[deque] = [deque() for _ in range(n)]  # [start, bytes, read, cancelled, end]
        # the fan-out of each transmitter's frame: (receiver, its link, that receiver's queue's append)
        self._fanout = {tx: [(rx, link, self._rx_queue[rx].append) for rx, link in links]
                        for tx, links in self.links.items()}
        self._byte_time = UART_BITS_PER_BYTE / cfg.baud
        self._bytes_per_s = cfg.baud / UART_BITS_PER_BYTE
        self._air_time: dict[int, float] = {}
        self._outages = sorted((float(s), float(s) + float(d)) for s, d in cfg.outages)
        self._tx_free = [0.0] * n  # s, node's UART idle from
        self._own_air_free = [0.0] * n  # s, node's own last frame off the air
        self._air: deque[list] = deque()  # [start, end, tx, rx items] of recent frames on the air
        self._rx_free = [0.0] * n
        self.sent_by = [0] * n
        self.sent = 0
        self.collisions = 0  # frames lost to an overlap on the air
        self.lost = 0  # (frame, link) losses: collision, outage or fading
        self.lost_outage = 0  # (frame, link) losses in a scheduled outage
        self.corrupted = 0
        self.delivered = 0
        self._last_tx: bytes | tuple = b""  # the last Transmit Request, or (payload, seq) to build it from
        self.last_latency = float("nan")  # s from send to the last byte of the last delivered frame
        self._latency_sum = 0.0

    @property
    def last_tx_frame(self) -> bytes:
        """The last Transmit Request written on a transmitter's UART (b"" before the first)."""
        last = self._last_tx
        if isinstance(last, tuple):
            last = self._last_tx = transmit_request_frame(*last)
        return last

    @property
    def mean_latency(self) -> float:
        """Mean latency of the delivered frames, s (nan before the first)."""
        return self._latency_sum / self.delivered if self.delivered else float("nan")

    def in_outage(self, t: float) -> bool:
        """True if ``t`` (s) lies in a scheduled outage."""
        for start, stop in self._outages:
            if start <= t < stop:
                return True
        return False

    def _busy_until(self, t: float, tx: int) -> float:
        """When the air is free at ``t`` for node ``tx``: after every frame on the air then (chained)."""
        free = max(t, self._own_air_free[tx])
        changed = True
        while changed:
            changed = False
            for start, end, src, _ in self._air:
                if src != tx and start + CCA_TIME <= free < end:
                    free, changed = end, True
        return free

    def send(self, t: float, payload: bytes, tx: int = 0) -> None:
        """Node ``tx`` writes ``payload`` as a Transmit Request on its UART at ``t`` (s, non-decreasing)."""
        cfg = self.cfg
        fanout = self._fanout.get(tx, ())
        payload = bytes(payload)
        psum = sum(payload)  # both frames' checksums take it
        seq = self.sent_by[tx]
        self._last_tx = (payload, seq)  # the Transmit Request is built only if someone looks at it
        self.sent_by[tx] = seq + 1
        self.sent += 1
        free = self._tx_free[tx]
        tx_done = (free if free > t else t) + tx_frame_len(payload, psum, seq) * self._byte_time  # max(t, free)
        self._tx_free[tx] = tx_done
        n = len(payload)
        air = self._air_time.get(n)
        if air is None:
            air = self._air_time[n] = air_time(n, cfg.air_bitrate)
        if fanout:  # the backoff is the first link's draw: its row, looked at here, is popped in the loop below
            first = fanout[0][1]
            u_access = (first.draws or first.refill())[-1][2]
        else:
            u_access = 0.0
        air_q = self._air
        while air_q and air_q[0][1] <= t:
            # off the air before this send: a frame sent now or later starts at t or after (the carrier sense
            # and the overlap test below compare it only with frames that end after that)
            air_q.popleft()
        busy = self._busy_until(tx_done, tx) if air_q else max(tx_done, self._own_air_free[tx])
        start = (busy if busy > tx_done else tx_done) + u_access * cfg.access_delay_max  # max(tx_done, busy)
        end = start + air
        self._own_air_free[tx] = end
        collided = False
        for other in air_q:
            if other[2] != tx and other[0] < end and start < other[1]:
                collided = True
                if other[3] is not None:  # the earlier frame is lost too: nobody has read it yet
                    self.collisions += 1
                    for item in other[3]:
                        item[3] = True
                    other[3] = None
        items: Any = []
        if collided:
            self.collisions += 1
            items = None
        outage = bool(self._outages) and self.in_outage(t)
        dead = collided or outage  # lost at every receiver (after each link's loss chain has moved on)
        p_gb, p_bg, loss_good, loss_bad, corrupt_prob = (cfg.p_good_to_bad, cfg.p_bad_to_good, cfg.loss_good,
                                                         cfg.loss_bad, cfg.corrupt_prob)
        rx_free, byte_time = self._rx_free, self._byte_time
        corrupted = 0
        latency_sum, done = self._latency_sum, None  # latencies summed in delivery order, as one by one
        frame = None  # the Receive Packet, built for the first delivery (a corrupted copy has its length)
        frame_time = 0.0  # s its bytes take on a receiver's UART
        for rx, link, enqueue in fanout:
            # each link's row of draws for this frame (its own generator: the links' order of fetching is free)
            draws = link.draws
            u_ge, u_loss, _, u_corrupt, u_pos, u_mask = draws.pop() if draws else link.next_draws()
            # Gilbert-Elliott transition, then the loss draw with the new state's probability
            bad = link.bad = u_ge >= p_bg if link.bad else u_ge < p_gb
            if dead or u_loss < (loss_bad if bad else loss_good):
                continue
            if frame is None:
                frame = rx_frame_of_sum(payload, psum, self.addresses[tx])
                frame_time = len(frame) * byte_time
            if u_corrupt < corrupt_prob:
                i = int(u_pos * len(frame))
                rx_bytes = frame[:i] + bytes((frame[i] ^ (1 + int(u_mask * 255)),)) + frame[i + 1:]
                corrupted += 1
            else:
                rx_bytes = frame
            free = rx_free[rx]
            begin = free if free > end else end  # max(end, free)
            done = rx_free[rx] = begin + frame_time
            item = [begin, rx_bytes, 0, False, done]
            enqueue(item)
            items.append(item)
            latency_sum += done - t
        delivered = 0 if items is None else len(items)  # every frame delivered is in items (none if it collided)
        lost = len(fanout) - delivered
        self.lost += lost
        self.lost_outage += outage * lost
        self.corrupted += corrupted
        self.delivered += delivered
        if done is not None:  # the last delivery's latency (its sum above took the same difference)
            self.last_latency, self._latency_sum = done - t, latency_sum
        air_q.append([start, end, tx, items])

    def receive(self, t: float, rx: int = 1) -> bytes:
        """Node ``rx``'s UART: every byte received by ``t`` not read yet (frames lost to a later collision skipped)."""
        queue = self._rx_queue[rx]
        if not queue:
            return b""
        chunks: list[bytes] = []
        bps, eps, popleft, take = self._bytes_per_s, _EPS, queue.popleft, chunks.append
        while queue:
            item = queue[0]
            start, data, done, cancelled, stop = item
            if cancelled and not done:
                popleft()
                continue
            if t >= stop and not done:
                # all of it: (t - start) * bps + eps >= len(data) follows from t >= stop = start + len(data) / bps,
                # the floats' rounding (~1e-10 byte periods at t ~ 1e4 s) being far inside the 1e-6 of slack
                take(data)
                popleft()
                continue
            n = int((t - start) * bps + eps)
            if n <= done:
                break
            if n >= len(data):
                take(data[done:] if done else data)
                popleft()
                continue
            take(data[done:n])
            item[2] = n
            break
        return b"".join(chunks)


class RadioChannel(SharedChannel):
    """The leader-to-wingman link alone: a :class:`SharedChannel` with one transmitter and one receiver.

    Parameters
    ----------
    cfg : RadioConfig
        Baud rate, air bit rate, access delay, Gilbert-Elliott parameters,
        corruption probability and outages.
    rng : numpy.random.Generator
        Source of every random draw. The channel fetches uniforms in blocks
        of 512 frames, so give it a generator of its own (e.g. spawned from
        the run's seed) if other blocks must not see their streams shift.
    source64 : int
        64-bit address of the leader's XBee, written into Receive Packets.

    Attributes
    ----------
    sent, lost, lost_outage, corrupted, delivered : int
        Frames handed to :meth:`send`; lost (including those in an outage);
        lost in an outage; corrupted; put on the wingman's UART (corrupted
        ones included, so ``sent == lost + delivered``).
    last_tx_frame : bytes
        The last Transmit Request written by the leader.
    last_latency : float
        s from :meth:`send` to the last byte of the last delivered frame.
    """

    def __init__(self, cfg: RadioConfig, rng: np.random.Generator, source64: int = LEADER_ADDR64) -> None:
        super().__init__(cfg, {(0, 1): rng}, [source64, 0])
        self.source64 = source64
        self._link = self.links[0][0][1]

    @property
    def bad_state(self) -> bool:
        """True while the Gilbert-Elliott chain is in its bad state."""
        return self._link.bad

    def send(self, t: float, payload: bytes, tx: int = 0) -> None:
        """Write ``payload`` as a Transmit Request on the leader's UART.

        Advances the loss chain by one frame and, unless the frame is lost,
        schedules its Receive Packet on the wingman's UART. The leader's
        Transmit Status frames are not modelled.

        Parameters
        ----------
        t : float
            Send time, s; calls must come in non-decreasing ``t``.
        payload : bytes
            RF data (normally :func:`~wingguard.radio.payload.encode_payload`).
        """
        # SharedChannel.send for one transmitter and one link, with what cannot happen there left out: no other
        # node's frame to defer to (the carrier sense wait is the node's own last frame) or to collide with, so
        # no record of the air is kept. The same draws, in the same order, and the same arithmetic (the loss
        # chain, corruption and timing of every frame are those of SharedChannel: tests/test_fast_paths.py).
        cfg, link = self.cfg, self._link
        u_ge, u_loss, u_access, u_corrupt, u_pos, u_mask = link.next_draws()
        payload = bytes(payload)
        psum = sum(payload)  # both frames' checksums take it
        seq = self.sent_by[0]
        self._last_tx = (payload, seq)  # the Transmit Request is built only if someone looks at it
        self.sent_by[0] = seq + 1
        self.sent += 1
        free = self._tx_free[0]
        tx_done = (free if free > t else t) + tx_frame_len(payload, psum, seq) * self._byte_time  # max(t, free)
        self._tx_free[0] = tx_done
        n = len(payload)
        air = self._air_time.get(n)
        if air is None:
            air = self._air_time[n] = air_time(n, cfg.air_bitrate)
        own = self._own_air_free[0]  # max(tx_done, max(tx_done, own)): the node's own last frame off the air
        start = (own if own > tx_done else tx_done) + u_access * cfg.access_delay_max
        end = start + air
        self._own_air_free[0] = end
        outage = bool(self._outages) and self.in_outage(t)
        if link.bad:
            link.bad = u_ge >= cfg.p_bad_to_good
        else:
            link.bad = u_ge < cfg.p_good_to_bad
        if outage or u_loss < (cfg.loss_bad if link.bad else cfg.loss_good):
            self.lost += 1
            self.lost_outage += outage
            return
        rx_bytes = rx_frame_of_sum(payload, psum, self.addresses[0])
        if u_corrupt < cfg.corrupt_prob:
            i = int(u_pos * len(rx_bytes))
            rx_bytes = rx_bytes[:i] + bytes((rx_bytes[i] ^ (1 + int(u_mask * 255)),)) + rx_bytes[i + 1:]
            self.corrupted += 1
        free = self._rx_free[1]
        begin = free if free > end else end  # max(end, free)
        done = self._rx_free[1] = begin + len(rx_bytes) * self._byte_time
        self._rx_queue[1].append([begin, rx_bytes, 0, False, done])
        self.delivered += 1
        latency = self.last_latency = done - t
        self._latency_sum += latency

    def receive(self, t: float, rx: int = 1) -> bytes:
        """Read the wingman's UART: every byte received by time ``t`` not read yet (may end inside a frame)."""
        return super().receive(t, 1)

    @property
    def pending(self) -> int:
        """Frames on (or queued for) the wingman's UART, not fully read."""
        return len(self._rx_queue[1])
