"""Test vectors for the 8051: one record of driver inputs per cycle.

The vectors are a scenario stream (:func:`wingguard.sim.streams.generate_stream`:
z, c, zu per cycle, NaN = missing) plus what the rest of the cycle's compute
reads: the last leader frame (its ms time stamp and float32 fields), the
wingman's own position fix, heading, odometry speed and predicted
acceleration. Those are the arguments of the stream generator's own call
to :func:`~wingguard.firmware.aids.radio_aids`, recorded as it runs, so the
vectors are the stream itself, not a re-implementation of it.

:func:`pack_input` lays a record out as the firmware's ``wg_in_t`` (SDCC:
little-endian, packed, IEEE float32) for the simulator to poke into XRAM.
"""

from __future__ import annotations

import math
import struct
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from ..config import Scenario
from ..sim import streams as _streams
from ..sim.streams import Stream, generate_stream
from ..types import LeaderState

__all__ = ["CycleVectors", "make_vectors", "pack_input", "IN_FORMAT", "IN_SIZE", "FLAG_Z", "FLAG_ZU", "FLAG_LEADER",
           "FLAG_TIMEOUT"]

FLAG_Z, FLAG_ZU, FLAG_LEADER = 0x01, 0x02, 0x04
FLAG_TIMEOUT = 0x08  # no echo: a stream's missing z is a timeout (the Python filter's step(z=None) default)
IN_FORMAT = "<BfffIfffffffffffff"  # wg_in_t, field by field (firmware/c/wg.h)
IN_SIZE = struct.calcsize(IN_FORMAT)


@dataclass(frozen=True)
class CycleVectors:
    """Per-cycle inputs of the firmware's compute, with the stream they came from.

    ``leader[k]`` is the last leader frame received by cycle k (None before
    the first); ``nav[k]`` is (x, y, heading, own_speed, own_accel, r_aid).
    """

    stream: Stream
    period_ms: int
    leader: tuple[LeaderState | None, ...]
    nav: np.ndarray  # shape (n, 6)

    def __len__(self) -> int:
        return len(self.stream)

    def leader_ms(self, k: int) -> int:
        """Time stamp of cycle k's leader frame, ms (0 if none)."""
        L = self.leader[k]
        return 0 if L is None else round(L.t * 1000.0)

    def age_ms(self, k: int) -> int:
        """Cycle k's leader frame age, ms, as the firmware's ms clock gives it."""
        return k * self.period_ms - self.leader_ms(k)

    def head(self, n: int) -> "CycleVectors":
        """The first n cycles."""
        s = self.stream
        cut = {f: getattr(s, f)[:n] for f in ("t", "r", "u", "a", "z", "c", "zu", "maneuver")}
        cut |= {f: getattr(s, f)[:n] for f in ("c_imu", "zu_var", "c_out") if getattr(s, f) is not None}
        return CycleVectors(Stream(s.name, s.seed, s.T, **cut), self.period_ms, self.leader[:n], self.nav[:n])


@contextmanager
def _recording_aids(calls: list):
    """Record every radio_aids call the stream generator makes."""
    original = _streams.radio_aids

    def recorder(leader, age, heading, x, y, speed, accel, r_hat, timeout, **kw):
        calls.append((leader, x, y, heading, speed, accel, r_hat))
        return original(leader, age, heading, x, y, speed, accel, r_hat, timeout, **kw)

    _streams.radio_aids = recorder
    try:
        yield
    finally:
        _streams.radio_aids = original


def make_vectors(scn: Scenario, seed: int, cycles: int | None = None) -> CycleVectors:
    """Generate the scenario's stream for ``seed`` and record the cycle inputs.

    Parameters
    ----------
    scn : Scenario
        The scenario (its duration is cut to ``cycles`` periods if given).
    seed : int
        Run seed.
    cycles : int, optional
        Number of cycles (default: the whole scenario).
    """
    if cycles is not None:
        scn = scn.with_overrides(duration=max(cycles, 2) * scn.period)
    calls: list = []
    with _recording_aids(calls):
        stream = generate_stream(scn, seed)
    n = len(stream) if cycles is None else min(cycles, len(stream))
    if len(calls) != len(stream):
        raise RuntimeError(f"recorded {len(calls)} radio_aids calls for {len(stream)} cycles: "
                           "wingguard.sim.streams.generate_stream changed how it calls radio_aids")
    leader = tuple(c[0] for c in calls[:n])
    nav = np.array([c[1:] for c in calls[:n]], dtype=float)
    T_ms = round(scn.period * 1000.0)
    vec = CycleVectors(stream, T_ms, leader, nav)
    return vec.head(n) if n < len(stream) else vec


def _nan_to_zero(v: float) -> float:
    return 0.0 if v != v else float(v)


def pack_input(vec: CycleVectors, k: int) -> bytes:
    """Cycle k's ``wg_in_t`` record."""
    s = vec.stream
    z, zu = s.z[k], s.zu[k]
    L = vec.leader[k]
    flags = ((FLAG_Z if z == z else FLAG_TIMEOUT) | (FLAG_ZU if zu == zu else 0)
             | (FLAG_LEADER if L is not None else 0))
    lx = ly = lh = lv = la = 0.0
    if L is not None:
        lx, ly, lh, lv, la = L.x, L.y, L.heading, L.speed, L.accel_cmd
    x, y, heading, speed, accel, r_aid = (float(v) for v in vec.nav[k])
    if not math.isfinite(r_aid):
        r_aid = 0.0
    # the calibrated inputs of the filter (docs/akf.md section 10.4): c at the trigger and the speed's variance
    c_out = float(s.c[k]) if s.c_out is None else float(s.c_out[k])
    r_u = 0.0 if s.zu_var is None else _nan_to_zero(s.zu_var[k])
    return struct.pack(IN_FORMAT, flags, _nan_to_zero(z), float(s.c[k]), _nan_to_zero(zu),
                       vec.leader_ms(k) & 0xFFFFFFFF, lx, ly, lh, lv, la, x, y, heading, speed, accel, r_aid,
                       c_out, r_u)
