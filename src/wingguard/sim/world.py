"""The plant side of the loop: both robots, the leader's script, sensor and radio.

The world owns the truth. It offers the wingman's hardware what real
hardware would (an echo, UART bytes from the XBee, wheel encoder speeds) and
takes motor duties back; nothing else crosses to the firmware.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from mypy_extensions import mypyc_attr

from ..config import Scenario
from ..plant.leader import LeaderAutopilot
from ..plant.motor import L298N
from ..plant.robot import DiffDriveRobot
from ..plant.ultrasonic import UltrasonicSensor
from ..radio.channel import RadioChannel, SharedChannel
from ..radio.link import _RATE_EPS, LeaderRadio
from ..radio.xbee import node_address
from ..types import Echo, LeaderState

__all__ = ["World", "relative_truth"]

_NAV_BLOCK = 1024  # standard normals fetched at once per navigation generator


class _Normals:
    """A generator's standard normals in call order, fetched in blocks.

    Generator.standard_normal(n) yields the same numbers as n calls of
    standard_normal(), so taking them from a block leaves every draw as it
    was; the encoder, heading and position noise of a wingman share one
    generator and take from one stream, in the order they are read.
    """

    __slots__ = ("rng", "buf")

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.buf: list[Any] = []

    def take(self, n: int) -> list[float]:
        buf = self.buf
        if len(buf) < n:
            fresh = self.rng.standard_normal(_NAV_BLOCK).tolist()
            fresh.reverse()
            buf[:0] = fresh  # the remaining draws (at the end) come first
        if n == 2:  # the readings' pairs (encoders, position fix)
            pop = buf.pop
            return [pop(), pop()]
        return [buf.pop() for _ in range(n)]

    def drop_drawn(self) -> None:
        """Forget the normals fetched ahead: the next read refills from the generator."""
        self.buf = []

    def one(self) -> float:
        if not self.buf:
            self.buf = self.rng.standard_normal(_NAV_BLOCK).tolist()
            self.buf.reverse()
        return self.buf.pop()


def relative_truth(leader: DiffDriveRobot, wingman: DiffDriveRobot) -> tuple[float, float, float, float]:
    """Analytic r, u = dr/dt, a = du/dt and off-axis angle from both robots' states.

    .. math::

        r = |d|,\\quad u = d\\cdot\\dot d / r,\\quad
        a = (\\dot d\\cdot\\dot d + d\\cdot\\ddot d - u^2)/r
    """
    dx, dy = leader.x - wingman.x, leader.y - wingman.y
    lvx, lvy, lax, lay = leader.kinematics()
    wvx, wvy, wax, way = wingman.kinematics()
    vx, vy, ax, ay = lvx - wvx, lvy - wvy, lax - wax, lay - way
    r = math.hypot(dx, dy)
    u = (dx * vx + dy * vy) / r
    a = (vx * vx + vy * vy + dx * ax + dy * ay - u * u) / r
    off = math.atan2(dy, dx) - wingman.theta
    off = (off + math.pi) % (2.0 * math.pi) - math.pi
    return r, u, a, off


@mypyc_attr(allow_interpreted_subclasses=True)  # subclassed by interpreted code (see wingguard/_compiled.py)
class World:
    """The simulated plant for one run: a leader and ``formation.wingmen`` wingmen in a chain.

    Agent 0 is the leader, agent i >= 1 wingman i, which follows agent i-1;
    every method that concerns one wingman's hardware takes its index ``i``
    (default 1, the pair's wingman). All agents' XBees share one radio
    channel (:class:`~wingguard.radio.channel.SharedChannel`).

    Parameters
    ----------
    scn : Scenario
        The scenario.
    seed : int
        Run seed; each random block gets its own child generator. Wingman 1
        draws exactly as the pair always did, so a chain of one is the pair.
    """

    def __init__(self, scn: Scenario, seed: int) -> None:
        root = np.random.default_rng(seed)
        rng_sensor, rng_radio, rng_enc = root.spawn(3)
        self.scn = scn
        N = self.n_wingmen = scn.formation.wingmen
        D, v0 = scn.desired_separation, scn.leader.cruise_speed
        self.leader = DiffDriveRobot(scn.robot, x=N * D, speed=v0)
        self.wingmen = [DiffDriveRobot(scn.robot, x=(N - i) * D, speed=v0) for i in range(1, N + 1)]
        self.agents = [self.leader] + self.wingmen
        self.wingman = self.wingmen[0]
        self.autopilot = LeaderAutopilot(scn.leader, self.leader)
        rng_chan, rng_tx = rng_radio.spawn(2)
        extra = root.spawn(2 * (N - 1) + 2) if N > 1 else []
        sensor_rngs = [rng_sensor] + extra[0:N - 1]
        nav_rngs = [rng_enc] + extra[N - 1:2 * (N - 1)]
        # links: every transmitter (the leader and wingmen 1..N-1: the tail has no follower and stays
        # silent) to every other wingman; a transmitter's first link (to its follower) draws its backoff
        order = [(0, 1)] + [(j, j + 1) for j in range(1, N)]
        order += [(j, i) for j in range(N) for i in range(1, N + 1) if i != j and (j, i) not in order]
        link_rngs = {(0, 1): rng_chan}  # leader -> wingman 1 draws as in the pair
        if N > 1:
            link_rngs.update(zip(order[1:], extra[2 * (N - 1)].spawn(len(order) - 1)))
        self.sensors = [UltrasonicSensor(scn.sensor, r) for r in sensor_rngs]
        self.sensor = self.sensors[0]
        addresses = [node_address(i) for i in range(N + 1)]
        self.channel = SharedChannel(scn.radio, link_rngs, addresses) if N > 1 else \
            RadioChannel(scn.radio, rng_chan, addresses[0])
        self.leader_radio = LeaderRadio(self.channel, rng_tx)
        self.motor = L298N(scn.motor)
        self._rng_nav = nav_rngs
        self._nav = [_Normals(r) for r in nav_rngs]
        self._rng_enc = rng_enc
        self._enc_std = scn.robot.encoder_noise_std
        self._heading_std = scn.robot.heading_noise_std
        self._pos_std = scn.robot.position_noise_std
        phase_rng = extra[-1] if N > 1 else None
        spread = scn.formation.phase_spread * scn.period
        # s, each wingman's cycle start after the leader's clock tick; wingman 1 keeps the pair's 0
        self.phases = [0.0] + ([] if phase_rng is None else (phase_rng.random(N - 1) * spread).tolist())
        self.t = 0.0
        self.echo_times = [0.0] * (N + 1)  # s the last ranging of each wingman took
        self._last_ping = [(-math.inf, 0.0)] * (N + 1)  # (t, path length back to the follower) per agent
        self.crosstalk_echoes = [0] * (N + 1)  # early echoes from a predecessor's ping, per wingman
        self._crosstalk_on = scn.formation.crosstalk
        cfg = scn.sensor  # rad, half the cone; m, the longest path an echo may take; s, the echo window
        self._xtalk_limits = (math.radians(cfg.cone_full_angle) / 2.0, 2.0 * cfg.max_range, cfg.echo_timeout)
        # a chain advances each wingman only when something reads or commands it (a period holds 2N events;
        # moving every robot at each would cost N^2); the pair moves both robots at every step, as always
        self._lazy = N > 1
        self._robot_t = [0.0] * (N + 1)  # s, time each robot has been integrated to (chain only)
        # a chain's robots move in pieces of any length between events (median ~14 ms at N = 8, 5 a period): each
        # piece takes as many sub-steps as keep them no longer than the pair's (a period's advance in 4 sub-steps),
        # where 4 fixed ones would make most of them 3-4 ms and cost a chain 2.7 times the pair's integration
        self._inv_h = 4.0 / scn.period

    def _sync(self, *agents: int) -> None:
        """Integrate the given wingmen up to now (a chain's robots lag until they are needed)."""
        if self._lazy:
            t, robot_t = self.t, self._robot_t
            for i in agents:
                if i > 0 and robot_t[i] < t:
                    dt = t - robot_t[i]
                    self.agents[i].advance(dt, 1 + int(dt * self._inv_h))
                    robot_t[i] = t

    @property
    def last_echo_time(self) -> float:
        """s the last ranging of wingman 1 took."""
        return self.echo_times[1]

    # -- outputs to the wingmen's hardware --------------------------------
    def truth(self, i: int = 1) -> tuple[float, float, float, float]:
        """Exact (r, u, a, off_axis) of link i (agent i-1 ahead of wingman i) now."""
        agents = self.agents
        if self._lazy:  # _sync(i - 1, i), inline: the chain's commonest call
            t, robot_t, inv_h = self.t, self._robot_t, self._inv_h
            if i > 1 and robot_t[i - 1] < t:
                dt = t - robot_t[i - 1]
                agents[i - 1].advance(dt, 1 + int(dt * inv_h))
                robot_t[i - 1] = t
            if robot_t[i] < t:
                dt = t - robot_t[i]
                agents[i].advance(dt, 1 + int(dt * inv_h))
                robot_t[i] = t
        return relative_truth(agents[i - 1], agents[i])

    def reseed(self, seed: int) -> None:
        """Fresh noise from this instant on: multilevel splitting's branch point.

        Every random generator of the plant (ultrasonic sensors, navigation
        and encoder noise, the leader's broadcast noise, every radio link)
        restarts from a child of ``SeedSequence([seed, 0x5B1])``, and the
        draws already fetched in blocks are dropped, so nothing drawn after
        this call repeats the stream it replaces. Everything that happened
        before stays as it was: a run replayed with the same seed up to here
        is in the same state, and its future is a new draw of the noise.
        """
        gens, seen = [], set()
        for g in ([s._rng for s in self.sensors] + [nav.rng for nav in self._nav] + [self.leader_radio._rng]
                  + [link.rng for links in self.channel.links.values() for _, link in links]):
            if g is not None and id(g) not in seen:
                seen.add(id(g))
                gens.append(g)
        for g, child in zip(gens, np.random.SeedSequence([int(seed), 0x5B1]).spawn(len(gens))):
            g.bit_generator.state = np.random.PCG64(child).state
        holder: Any
        for holder in (*self.sensors, *self._nav, self.leader_radio,
                       *(link for links in self.channel.links.values() for _, link in links)):
            holder.drop_drawn()

    def ping(self, i: int = 1, rel: tuple[float, float, float, float] | None = None) -> Echo:
        """Trigger wingman i's ultrasonic sensor now; the echo reflects at t + tof/2.

        With ``formation.crosstalk``, the predecessor's own ping, echoed by
        the agent ahead of it, reaches this ranger too (its path is the
        predecessor's range plus this wingman's distance to that agent): when
        it arrives inside this echo window before the true echo, the timer
        stops on it (an early, wrong echo). ``rel`` is :meth:`truth` ``(i)``
        if the caller has just taken it (the same state: it is not computed
        twice).
        """
        if self._lazy and rel is None:  # (truth() has just brought both up to now)
            self._sync(i - 1, i)
        r, u, _, off = relative_truth(self.agents[i - 1], self.agents[i]) if rel is None else rel
        sensor = self.sensors[i - 1]
        c = sensor.speed_of_sound
        r_bounce = r + u * r / c  # r + u * tof/2, tof = 2r/c
        echo = sensor.measure(r_bounce, off)
        if i >= 2 and self._crosstalk_on:
            echo = self._crosstalk(i, echo, sensor)
        self.echo_times[i] = sensor.echo_duration(echo)
        if i < self.n_wingmen:  # the follower may hear this ping's echo: its path is r + r(i-1, i+1)
            self._last_ping[i] = (self.t, r)
        return echo

    def _crosstalk(self, i: int, echo: Echo, sensor: UltrasonicSensor) -> Echo:
        t_p, r_p = self._last_ping[i - 1]  # the predecessor's last ping and its range to its own predecessor
        if not math.isfinite(t_p):
            return echo
        self._sync(i - 2)
        ahead, me = self.agents[i - 2], self.agents[i]
        dx, dy = ahead.x - me.x, ahead.y - me.y
        d = math.hypot(dx, dy)  # m, from the reflecting agent back to this ranger
        off = (math.atan2(dy, dx) - me.theta + math.pi) % (2.0 * math.pi) - math.pi
        half_cone, reach, timeout = self._xtalk_limits
        if abs(off) > half_cone or r_p + d > reach:
            return echo
        arrival = t_p + (r_p + d) / sensor.speed_of_sound - self.t  # s after this trigger
        window: Any = timeout if echo.ticks is None else echo.echo_time
        if not 0.0 < arrival < window:
            return echo
        self.crosstalk_echoes[i] += 1
        return Echo(ticks=max(1, round(arrival / echo.tick)), tick=echo.tick)

    def uart_bytes(self, t: float, i: int = 1) -> bytes:
        """Bytes wingman i's XBee has put on its UART by time t."""
        return self.channel.receive(t, i)

    # the noise is drawn as before (two normals, one, two: in read order from the wingman's own generator) and
    # combined with the same IEEE operations as before (normal * std, then truth + noise); the readings are now
    # Python floats where they were numpy float64 scalars (an array of normals times the std): the same values,
    # but every firmware operation on a numpy scalar cost several times a float's (a third of the firmware's
    # time in a run), and a HIL firmware always got plain floats from its decoded messages
    def encoders(self, i: int = 1) -> tuple[float, float]:
        """Measured left/right wheel speeds of wingman i, m/s."""
        n0, n1 = self._nav[i - 1].take(2)
        std = self._enc_std
        if self._lazy and self._robot_t[i] < self.t:
            self._sync(i)
        w = self.agents[i]
        return w.vl + n0 * std, w.vr + n1 * std

    def heading(self, i: int = 1) -> float:
        """Wingman i's heading sensor, rad."""
        if self._lazy and self._robot_t[i] < self.t:
            self._sync(i)
        return self.agents[i].theta + self._nav[i - 1].one() * self._heading_std

    def position(self, i: int = 1) -> tuple[float, float]:
        """Wingman i's own localization (GNSS-like), m."""
        n0, n1 = self._nav[i - 1].take(2)
        std = self._pos_std
        if self._lazy and self._robot_t[i] < self.t:
            self._sync(i)
        w = self.agents[i]
        return w.x + n0 * std, w.y + n1 * std

    # -- inputs from the wingmen ------------------------------------------
    def set_duty(self, duty_left: float, duty_right: float, i: int = 1) -> None:
        """Wingman i's motor duties through the L298N: wheel speed targets (the wheel lag does the rest)."""
        m = self.motor
        if self._lazy and self._robot_t[i] < self.t:
            self._sync(i)
        self.agents[i].command(m.steady_speed(duty_left), m.steady_speed(duty_right))

    def set_wheel_speeds(self, v_left: float, v_right: float) -> None:
        """Wheel speed targets directly (kinematic station keeper only)."""
        self.wingman.command(v_left, v_right)

    def broadcast(self, i: int, payload: bytes) -> None:
        """Wingman i's XBee sends ``payload`` now (a broadcast on the shared channel)."""
        self.channel.send(self.t, payload, i)

    # -- time -------------------------------------------------------------
    def leader_state(self) -> LeaderState:
        """The leader's true state as its flight computer knows it (the radio adds sensor noise)."""
        L, ap = self.leader, self.autopilot
        return LeaderState(t=self.t, x=L.x, y=L.y, heading=L.theta, speed=L.v,
                           accel_cmd=ap.accel_cmd, maneuver=ap.maneuver, seq=0)

    def advance(self, T: float) -> None:
        """Run the plant over T (s); the leader broadcasts at its radio rate."""
        t = self.t
        ap = self.autopilot
        ap.step(t, T)
        radio = self.leader_radio
        if t * radio.rate + _RATE_EPS >= radio._next_tick:  # radio.due(t), inline; leader_state()'s fields, no object
            L = self.leader
            radio.broadcast(t, t, L.x, L.y, L.theta, 0.5 * (L.vl + L.vr), ap.accel_cmd, ap.maneuver)
        if self._lazy:
            self.leader.advance(T, 1 + int(T * self._inv_h))
        else:
            for robot in self.agents:
                robot.advance(T)
        self.t = t + T
