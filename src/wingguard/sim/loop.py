"""One closed loop; the firmware is reached through a backend.

Cycle k of every run, whatever runs the firmware:

1. record the truth at t_k;
2. :func:`sense`: ``world.ping()`` at t_k, the world moves on by the echo
   time (the firmware blocks on the echo), then the other ports are read
   as the hardware would present them at t_k + echo time (UART bytes the
   XBee delivered, encoders, heading, position fix): a :class:`Sensed`;
3. the backend runs one firmware cycle on it and answers an
   :class:`Actuation` (duties and the firmware's telemetry);
4. ``world.set_duty()``; the world advances over the rest of the period.

Backends (DESIGN.md section 10): :class:`InProcessBackend` (a call per
cycle, :mod:`wingguard.sim.runner`), the HIL plant over a byte stream
(:mod:`wingguard.hil.plant_server`) and the C image on a simulated 8051
(:mod:`wingguard.mcu.pil`). The world does not know which one it talks to;
the run record is the same, with the backend's name in it.
"""

from __future__ import annotations

import heapq
import math
from array import array
import time
from dataclasses import dataclass, field
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from mypy_extensions import mypyc_attr

from ..config import Scenario
from ..firmware.wingman import WingmanFirmware
from ..guard import Event
from ..types import Echo
from .world import World

__all__ = ["Sensed", "Actuation", "Backend", "BackendStopped", "RunRecord", "AgentRecord", "SensedPorts", "InProcessBackend",
           "ChainUnsupported", "run_loop", "sense", "truth_columns", "log_columns", "TIMESERIES_COLUMNS", "COUNTER_KEYS"]

TIMESERIES_COLUMNS = (
    "t", "r_true", "u_true", "a_true", "z", "c", "zu", "maneuver",
    "r_hat", "u_hat", "a_hat", "var_r", "var_u", "var_a", "mode",
    "v_cmd", "omega_cmd", "duty_left", "duty_right", "radio_age", "echo_time", "compute_us",
    "leader_x", "leader_y", "wingman_x", "wingman_y", "wingman_v",
)

# the firmware's counters every backend reports, in summary.json's order
COUNTER_KEYS = ("deadline_overruns", "radio_frames_lost", "radio_frames_corrupt", "radio_frames_received",
                "radio_frames_refused", "gated_outliers")


@dataclass(frozen=True, slots=True)
class Sensed:
    """What the wingman's hardware presents in cycle k, sampled by the plant."""

    k: int
    t: float  # s, cycle start = ping time
    echo: Echo  # the ultrasonic echo measured at t (ticks None = no echo)
    echo_time: float  # s the echo wait took (time of flight, or the timeout)
    radio: bytes  # UART bytes the XBee delivered by t + echo_time (escaped API frames)
    encoders: tuple[float, float]  # m/s, measured wheel speeds at t + echo_time
    heading: float  # rad, counter-clockwise from +x
    position: tuple[float, float]  # m, own position fix in the world frame


@dataclass(frozen=True, slots=True)
class Actuation:
    """What the firmware answered for one cycle."""

    duty_left: float  # [-1, 1], applied at t + echo_time (+ compute)
    duty_right: float
    columns: dict  # the firmware's time-series columns (NaN where a backend cannot tell)
    event: Event | None  # a guard transition this cycle
    radio_tx: tuple[bytes, ...] = ()  # payloads the firmware broadcast this cycle (a chain's wingmen)
    delay_next: float = 0.0  # s the firmware stretches this cycle (re-phasing its executive)


class ChainUnsupported(ValueError):
    """A backend that reaches one firmware cannot run a chain of several wingmen (yet)."""


class BackendStopped(Exception):
    """A backend ends the run early (the link closed, the chip stopped answering, ...).

    Parameters
    ----------
    outcome : str
        Short outcome label for the summary (``firmware silent``, ``link closed``, ...).
    message : str
        What happened, for a person.
    """

    def __init__(self, outcome: str, message: str) -> None:
        super().__init__(message)
        self.outcome, self.message = outcome, message


class Backend(Protocol):
    """A way to reach the wingman firmware."""

    name: str  # "inprocess" | "hil" | "pil": summary.json "backend"

    def open(self, scn: Scenario, seed: int, n_cycles: int, filter_name: str | None,
             guard_enabled: bool) -> str:
        """Start a session; return the name of the filter actually in use.

        In a chain of several wingmen (``formation.wingmen`` > 1) it is
        called with two more keywords, ``agent`` (i, the wingman's place)
        and ``t0`` (s, its first cycle's start): a backend that cannot run
        a chain's wingman does not take them.
        """

    def cycle(self, s: Sensed) -> Actuation:
        """Run one firmware cycle on ``s``; raise :class:`BackendStopped` to end the run."""

    def counters(self) -> dict:
        """The firmware's counters (:data:`COUNTER_KEYS`) as of the last cycle."""

    def close(self, outcome: str, message: str) -> dict:
        """End the session; a backend-specific section for the summary (may be empty)."""


@dataclass
class RunRecord:
    """Everything one closed-loop run produced."""

    scenario: Scenario
    seed: int
    filter_name: str
    guard_enabled: bool
    data: dict[str, np.ndarray]
    events: list[Event] = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    complete: bool = True
    backend: str = "inprocess"
    outcome: str = "complete"  # complete | interrupted | the backend's BackendStopped outcome
    message: str = ""
    chain: list = field(default_factory=list)  # per wingman i = 1..N: AgentRecord (data above = wingman 1's)
    branches: tuple = ()  # noise restarts (agent, cycle, seed) of multilevel splitting; () for a seed's own run


@dataclass
class AgentRecord:
    """One wingman's share of a chain's run."""

    agent: int  # i: follows agent i-1 (0 = the leader)
    filter_name: str
    data: dict[str, np.ndarray]  # its time series (truth columns: link i and both its agents)
    events: list[Event]
    stats: dict
    phase: float  # s, its cycle start after the leader's clock tick


def truth_columns(world: World, i: int = 1, rel: tuple | None = None) -> dict:
    """The plant's columns of wingman i's time series at its cycle start ("leader" = the agent ahead).

    ``rel``: ``world.truth(i)`` if the caller has just taken it.
    """
    r, u, a, _ = world.truth(i) if rel is None else rel
    L, W = world.agents[i - 1], world.agents[i]
    return {"r_true": r, "u_true": u, "a_true": a, "maneuver": world.autopilot.maneuver, "leader_x": L.x,
            "leader_y": L.y, "wingman_x": W.x, "wingman_y": W.y, "wingman_v": W.v}


def sense(world: World, k: int) -> Sensed:
    """Ping at t_k, let the echo time pass, read the other ports."""
    t = world.t
    echo = world.ping()
    tof = world.last_echo_time
    world.advance(tof)  # the firmware waits for the echo; then its ports are read
    radio = world.uart_bytes(world.t)
    enc = world.encoders()
    heading = world.heading()
    pos = world.position()
    return Sensed(k, t, echo, tof, radio, enc, heading, pos)


_TRUTH_KEYS = ("r_true", "u_true", "a_true", "maneuver", "leader_x", "leader_y", "wingman_x", "wingman_y",
               "wingman_v")  # truth_columns' keys, in its order
_LOG_KEYS = ("t", "z", "c", "zu", "r_hat", "u_hat", "a_hat", "var_r", "var_u", "var_a", "mode", "v_cmd",
             "omega_cmd", "duty_left", "duty_right", "radio_age", "echo_time", "compute_us")  # log_columns' keys


def log_columns(log) -> dict:
    """The firmware's columns of the time series from a :class:`~wingguard.firmware.wingman.CycleLog`."""
    return {"t": log.t, "z": log.z, "c": log.c, "zu": log.zu, "r_hat": log.r_hat, "u_hat": log.u_hat,
            "a_hat": log.a_hat, "var_r": log.var_r, "var_u": log.var_u, "var_a": log.var_a, "mode": log.mode,
            "v_cmd": log.v_cmd, "omega_cmd": log.omega_cmd, "duty_left": log.duty_left,
            "duty_right": log.duty_right, "radio_age": log.radio_age, "echo_time": log.echo_time,
            "compute_us": log.compute * 1e6}


class SensedPorts:
    """All of the wingman's ports, served from the cycle's :class:`Sensed`.

    The UART read hands over the cycle's bytes once (bytes received since
    the last read); the motor port keeps the last duties; broadcasts are
    collected for the cycle's :class:`Actuation`.
    """

    def __init__(self) -> None:
        self.s: Sensed | None = None
        self._radio = b""
        self._echo: Any = None
        self._enc: Any = None
        self._heading: Any = None
        self._pos: Any = None
        self.duty = (0.0, 0.0)
        self.sent: list[bytes] = []

    def load(self, s: Sensed) -> None:
        """Make ``s`` the readings of the next cycle."""
        self.s = s
        self.load_values(s.echo, s.radio, s.encoders, s.heading, s.position)

    def load_values(self, echo: Echo, radio: bytes, encoders: tuple, heading: float, position: tuple) -> None:
        """:meth:`load` without a :class:`Sensed` (the in-process pair's loop: one object less per cycle)."""
        self._echo, self._radio, self._enc, self._heading, self._pos = echo, radio, encoders, heading, position
        self.sent = []

    def broadcast(self, payload: bytes) -> None:
        self.sent.append(payload)

    def ping(self) -> Echo:  # RangeSensor
        return self._echo

    def read(self) -> bytes:  # RadioPort
        data, self._radio = self._radio, b""
        return data

    def set_duty(self, left: float, right: float) -> None:  # Motors
        self.duty = (left, right)

    def encoders(self) -> tuple[float, float]:
        return self._enc

    def heading(self) -> float:  # Navigation
        return self._heading

    def position(self) -> tuple[float, float]:
        return self._pos

    perf = staticmethod(time.perf_counter)  # Clock: the host's, for the compute-time column only


@mypyc_attr(allow_interpreted_subclasses=True)  # subclassed by interpreted code (see wingguard/_compiled.py)
class InProcessBackend:
    """The Python :class:`~wingguard.firmware.wingman.WingmanFirmware`, one call per cycle."""

    name = "inprocess"
    runs_chains = True  # open() takes agent= and t0=

    def __init__(self) -> None:
        self.fw: Any = None
        self.ports = SensedPorts()

    def open(self, scn: Scenario, seed: int, n_cycles: int, filter_name: str | None, guard_enabled: bool,
             agent: int = 1, t0: float = 0.0) -> str:
        p = self.ports
        self.fw = WingmanFirmware(scn, p, p, p, p, p, filter_name=filter_name, guard_enabled=guard_enabled,
                                  agent=agent, t0=t0)
        return self.fw.filter_name

    def cycle(self, s: Sensed) -> Actuation:
        p = self.ports
        p.load(s)
        log = self.fw.cycle()
        d_l, d_r = p.duty
        return Actuation(d_l, d_r, log_columns(log), log.event, tuple(p.sent), self.fw.take_delay())

    def counters(self) -> dict:
        fw = self.fw
        radio = fw.radio
        return {"deadline_overruns": fw.deadline_overruns, "radio_frames_lost": radio.frames_lost_seq,
                "radio_frames_corrupt": radio.reader.checksum_errors, "radio_frames_received": radio.received,
                "radio_frames_refused": radio.implausible + fw.radio_refused,
                "gated_outliers": getattr(fw.filter, "rejects", 0) + getattr(fw.filter, "rejects_speed", 0),
                "echoes_refused": fw.echoes_refused, "echoes_masked": fw.echoes_masked, "rephases": fw.rephases}

    def close(self, outcome: str, message: str) -> dict:
        return {}


def run_loop(scn: Scenario, seed: int, backend, filter_name: str | None = None,
             guard_enabled: bool = True, duration: float | None = None, progress=None,
             branches: Sequence = ()) -> RunRecord:
    """Run one scenario in closed loop with the firmware behind ``backend``.

    Parameters
    ----------
    scn : Scenario
    seed : int
        Run seed (plant noise, sensor, radio).
    backend : Backend or sequence of Backend
        How the firmware is reached: one per wingman of the chain
        (``formation.wingmen``). Exceptions from ``open`` propagate
        (nothing has run then).
    filter_name : str, optional
        Estimator in the loop; default the scenario's.
    guard_enabled : bool
        False runs the unmitigated twin (every wingman unguarded).
    duration : float, optional
        Override the scenario duration (short mode), s.
    progress : callable, optional
        Called with the cycle index every 100 cycles.
    branches : sequence of (agent, cycle, seed)
        Branch points of multilevel splitting: right after wingman ``agent``
        finishes its firmware cycle ``cycle``, the world's noise restarts
        from ``seed`` (:meth:`World.reseed`); several at the same point: the
        last one counts. Empty (the default): the run is the seed's.

    Returns
    -------
    RunRecord
        Wingman 1's columns, events and counters at the top (the pair's
        record), every wingman's in ``chain``; ``complete`` False (and the
        columns cut to the cycles done) when a backend stopped early or the
        user interrupted (``outcome`` ``interrupted``).

    Notes
    -----
    Within a period the world advances from event to event: wingman i
    pings at its phase offset, and its echo wait ends (sensing, the
    firmware cycle, new duties, its broadcast) one echo time later, which
    may fall into the next period. For the pair (one wingman, offset 0)
    that is ping, ``advance(tof)``, cycle, ``advance(T - tof)``.
    """
    backends = list(backend) if isinstance(backend, (list, tuple)) else [backend]
    N = scn.formation.wingmen
    if N > 1 and not all(getattr(b, "runs_chains", False) for b in backends):
        name = next(b.name for b in backends if not getattr(b, "runs_chains", False))
        raise ChainUnsupported(f"formation.wingmen = {N}: the {name} backend runs a single wingman; "
                               "run a chain in process ('wingguard run')")
    if len(backends) != N:
        raise ValueError(f"{N} wingmen need {N} backends, got {len(backends)}")
    T = scn.period
    n = int(round((duration or scn.duration) / T))
    world = World(scn, seed)
    phases = world.phases
    if N == 1:
        names = [backends[0].open(scn, seed, n, filter_name, guard_enabled)]
    else:
        names = [b.open(scn, seed, n, filter_name, guard_enabled, agent=i, t0=phases[i - 1])
                 for i, b in enumerate(backends, 1)]
    cols = [{key: np.full(n, math.nan) for key in TIMESERIES_COLUMNS} for _ in range(N)]
    events: list[list[Event]] = [[] for _ in range(N)]
    done = [0] * N
    outcome, message = "complete", ""
    branch_at = {(int(a), int(c)): int(b) for a, c, b in branches}  # the last of several at one point counts
    try:
        _run_agents(world, backends, n, T, phases, cols, events, done, progress, branch_at)
    except BackendStopped as exc:
        d = min(done)
        outcome, message = exc.outcome, f"cycle {d} (t = {d * T:.1f} s): {exc.message}"
    except KeyboardInterrupt:
        outcome, message = "interrupted", f"interrupted by the user at cycle {min(done)}"
    chain = []
    for i, b in enumerate(backends, 1):
        cnt = b.counters()
        stats = {"deadline_overruns": cnt["deadline_overruns"], "radio_frames_sent": world.channel.sent_by[i - 1],
                 **{key: cnt[key] for key in COUNTER_KEYS[1:]}}  # frames sent: by the agent it listens to
        if N > 1:
            stats["crosstalk_echoes"] = world.crosstalk_echoes[i]
            stats["echoes_refused"] = cnt.get("echoes_refused", 0)
            stats["echoes_masked"] = cnt.get("echoes_masked", 0)
            stats["rephases"] = cnt.get("rephases", 0)
        stats.update(b.close(outcome, message))
        m = done[i - 1]
        data = cols[i - 1] if m == n else {key: v[:m].copy() for key, v in cols[i - 1].items()}
        chain.append(AgentRecord(i, names[i - 1], data, events[i - 1], stats, phases[i - 1]))
    first = chain[0]
    if N > 1:
        first.stats["radio_collisions"] = world.channel.collisions
    return RunRecord(scn, seed, first.filter_name, guard_enabled, first.data, first.events, first.stats,
                     complete=outcome == "complete", backend=backends[0].name, outcome=outcome, message=message,
                     chain=chain if N > 1 else [], branches=tuple(tuple(int(x) for x in b) for b in branches))


def _run_agents(world: World, backends: list, n: int, T: float, phases: list, cols: list, events: list,
                done: list, progress, branch_at: dict) -> None:
    """:func:`run_loop`'s event loop: any number of wingmen, from period to period.

    Every wingman has exactly one pending event at a time: its ping, then the
    end of its echo wait (sensing, its firmware cycle, new duties, its
    broadcast), then its next ping. The pending events are one heap ordered
    by (period, offset into it, kind, wingman): at one instant a cycle that
    ends goes before one that starts, and a lower wingman first. Offsets are
    normalized into [0, T) by subtracting whole periods; the world advances
    from event to event and then to the period's end, whose clock is set to
    (k+1) T exactly. Period n only finishes the echo waits that ran past the
    last period (a ping pending there at its start is not made).

    The in-process firmware is called without the :class:`Sensed` and
    :class:`Actuation` objects (its ports are loaded directly) and its rows
    are tuples; other backends get and give them as always, with dict rows.
    The columns are written at the end (also when a backend stops the run),
    from one row per finished cycle. ``done[i-1]``: wingman i's cycles
    finished; ``branch_at``: {(wingman, cycle): seed} of :meth:`World.reseed`.
    """
    PING, ACT = 1, 0  # at the same instant a cycle that ends goes before one that starts
    N = len(backends)
    inproc = [type(b) is InProcessBackend for b in backends]
    # per wingman i (index i-1): the in-process firmware's entry points (None: through Sensed / Actuation)
    direct = [(b.ports, b.ports.load_values, b.fw.cycle_values, b.fw.take_delay) if ip else None
              for b, ip in zip(backends, inproc)]
    # in process: one flat array of doubles, the rows' values in _TRUTH_KEYS + _LOG_KEYS order (no float objects held
    # for the run: at N = 8 those were ~4 MB, which the cache felt); else a list of dicts
    rows: list = [array("d") if ip else [] for ip in inproc]
    autopilot, agents = world.autopilot, world.agents
    advance, truth, ping, uart, enc, head, pos = (world.advance, world.truth, world.ping, world.uart_bytes,
                                                  world.encoders, world.heading, world.position)
    set_duty, broadcast, echo_times = world.set_duty, world.broadcast, world.echo_times
    push, pop = heapq.heappush, heapq.heappop
    pending: list = []  # (period, offset s into it, kind, wingman, state)
    for i in range(1, N + 1):
        p_k, p_o = 0, phases[i - 1]
        while p_o >= T:
            p_k, p_o = p_k + 1, p_o - T
        pending.append((p_k, p_o, PING, i, None))
    heapq.heapify(pending)
    try:
        for k in range(n + 1):  # period n only finishes echo waits that ran past the last period
            if k == n:
                pending = [e for e in pending if not (e[0] == k and e[2] == PING)]
                heapq.heapify(pending)
            off = 0.0  # s into the period
            while pending and pending[0][0] == k:
                _, o, kind, i, st = pop(pending)
                if o > off:
                    advance(o - off)
                    off = o
                if kind == PING:
                    kk = done[i - 1]
                    rel = truth(i)
                    row: Any
                    if inproc[i - 1]:  # truth_columns' values, in _TRUTH_KEYS order
                        r, u, a, _ = rel
                        L, W = agents[i - 1], agents[i]
                        row = (r, u, a, autopilot.maneuver, L.x, L.y, W.x, W.y, 0.5 * (W.vl + W.vr))
                    else:
                        row = truth_columns(world, i, rel)
                    t_ping = world.t
                    echo = ping(i, rel)
                    tof = echo_times[i]
                    p_k, p_o = k, o + tof
                    while p_o >= T:
                        p_k, p_o = p_k + 1, p_o - T
                    push(pending, (p_k, p_o, ACT, i, (kk, t_ping, echo, tof, row, k, o)))
                    continue
                kk, t_ping, echo, tof, row, k_ping, o_ping = st
                d = direct[i - 1]
                if d is not None:
                    ports, load, fw_cycle, take_delay = d
                    load(echo, uart(world.t, i), enc(i), head(i), pos(i))
                    log = fw_cycle()  # CycleLog's fields: t .. echo_time (as _LOG_KEYS), compute, event
                    d_l, d_r = ports.duty
                    set_duty(d_l, d_r, i)
                    for payload in ports.sent:
                        broadcast(i, payload)
                    buf = rows[i - 1]
                    buf.extend(row)
                    buf.extend(log[:17])
                    buf.append(log[17] * 1e6)
                    event, delay = log[18], take_delay()
                else:
                    s = Sensed(kk, t_ping, echo, tof, uart(world.t, i), enc(i), head(i), pos(i))
                    act = backends[i - 1].cycle(s)
                    set_duty(act.duty_left, act.duty_right, i)
                    for payload in act.radio_tx:
                        broadcast(i, payload)
                    row.update(act.columns)
                    rows[i - 1].append(row)
                    event, delay = act.event, act.delay_next
                if event is not None:
                    events[i - 1].append(event)
                done[i - 1] = kk + 1
                if branch_at and (i, kk) in branch_at:
                    world.reseed(branch_at[(i, kk)])
                if kk + 1 < n:  # its next cycle: one period after this one started, or later if it asked
                    p_k, p_o = k_ping, o_ping + T + delay
                    while p_o >= T:
                        p_k, p_o = p_k + 1, p_o - T
                    push(pending, (p_k, p_o, PING, i, None))
            if k == n:
                break
            if T > off:
                advance(T - off)
            # the period ends at (k+1) T exactly: summing tof + (T - tof) leaves the clock 1e-15 s either side of
            # k T depending on the echo times, and a leader maneuver scheduled at k T then starts a cycle early or
            # late (two backends whose duties differ by an 8-bit PWM step disagreed on that, not on the firmware)
            world.t = (k + 1) * T
            if progress is not None and k % 100 == 0:
                progress(k)
    finally:
        for c, agent_rows, ip in zip(cols, rows, inproc):
            _fill_columns(c, agent_rows, _TRUTH_KEYS + _LOG_KEYS if ip else None)


def _fill_columns(cols: dict, rows: Any, keys: tuple | None) -> None:
    """Write per-cycle rows into the NaN-filled column arrays.

    ``keys``: ``rows`` is an ``array("d")`` of the rows' values one after
    the other, in the order of those keys; None: the rows are dicts (a key
    a row lacks stays NaN). Either way each value is converted to float64
    as an element assignment converts it.
    """
    if keys is not None:
        m = len(rows) // len(keys)
        if not m:
            return
        table = np.frombuffer(rows, dtype=np.float64).reshape(m, len(keys))
        for j, key in enumerate(keys):
            cols[key][:m] = table[:, j]
        return
    m = len(rows)
    if not m:
        return
    for key, arr in cols.items():
        arr[:m] = [r.get(key, math.nan) for r in rows]
