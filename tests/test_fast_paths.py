"""The speed paths compute exactly what their references compute: byte for byte, bit for bit.

References: digi-xbee's packet classes for every XBee frame this system writes or parses (API 1 and
API 2), the straightforward per-sub-step robot model, SharedChannel for the one-link RadioChannel, direct
numpy draws for the navigation noise. (The pair and the chain now share one event loop,
``loop._run_agents``; the speed and convoy goldens, tests/test_speed_golden.py, hold it to the records of
the two loops it replaced.)
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from digi.xbee.models.mode import OperatingMode
from digi.xbee.packets.base import XBeeAPIPacket
from digi.xbee.packets.factory import build_frame
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wingguard.config import load_scenario
from wingguard.plant.robot import DiffDriveRobot
from wingguard.radio import xbee
from wingguard.radio.channel import RadioChannel, SharedChannel
from wingguard.radio.payload import payload_ok
from wingguard.sim import loop
from wingguard.sim.runner import run_closed_loop
from wingguard.sim.world import World

payloads = st.binary(min_size=0, max_size=120)
special_heavy = st.lists(st.sampled_from([0x7E, 0x7D, 0x11, 0x13, 0x00, 0xFF, 0x20, 0x5D]), max_size=60).map(bytes)
any_payload = st.one_of(payloads, special_heavy)
addr64 = st.one_of(st.integers(0, 2**64 - 1), st.sampled_from([xbee.LEADER_ADDR64 + i for i in range(17)]))


# -- XBee frames: the bytes digi-xbee outputs ---------------------------------------------------------

@settings(max_examples=400, deadline=None)
@given(payload=any_payload, seq=st.integers(0, 2**20), escaped=st.booleans())
def test_transmit_request_bytes_are_digis(payload, seq, escaped):
    fast = xbee.transmit_request_frame(payload, seq, escaped=escaped)
    assert fast == xbee.digi_transmit_request_frame(payload, seq, escaped=escaped)
    # and digi-xbee parses it back to the same frame
    pkt = build_frame(bytearray(xbee.unescape(fast) if escaped else fast),
                      OperatingMode.ESCAPED_API_MODE if escaped else OperatingMode.API_MODE)
    assert bytes(pkt.rf_data or b"") == payload and pkt.frame_id == xbee.frame_id_for(seq)


@settings(max_examples=400, deadline=None)
@given(payload=any_payload, source=addr64, escaped=st.booleans())
def test_receive_packet_bytes_are_digis(payload, source, escaped):
    fast = xbee.receive_packet_frame(payload, source, escaped=escaped)
    assert fast == xbee.digi_receive_packet_frame(payload, source, escaped=escaped)


@settings(max_examples=400, deadline=None)
@given(payload=any_payload, seq=st.integers(0, 2**20), source=addr64)
def test_the_channels_frame_helpers_are_digis(payload, seq, source):
    """The one-sum helpers of the simulated channel: the Transmit Request's length and the Receive Packet's bytes."""
    assert xbee.tx_frame_len(payload, sum(payload), seq) == len(xbee.digi_transmit_request_frame(payload, seq))
    assert xbee.rx_frame_of_sum(payload, sum(payload), source) == xbee.digi_receive_packet_frame(payload, source)


def test_the_frames_the_project_sends_are_digis():
    """The simulated radio's own frames: leader payloads (v2, 29 bytes) of 300 broadcasts, as sent and received."""
    from wingguard.radio.link import LeaderRadio
    from wingguard.radio.payload import encode_payload
    from wingguard.types import LeaderState

    scn = load_scenario("paper")
    ch = RadioChannel(scn.radio.model_copy(update={"loss_good": 0.0, "p_good_to_bad": 0.0, "corrupt_prob": 0.0}),
                      np.random.default_rng(0))
    radio = LeaderRadio(ch, np.random.default_rng(1))
    for k in range(300):
        sent = radio.step(0.1 * k, LeaderState(0.1 * k, 30.0 + 0.2 * k, -1.0 + 0.01 * k, 0.05 * k, 2.0, -0.5,
                                               k % 7, 0))
        payload = encode_payload(sent)
        assert ch.last_tx_frame == xbee.digi_transmit_request_frame(payload, k)
        assert ch.receive(0.1 * k + 0.09) == xbee.digi_receive_packet_frame(payload)


@settings(max_examples=600, deadline=None)
@given(data=st.one_of(st.binary(max_size=200),
                      st.lists(st.sampled_from([0x7D, 0x7E, 0x5D, 0x5E, 0x31, 0x33, 0x11, 0x13, 0x00]),
                               max_size=40).map(bytes)))
def test_unescape_is_digis_on_any_bytes(data):
    assert xbee.unescape(data) == bytes(XBeeAPIPacket.unescape_data(bytearray(data)))


class _DigiReader(xbee.FrameReader):
    """The frame reader as it was: each Receive Packet's RF data through digi-xbee's parser, every read
    through the byte buffer, one delimiter search, unescape and checksum per frame (no pieces taken apart
    once for all readers)."""

    _rf_data = staticmethod(xbee.digi_rf_data)

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self._ref_buf = bytearray()  # its own name: the compiled FrameReader's _buf holds bytes only

    def feed(self, data: bytes) -> list[bytes]:
        """The buffered loop: find the next start delimiter, unescape up to it, check, drop it."""
        buf = self._ref_buf
        self.bytes_in += len(data)
        buf += data
        out: list[bytes] = []
        while buf:
            if buf[0] != xbee.START:
                i = buf.find(xbee.START)
                n = len(buf) if i < 0 else i
                self._garbage(n)
                del buf[:n]
                if i < 0:
                    break
            self._in_garbage = False
            j = buf.find(xbee.START, 1)
            raw = xbee.unescape(bytes(buf[1:j] if j > 0 else buf[1:]))  # length, frame data, checksum
            if len(raw) < 2:
                if j < 0:
                    break  # wait for the length field
                self.malformed += 1
                del buf[:j]
                continue
            length = (raw[0] << 8) | raw[1]
            if length == 0 or length > self.max_length:
                self.malformed += 1
                if j < 0:
                    buf.clear()
                    self._in_garbage = True  # the rest of this run is garbage
                    break
                del buf[:j]
                continue
            end = length + 3
            if len(raw) < end:
                if j < 0:
                    break  # wait for the rest of the frame
                self.malformed += 1  # truncated by the next start delimiter
                del buf[:j]
                continue
            payload = self._check_ref(raw, end)
            if payload is not None:
                out.append(payload)
            extra = len(raw) - end
            if extra:
                self._garbage(extra)
            if j < 0:
                buf.clear()
                break
            del buf[:j]
        return out

    def _check_ref(self, raw: bytes, end: int) -> bytes | None:
        # the checksum taken here, on the frame as the loop cut it: sum(frame data) + checksum == 0xFF (mod 256);
        # the classification after it (type, source, RF data through digi-xbee, CRC) is the reader's
        return self._check(raw, end, sum(raw[2:end]) & 0xFF == 0xFF)


def _counters(r: xbee.FrameReader) -> tuple:
    return (r.frames_ok, r.other_frames, r.foreign_frames, r.checksum_errors, r.rf_check_errors, r.malformed,
            r.bytes_in, r.bytes_discarded)


@st.composite
def uart_streams(draw):
    """Frames the project's radio puts on a UART (some from other sources, some corrupted), garbage, chunks."""
    pieces = []
    for _ in range(draw(st.integers(1, 8))):
        kind = draw(st.sampled_from(["rx", "rx", "foreign", "tx", "garbage", "short"]))
        payload = draw(any_payload)
        if kind == "rx":
            f = xbee.digi_receive_packet_frame(payload, xbee.LEADER_ADDR64)
        elif kind == "foreign":
            f = xbee.digi_receive_packet_frame(payload, draw(addr64))
        elif kind == "tx":
            f = xbee.digi_transmit_request_frame(payload, draw(st.integers(0, 300)))
        elif kind == "short":  # a Receive Packet whose length field is below its header's
            n = draw(st.integers(1, 11))
            body = bytes([0x90]) + draw(st.binary(min_size=n - 1, max_size=n - 1))
            f = b"\x7e" + xbee._escape(bytes((0, n)) + body + bytes((0xFF - (sum(body) & 0xFF),)))
        else:
            f = draw(st.binary(max_size=30))
        if f and draw(st.booleans()) and kind != "garbage":  # corrupt one byte
            i = draw(st.integers(0, len(f) - 1))
            f = f[:i] + bytes((f[i] ^ draw(st.integers(1, 255)),)) + f[i + 1:]
        pieces.append(f)
    if draw(st.booleans()):  # one read per frame, as the simulated UART mostly delivers them
        return pieces
    stream = b"".join(pieces)
    cuts = sorted(draw(st.lists(st.integers(0, len(stream)), max_size=6)))
    return [stream[a:b] for a, b in zip([0] + cuts, cuts + [len(stream)])]


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chunks=uart_streams(), check=st.booleans(), source=st.booleans())
def test_frame_reader_takes_what_digi_parses(chunks, check, source):
    kw = {"source64": xbee.LEADER_ADDR64 if source else None, "rf_check": payload_ok if check else None}
    fast, ref = xbee.FrameReader(**kw), _DigiReader(**kw)
    for c in chunks:
        assert fast.feed(c) == ref.feed(c)
        assert _counters(fast) == _counters(ref)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chunks=uart_streams(), cuts=st.lists(st.integers(0, 400), max_size=5), source=addr64)
def test_readers_sharing_pieces_count_each_their_own(chunks, cuts, source):
    """A chain's receivers read the same frames (the pieces taken apart once serve them all), each with its
    own source filter and its own chunking: each reader equals its reference, every count included."""
    stream = b"".join(chunks)
    cuts = sorted(c for c in cuts if c <= len(stream))
    reads = [chunks, [stream[a:b] for a, b in zip([0] + cuts, cuts + [len(stream)])]]
    for src in (xbee.LEADER_ADDR64, source, None):
        for chunking in reads:
            fast, ref = xbee.FrameReader(src, rf_check=payload_ok), _DigiReader(src, rf_check=payload_ok)
            for c in chunking:
                assert fast.feed(c) == ref.feed(c)
            assert _counters(fast) == _counters(ref)


# -- the robot: the straightforward sub-step form, bit for bit ---------------------------------------

class _ReferenceRobot(DiffDriveRobot):
    """The robot model as written before the speed work: v, omega and the clipped lag anew each sub-step."""

    def _wheel_accel(self, cmd, v):
        a = (cmd - v) / self.tau
        am = self.a_max
        return am if a > am else (-am if a < -am else a)

    def accel(self):
        al = self._wheel_accel(self.cmd_l, self.vl)
        ar = self._wheel_accel(self.cmd_r, self.vr)
        return 0.5 * (al + ar), (ar - al) / self.b

    def kinematics(self):
        c, s = math.cos(self.theta), math.sin(self.theta)
        v, w = self.v, self.omega
        vdot, _ = self.accel()
        return v * c, v * s, vdot * c - v * w * s, vdot * s + v * w * c

    def advance(self, dt, substeps=4):
        h = dt / substeps
        for _ in range(substeps):
            al = self._wheel_accel(self.cmd_l, self.vl)
            ar = self._wheel_accel(self.cmd_r, self.vr)
            v0, w0 = self.v, self.omega
            self.vl += al * h
            self.vr += ar * h
            v1, w1 = self.v, self.omega
            vm, wm = 0.5 * (v0 + v1), 0.5 * (w0 + w1)
            th = self.theta + 0.5 * wm * h
            self.x += vm * math.cos(th) * h
            self.y += vm * math.sin(th) * h
            self.theta += wm * h
            self.odometer += abs(vm) * h


speeds = st.floats(-3.5, 3.5, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(v0=speeds, steps=st.lists(st.tuples(speeds, speeds, st.floats(1e-4, 0.2), st.integers(1, 6)),
                                 min_size=1, max_size=12),
       theta=st.floats(-7.0, 7.0))
def test_robot_advance_and_kinematics_are_the_reference_bit_for_bit(v0, steps, theta):
    cfg = load_scenario("paper").robot
    fast, ref = DiffDriveRobot(cfg, 1.0, 2.0, theta, v0), _ReferenceRobot(cfg, 1.0, 2.0, theta, v0)
    for cl, cr, dt, n in steps:
        fast.command(cl, cr)
        ref.command(cl, cr)
        assert fast.kinematics() == ref.kinematics()
        fast.advance(dt, n)
        ref.advance(dt, n)
        assert (fast.x, fast.y, fast.theta, fast.vl, fast.vr, fast.odometer) == \
            (ref.x, ref.y, ref.theta, ref.vl, ref.vr, ref.odometer)


@settings(max_examples=60, deadline=None)
@given(v0=speeds, cl=speeds, turn=st.one_of(st.just(0.0), st.floats(-1.0, 1.0)), theta=st.floats(-7.0, 7.0),
       dts=st.lists(st.floats(1e-3, 0.1), min_size=1, max_size=8))
def test_robot_holding_its_wheels_is_the_reference_bit_for_bit(v0, cl, turn, theta, dts):
    """Long on one command, the wheels converge until their lag steps round to nothing (the shortcut where
    only the pose moves), straight (equal targets) and turning."""
    cfg = load_scenario("paper").robot
    fast, ref = DiffDriveRobot(cfg, 1.0, 2.0, theta, v0), _ReferenceRobot(cfg, 1.0, 2.0, theta, v0)
    fast.command(cl, cl + turn)
    ref.command(cl, cl + turn)
    for k in range(400):
        dt = dts[k % len(dts)]
        fast.advance(dt)
        ref.advance(dt)
        assert (fast.x, fast.y, fast.theta, fast.vl, fast.vr, fast.odometer) == \
            (ref.x, ref.y, ref.theta, ref.vl, ref.vr, ref.odometer)


# -- the one-link channel: SharedChannel's frames, draws and counters --------------------------------

@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), loss=st.floats(0.0, 0.9), corrupt=st.floats(0.0, 0.5),
       outage=st.booleans(), gaps=st.lists(st.floats(0.0, 0.3), min_size=1, max_size=40),
       payload=st.binary(min_size=0, max_size=60))
def test_radio_channel_is_shared_channel_with_one_link(seed, loss, corrupt, outage, gaps, payload):
    cfg = load_scenario("paper").radio.model_copy(update={
        "loss_good": loss, "corrupt_prob": corrupt, "outages": [(0.5, 0.7)] if outage else []})
    fast = RadioChannel(cfg, np.random.default_rng(seed))
    ref = SharedChannel(cfg, {(0, 1): np.random.default_rng(seed)}, [xbee.LEADER_ADDR64, 0])
    t = 0.0
    for g in gaps:
        t += g
        fast.send(t, payload)
        ref.send(t, payload, 0)
        t_read = t + g / 2
        assert fast.receive(t_read) == ref.receive(t_read, 1)
        assert fast.last_tx_frame == ref.last_tx_frame
        assert (fast.sent, fast.lost, fast.lost_outage, fast.corrupted, fast.delivered) == \
            (ref.sent, ref.lost, ref.lost_outage, ref.corrupted, ref.delivered)
        assert fast.bad_state == ref.links[0][0][1].bad
        assert fast.last_latency == ref.last_latency or (math.isnan(fast.last_latency) and
                                                        math.isnan(ref.last_latency))
    assert fast.receive(t + 10.0) == ref.receive(t + 10.0, 1)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), loss=st.floats(0.0, 0.5), corrupt=st.floats(0.0, 0.5),
       events=st.lists(st.tuples(st.integers(0, 2), st.floats(0.0, 0.02), st.binary(min_size=0, max_size=40)),
                       min_size=1, max_size=40),
       reads=st.lists(st.floats(0.0, 0.004), min_size=1, max_size=80))
def test_shared_channel_uart_gives_every_byte_whose_period_has_ended(seed, loss, corrupt, events, reads):
    """The UART model, restated here: a receiver has read, by t, the bytes of each frame it received whose byte
    periods ended (floor((t - start) baud/10 + 1e-6) of them), frames in arrival order, a frame a later collision
    cancelled before any of it was read skipped. The channel's reads at any times, whole or mid-frame, give that."""
    cfg = load_scenario("paper").radio.model_copy(update={"loss_good": loss, "corrupt_prob": corrupt})
    rngs = {(j, i): np.random.default_rng([seed, j, i]) for j in range(3) for i in range(1, 3) if i != j}
    ch = SharedChannel(cfg, rngs, [100, 101, 102])
    t, schedule = 0.0, {1: [], 2: []}
    for tx, gap, payload in events:
        t += gap
        before = {rx: len(ch._rx_queue[rx]) for rx in (1, 2)}
        ch.send(t, payload, tx)
        for rx in (1, 2):
            schedule[rx] += list(ch._rx_queue[rx])[before[rx]:]  # the frames this send put on rx's UART
    bps = cfg.baud / 10
    got = {1: b"", 2: b""}
    t_read = 0.0
    for gap in reads + [10.0]:
        t_read += gap
        for rx in (1, 2):
            got[rx] += ch.receive(t_read, rx)
    for rx in (1, 2):  # all read by the last time (10 s after the last send): every frame not cancelled, whole
        assert got[rx] == b"".join(it[1] for it in schedule[rx] if not it[3])
    # and at every intermediate time the count follows the byte-period rule (a second channel, the same draws)
    ch2 = SharedChannel(cfg, {k: np.random.default_rng([seed, *k]) for k in rngs}, [100, 101, 102])
    t = 0.0
    for tx, gap, payload in events:
        t += gap
        ch2.send(t, payload, tx)
    # reads ~2 ms apart, inside frames (a 40-byte Receive Packet takes ~5 ms at 115200 baud), and a third of a
    # byte period before and after each frame's last byte ends
    times = list(np.cumsum(reads)) + [it[4] + d / bps for rx in (1, 2) for it in schedule[rx] for d in (-0.3, 0.3)]
    for t_read in sorted(times):
        for rx in (1, 2):
            data = ch2.receive(t_read, rx)
            expect = sum(min(len(it[1]), max(0, int((t_read - it[0]) * bps + 1e-6)))
                         for it in schedule[rx] if not it[3])
            got_so_far = got.setdefault(("n", rx), 0) + len(data)
            got[("n", rx)] = got_so_far
            assert got_so_far == expect  # (every send came first: the cancelled frames were so before any read)


# -- the world's navigation noise: the draws and sums of direct numpy calls -------------------------

def test_navigation_readings_are_the_direct_draws():
    scn = load_scenario("bench")
    w = World(scn, 11)
    rng = np.random.default_rng(11).spawn(3)[2]  # the world's encoder/navigation generator (third child)
    r = scn.robot
    for k in range(1500):  # past the 1024-draw blocks, reads in the loop's order and in others
        order = ("enc", "head", "pos") if k % 3 else ("pos", "enc", "head")
        for what in order:
            robot = w.wingman
            if what == "enc":
                n = rng.standard_normal(2) * r.encoder_noise_std
                assert w.encoders() == (robot.vl + n[0], robot.vr + n[1])
            elif what == "head":
                assert w.heading() == robot.theta + rng.standard_normal() * r.heading_noise_std
            else:
                n = rng.standard_normal(2) * r.position_noise_std
                assert w.position() == (robot.x + n[0], robot.y + n[1])
        w.set_duty(0.3 + 0.001 * (k % 50), 0.35)
        w.advance(0.1)


# -- the receiver's plausibility check: the loop over the fields it replaced -------------------------

def _plausible_reference(s):
    for v in (s.t, s.x, s.y, s.heading, s.speed, s.accel_cmd):
        if v != v or v in (math.inf, -math.inf):
            return False
    if abs(s.speed) > 30.0 or abs(s.accel_cmd) > 30.0 or abs(s.heading) > 1e3:
        return False
    return abs(s.x) <= 1e5 and abs(s.y) <= 1e5 and s.maneuver <= 16


wild = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1e5, -1e5, 30.0]))


@settings(max_examples=500, deadline=None)
@given(f=st.tuples(wild, wild, wild, wild, wild, wild), maneuver=st.integers(0, 255))
def test_plausible_is_the_field_loop(f, maneuver):
    from wingguard.radio.link import plausible
    from wingguard.types import LeaderState

    s = LeaderState(*f, maneuver, 0)
    assert plausible(s) == _plausible_reference(s)


class _ReferenceWorld(World):
    """World.advance as written before the speed work: the leader's state object through LeaderRadio.step."""

    def advance(self, T):
        self.autopilot.step(self.t, T)
        if self.leader_radio.due(self.t):
            self.leader_radio.step(self.t, self.leader_state())
        for robot in (self.agents[:1] if self._lazy else self.agents):
            robot.advance(T)
        self.t += T


@pytest.mark.parametrize("scenario", ["paper", "bench"])
def test_the_world_broadcasts_what_leader_radio_step_sends(scenario):
    scn = load_scenario(scenario)
    fast, ref = World(scn, 3), _ReferenceWorld(scn, 3)
    for k in range(1200):  # through the leader's brakes, stops and turns
        for w in (fast, ref):
            w.set_duty(0.4, 0.42)
            w.advance(0.03)
            w.advance(0.07)
        assert fast.channel.last_tx_frame == ref.channel.last_tx_frame
        assert fast.uart_bytes(fast.t) == ref.uart_bytes(ref.t)
        assert (fast.t, fast.leader.x, fast.wingman.y) == (ref.t, ref.leader.x, ref.wingman.y)


# -- the payload from fields, and the decode of a checked payload --------------------------------------

_field_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e3, 1e3))


@settings(max_examples=500, deadline=None)
@given(t=st.one_of(st.floats(-1.0, 5e6), st.floats(allow_nan=True, allow_infinity=True)), x=_field_floats,
       y=_field_floats, h=_field_floats, v=_field_floats, a=_field_floats, maneuver=st.integers(-2, 300),
       seq=st.integers(-2, 70000))
def test_encode_fields_is_encode_payload(t, x, y, h, v, a, maneuver, seq):
    """The same bytes, or the same exception type and message, as encode_payload of the LeaderState."""
    from wingguard.radio.payload import decode_checked, decode_payload, encode_fields, encode_payload
    from wingguard.types import LeaderState

    try:
        want = encode_payload(LeaderState(t, x, y, h, v, a, maneuver, seq))
    except Exception as exc:  # noqa: BLE001 - whatever it raises, encode_fields raises too
        with pytest.raises(type(exc)) as got:
            encode_fields(t, x, y, h, v, a, maneuver, seq)
        assert str(got.value) == str(exc)
        return
    assert encode_fields(t, x, y, h, v, a, maneuver, seq) == want
    assert payload_ok(want)
    d, ref = decode_checked(want), decode_payload(want)
    assert d == ref or (repr(d) == repr(ref))  # NaN fields: equal as written
