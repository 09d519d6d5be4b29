"""The wingman flight computer: a cyclic executive running the paper's six steps.

Each cycle (period T):

1. trigger the ranger and wait for the echo -> z_k (or none);
2. read the XBee's UART -> the leader's state and intent (or none);
3. estimator predict + update -> X = [r, u, a];
4. collision logic -> FORMATION | EVADE | FAILSAFE | RECOVER;
5. autopilot -> (v, omega) -> left/right wheel speed targets;
6. inverse motor map -> L298N duty per wheel;
7. in a chain, a wingman with a follower broadcasts its own state and
   intent (its guard mode in the maneuver flag, its commanded acceleration),
   as the leader does: the follower's radio aids use it.

The compute of steps 2-6 is timed with the clock port; it must fit in what
the echo wait leaves of the period, and an overrun is counted, never hidden.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..acoustics import speed_of_sound
from ..config import Scenario
from ..control.autopilot import Autopilot
from ..control.mixing import mix
from ..estimation.registry import make_estimator
from ..guard import Event, Guard
from ..radio.link import WingmanRadio
from ..radio.payload import PayloadError, encode_fields
from ..radio.xbee import node_address
from ..types import Mode
from .aids import LeaderLag, LeaderZOH, exp_lag, own_accel_noise_excess, own_mean_accel, own_motion, radio_aids, radio_range, refer_to_trigger, speed_variance
from .ports import Clock, Motors, Navigation, RadioPort, RangeSensor

__all__ = ["WingmanFirmware", "CycleLog", "InLoopFilterError", "INTENT_CODES"]

# the maneuver flag of a wingman's broadcast: its guard mode (the leader's script uses 0..6)
INTENT_CODES = {Mode.FORMATION: 0, Mode.EVADE: 8, Mode.FAILSAFE: 9, Mode.RECOVER: 10}


class InLoopFilterError(ValueError):
    """A filter that cannot run in the loop (e.g. the non-causal reference)."""


@dataclass(frozen=True, slots=True)
class CycleLog:
    """What one cycle saw and decided (for the recorder)."""

    t: float  # s, cycle start
    z: float  # m, range referred to t (NaN = none)
    c: float  # m/s^2, known relative acceleration
    zu: float  # m/s, radio-aided relative speed (NaN = none)
    r_hat: float
    u_hat: float
    a_hat: float
    var_r: float
    var_u: float
    var_a: float
    mode: int
    v_cmd: float  # m/s
    omega_cmd: float  # rad/s
    duty_left: float
    duty_right: float
    radio_age: float  # s since the last leader frame (inf = never)
    echo_time: float  # s the ranging took
    compute: float  # s of compute in steps 2-6
    event: Event | None


class WingmanFirmware:
    """The flight computer over its ports.

    Parameters
    ----------
    scn : Scenario
        Its configuration (only the wingman's own sections are read:
        period, desired separation, robot, motor, sensor timer and air
        temperature, filter, guard, control).
    sensor, radio, motors, nav, clock
        The hardware ports.
    filter_name : str, optional
        Estimator row; default ``scn.filter.name``.
    guard_enabled : bool
        False for the unmitigated twin (formation keeping only).
    agent : int
        Its place in the chain: wingman i follows agent i-1 (0 = the
        leader), listens to that agent's XBee and, if a wingman follows it
        (i < ``formation.wingmen``), broadcasts its own state each cycle.
    t0 : float
        s, its first cycle's start on the formation's shared clock (the
        time base of every broadcast's stamp).
    """

    def __init__(self, scn: Scenario, sensor: RangeSensor, radio: RadioPort, motors: Motors,
                 nav: Navigation, clock: Clock, filter_name: str | None = None,
                 guard_enabled: bool = True, agent: int = 1, t0: float = 0.0) -> None:
        name = filter_name or scn.filter.name
        if name == "reference":
            raise InLoopFilterError("filter 'reference' is non-causal (an RTS smoother) and cannot run in the loop")
        self.filter = make_estimator(name, scn)
        self.filter_name = name
        self.sensor, self.radio_port, self.motors, self.nav, self.clock = sensor, radio, motors, nav, clock
        self.T = scn.period
        self.temp = scn.sensor.air_temperature  # degC the firmware assumes
        self.echo_timeout = scn.sensor.echo_timeout  # s, its own timer's limit
        self.robot = scn.robot
        self.motor = scn.motor
        self.aid_timeout = scn.filter.aid_timeout
        # filter.leader_accel = "lagged": the leader's commanded acceleration through its wheel lag
        mode = scn.filter.leader_accel
        self._lead = ((LeaderZOH(scn.robot.wheel_tau, scn.period, pre_step=scn.filter.zoh_pre_step) if mode == "zoh-turn"
                       else LeaderLag(scn.robot.wheel_tau, turn=mode == "lagged-turn")) if mode != "command" else None)
        self._split = scn.filter.input_split and mode == "zoh-turn"
        # filter.own_accel = "period-mean": once the wheel targets are set, the filter's held c gets the own mean
        # acceleration over the coming period under them (aids.own_mean_accel); a-hat keeps the one at the trigger
        self._own_mean = scn.filter.own_accel == "period-mean"
        self._own_args: Any = None
        # filter.range_own_input: a range-only row with the own acceleration as its input gets the own term only (the
        # leader's broadcast is not its input); with own_accel = "period-mean", held as for the radio rows
        self._range_own = (scn.filter.range_own_input and getattr(self.filter, "use_input", False)
                           and not getattr(self.filter, "use_speed", False))
        self._fuses_speed = getattr(self.filter, "use_speed", False)  # u-hat takes the radio's relative speed
        # filter.own_input_noise: the own term's encoder noise over the echo wait, beyond the open-loop streams' (the
        # calibration's) level, goes into the c the filter holds over the coming period (aids.own_accel_noise_excess)
        self._own_noise = scn.filter.own_input_noise and getattr(self.filter, "use_input", False)
        self._enc_var = 0.5 * scn.robot.encoder_noise_std ** 2  # (m/s)^2, the mean of the two wheels' readings
        # filter.own_output_noise: the same reading's error in c_out (a-hat's input) and in the speed aid, for the
        # estimate's covariance (kf.KalmanFilter._output_cov)
        self._out_noise = scn.filter.own_output_noise != "none" and getattr(self.filter, "use_input", False)
        self._out_aa = scn.filter.own_output_noise == "full"
        # filter.speed_var_model = "bearing": the speed's variance grows with the transverse relative speed
        self._bearing = scn.filter.speed_var_model == "bearing"
        self._speed_var = scn.filter.speed_var
        self._pos_var = scn.radio.position_noise_std ** 2 + scn.robot.position_noise_std ** 2  # m^2
        # what an echo timeout says: nothing within this range in the cone
        self.reach = 0.5 * speed_of_sound(self.temp) * self.echo_timeout  # m
        self._half_c = 0.5 * speed_of_sound(self.temp)  # m/s, half the speed of sound it assumes
        self.guard = Guard(scn.guard, enabled=guard_enabled, evade_decel=scn.control.evade_decel,
                           reach=self.reach, recover=scn.control.recover_closing > 0.0)
        self.autopilot = Autopilot(scn.control, scn.robot, scn.desired_separation, scn.period,
                                   v0=scn.leader.cruise_speed, fresh=scn.filter.aid_timeout)
        self.timeouts = 0  # pings in a row without an echo for the filter (timed out, or refused)
        # the track is lost (as the guard has it): no accepted echo for range_timeout, or var_r above var_bound
        self.range_timeout, self.var_bound = scn.guard.range_timeout, scn.guard.var_bound
        self._reacq_z: Any = None  # m, the previous echo while the track is lost
        self.reacquisitions = 0  # tracks restarted on two agreeing echoes after being lost
        self.agent, self.t_start = agent, t0
        self.radio = WingmanRadio(leader64=node_address(agent - 1))
        self.broadcasts = agent < scn.formation.wingmen
        self.tx_seq = 0  # own broadcasts, mod 2**16
        self.tx_refused = 0  # own states that did not fit the payload (never sent)
        # a predecessor that pings too (a wingman) can be heard: its ping echoed by the agent ahead of it
        # arrives at the same phase every cycle, so the gate and the two-echo start cannot tell it from a
        # true echo; an echo that disagrees with the radio range (two position fixes) is refused instead
        self.check_crosstalk = agent >= 2
        self._xtalk_tol = 4.0 * math.sqrt(scn.filter_r + 2.0 * scn.robot.position_noise_std ** 2) + 1.0  # m
        self.echoes_refused = 0
        # and its executive keeps a phase after the predecessor's (locked on the broadcast stamps, which are
        # the predecessor's ping time plus its echo wait, ~2 D / c) at which that echo (path ~3 D) lands
        # between its own true echo (2 D) and the end of its period: in the middle of that window
        c = speed_of_sound(self.temp)
        D = scn.desired_separation
        self._pred_wait = 2.0 * D / c  # s
        self._phase_lag = (3.0 * D / c - 0.5 * (2.0 * D / c + self.T)) % self.T  # s after the predecessor's ping
        self._phase_tol = 0.005  # s, locked closer than this
        # and it predicts where that echo lands: the predecessor's broadcast is stamped when its own echo came
        # back (its ping plus ~2 r_p / c); the same sound, going on past it, reaches this ranger r / c later, so
        # it arrives (stamp + r / c - t) mod T after this wingman's trigger, with r its radio range (the r_p
        # terms cancel). An echo that matches that arrival better than it matches the radio range, while the
        # arrival is clearly earlier than the true echo, is the predecessor's ping: refused (``echoes_masked``).
        # The prediction's error is the predecessor's echo noise (its stamp) and half the radio range's.
        self._c = c  # m/s
        var_rho = 2.0 * scn.robot.position_noise_std ** 2  # m^2, radio range (two position fixes)
        self._xtalk_var_x = scn.filter_r + 0.25 * var_rho  # m^2, echo about the predicted cross-talk range
        self._xtalk_var_t = scn.filter_r + var_rho  # m^2, true echo about the radio range
        self._xtalk_early = 2.0 * math.sqrt(self._xtalk_var_t)  # m, a cross-talk echo earlier than this misleads
        self._xtalk_start_tol = 3.0 * math.sqrt(self._xtalk_var_t)  # m, a starting echo about the radio range
        self.echoes_masked = 0
        self.predict_crosstalk = self.check_crosstalk  # the prediction and the start-up rules below (a switch for
        # benchmarks/convoy_crosstalk.py's side by side)
        # the predecessor's phase is read from a stamp of its last cycle only (it may have re-phased since an
        # older one: at most one period and a half old, an echo wait past its period included)
        self._xtalk_stamp_age = 1.5 * self.T  # s
        self._delay = 0.0  # s the current cycle is stretched by
        self._last_rephase = -math.inf  # s
        self.rephases = 0
        self.leader: Any = None
        self.k = 0  # cycle counter
        self.last_range_t = 0.0  # s; boot counts as the last news, so start-up is not a failsafe
        self.cmd = (scn.leader.cruise_speed, scn.leader.cruise_speed)  # last wheel speed targets
        self._v_cmd_prev = scn.leader.cruise_speed  # m/s, last speed command (for the broadcast accel)
        self.deadline_overruns = 0
        self.radio_refused = 0  # leader states whose time stamp does not fit the clock
        self._boot_z: Any = None  # m, the previous echo while the filter waits to start
        self._boot_tol = 4.0 * math.sqrt(scn.filter_r) + 0.5  # m, ~2.8 sigma of a difference of two echoes
        self._need_cov = scn.guard.trigger == "probabilistic"  # only that trigger reads the full covariance
        # read every cycle: plain attributes (the robot's wheel lag, acceleration and speed limits, wheel base)
        r = scn.robot
        self._tau, self._a_max, self._wheel_base, self._v_max = r.wheel_tau, r.max_wheel_accel, r.wheel_base, \
            r.max_wheel_speed
        self._censor = getattr(self.filter, "censor_reach", None) is not None  # filter.censor: Tobit on timeouts

    def _cov(self) -> tuple[float, ...]:
        """The estimate's covariance as P00 P01 P02 P11 P12 P22 (the KF family keeps it so)."""
        P = getattr(self.filter, "P", None)
        if isinstance(P, list) and len(P) == 6:
            return tuple(P) if getattr(self.filter, "out_cov", None) is None else tuple(self.filter.output_P())
        C = self.filter.covariance()
        return (C[0][0], C[0][1], C[0][2], C[1][1], C[1][2], C[2][2])

    def cycle(self) -> CycleLog:
        """Run one period of the cyclic executive."""
        return CycleLog(*self.cycle_values())

    def cycle_values(self) -> tuple:
        """:meth:`cycle`, answering the :class:`CycleLog`'s fields as a tuple, in its order (no object per cycle)."""
        t = self.t_start + self.k * self.T
        self.k += 1
        # 1. trigger and read the range (blocks for the echo)
        echo = self.sensor.ping()
        tof: float = echo.echo_time if echo.ticks is not None else self.echo_timeout  # type: ignore[assignment]
        t0 = self.clock.perf()
        # range_from_echo(echo, self.temp): 0.5 c(T) (n dt), with 0.5 c(T) computed once (the same value)
        z = None if echo.ticks is None else self._half_c * (echo.ticks * echo.tick)
        # 2. radio frames
        for msg in self.radio.feed(self.radio_port.read()):
            # newest first, and never from the future (a corrupted stamp must not hold the link)
            if msg.t <= t + self.T and (self.leader is None or msg.t > self.leader.t):
                self.leader = msg
                if self._lead is not None:
                    self._lead.observe(msg.t, msg.accel_cmd, msg.heading)
            else:
                self.radio_refused += 1
        leader = self.leader
        age = t - leader.t if leader is not None else math.inf
        # 3. estimator, with what the radio and own odometry add
        vl, vr = self.motors.encoders()
        heading = self.nav.heading()
        x, y = self.nav.position()
        if self.check_crosstalk and leader is not None and age <= self.aid_timeout and t - self._last_rephase >= 1.0:
            d = (leader.t - self._pred_wait + self._phase_lag - t) % self.T  # s to the locked phase
            if self._phase_tol < d < self.T - self._phase_tol:
                self._delay, self.t_start, self._last_rephase = d, self.t_start + d, t
                self.rephases += 1
        # while recovering, the radio range is the better estimate: an echo that disagrees with it (an outlier
        # the filter's wide open gate would take) is refused the same way
        check = self.check_crosstalk or self.guard.mode == Mode.RECOVER
        masked = False  # this ping's echo was the predecessor's ping (it says nothing about the range)
        f = self.filter
        # a track (re)started on an echo holds on to it: while starting or re-acquiring, the echoes that start
        # it must agree with the radio range at 3 sigma (a cross-talk echo whose prediction failed, because the
        # predecessor's own echo, and so its stamp, was early, is caught here when it is more than ~3.7 m early)
        starting = self.predict_crosstalk and (not f.initialized or t - self.last_range_t > self.range_timeout + 1e-6
                                             or f.variances[0] > self.var_bound)
        if z is not None and check and leader is not None and age <= self.aid_timeout:
            rho = radio_range(leader, age, x, y)
            if abs(z - rho) > (self._xtalk_start_tol if starting else self._xtalk_tol):
                z = None
                self.echoes_refused += 1
            elif self.predict_crosstalk and age <= self._xtalk_stamp_age and (
                    self._masked(z, rho, leader.t, t) or (starting and self._xtalk_range(rho, leader.t, t)
                                                          < rho - self._xtalk_early)):
                # the echo is the predecessor's ping; or the track is starting while that ping is predicted to
                # come first: a start waits for the phase lock (the prediction itself may be wrong, by the
                # predecessor's own echo noise or an early echo of its own, and a start on a wrong echo holds)
                z, masked = None, True
                self.echoes_masked += 1
        if (z is not None and self.predict_crosstalk and not self.filter.initialized
                and (leader is None or age > self._xtalk_stamp_age)):
            # no broadcast from the predecessor's last cycle: nothing tells its echoed ping from a true echo
            # (its phase may have moved since an older one), and a track started on it holds (the same wrong
            # echo every cycle); start only with a fresh stamp
            z = None
        r_prev = f.estimate[0] if f.initialized else math.nan
        # own speed and acceleration referred from the read (after the echo wait) to the trigger t
        cmd_l, cmd_r = self.cmd
        v_own, a_own = own_motion(0.5 * (vl + vr), 0.5 * (cmd_l + cmd_r), tof, self._tau, self._a_max)
        r_aid = r_prev if r_prev == r_prev else (z or 0.0)
        if self._range_own:  # the own term only: c = -a_W, as radio_aids gives with no leader message
            c, zu, c_out = -a_own, None, None
            if self._own_mean:
                c_out = c  # a-hat with the own acceleration at the trigger; the held c is replaced after the command
                self._own_args = (None, math.inf, v_own, r_aid, None)
        elif self._lead is None and not self._bearing and not self._own_mean:  # the shipped aids
            c, zu = radio_aids(leader, age, heading, x, y, v_own, a_own, r_aid, self.aid_timeout)
            c_out = None
        else:
            c, zu, c_out = self._calibrated_aids(leader, age, heading, x, y, v_own, a_own, r_aid)
        lost = f.initialized and (t - self.last_range_t > self.range_timeout + 1e-6
                                  or f.variances[0] > self.var_bound)
        if not lost:
            self._reacq_z = None
        else:
            # the track is lost (no accepted echo for range_timeout, or var_r > var_bound): meanwhile the
            # estimate drifted, and its variance may not say how far (the gate then refuses the true echoes);
            # re-acquire as at start-up, on two echoes in a row that agree (and with the radio range, if
            # fresh), and restart the filter
            prev, self._reacq_z = self._reacq_z, z
            if z is not None and prev is not None and abs(z - prev) <= self._boot_tol:
                kept = {k: getattr(f, k) for k in ("rejects", "rejects_speed") if hasattr(f, k)}
                f.reset()
                for k, v in kept.items():
                    setattr(f, k, v)  # the run's counters survive the restart
                self.reacquisitions += 1
                self._boot_z = prev  # the start-up rule below takes z: it agrees with the echo before
            else:
                z = None
        if z is not None and f.initialized:
            u_prev = f.estimate[1]  # the estimate, not this cycle's raw radio speed (which may be wild)
            z = refer_to_trigger(z, tof, u_prev)
        elif z is not None:
            # start-up: a filter initialized on one spurious echo (1% of them) once made the guard
            # evade at t = 0 and lose the formation; start only on two echoes that agree
            prev, self._boot_z = self._boot_z, z
            if prev is None or abs(z - prev) > self._boot_tol:
                z = None
        # pings in a row that gave the filter nothing: timed out, or an echo refused above (disagreeing with
        # the radio range while recovering, or the first of two while re-acquiring a lost track); a masked
        # ping (the predecessor's echo stopped the timer) says nothing about what is within reach: it neither
        # counts nor resets
        if not masked:
            self.timeouts = self.timeouts + 1 if z is None else 0
        if self._out_noise:
            # v_t = cmd + (v_read - cmd) E and a_own = -(v_read - cmd) E / tau (own_motion): an encoder error n
            # is -E n in zu and +E n / tau in c_out (cos of the own heading off the line of sight taken as 1)
            E = exp_lag(tof / self._tau)
            g = E / self._tau
            f.out_noise = (self._enc_var * g * g, -self._enc_var * E * g, self._out_aa)
        if self._censor:  # filter.censor: a timeout is "beyond reach"
            f.step(z, c, zu, timeout=echo.ticks is None and not lost,  # none on a lost track: r-hat is coasting
                   **({} if c_out is None else {"c_out": c_out}))
        elif c_out is not None:
            f.step(z, c, zu, c_out=c_out)
        else:
            f.step(z, c, zu)
        if z is not None and not getattr(f, "rejected", False):
            self.last_range_t = t
        r, u, a = f.estimate if f.initialized else (math.nan, math.nan, math.nan)
        var_r, var_u, var_a = f.variances if f.initialized else (math.inf, math.inf, math.inf)
        # 4. collision logic
        ap = self.autopilot
        radio_age = age if leader is not None else t  # since boot when nothing was heard yet
        cov = self._cov() if f.initialized and self._need_cov else None
        v_own = 0.5 * (vl + vr)
        radio_r = radio_range(leader, age, x, y) if leader is not None and age <= self.aid_timeout else math.nan
        radio_u = math.nan
        if radio_r == radio_r and not self._fuses_speed:  # a range-only row: the guard's u while the track is lost
            zu_now = zu if zu is not None else radio_aids(leader, age, heading, x, y, v_own, a_own, r_aid,
                                                           self.aid_timeout)[1]
            if zu_now is not None:
                radio_u = zu_now
        event = self.guard.update(t, r, u, a, var_r, t - self.last_range_t, radio_age, cov, v_own, radio_r,
                                  self.timeouts, radio_u)
        mode = self.guard.mode
        # 5. wheel speed targets
        v, w = ap.command(mode, event is not None, r, u, leader, age, x, y, heading, radio_r,
                          math.nan if zu is None else zu)
        v_l, v_r, d_l, d_r = mix(v, w, self._wheel_base, self._v_max, self.motor)
        # 6. motor duty
        self.motors.set_duty(d_l, d_r)
        self.cmd = (v_l, v_r)
        if self._own_mean and f.initialized and getattr(f, "use_input", False):
            # the c the filter holds over the coming period, with the own mean acceleration under the new targets
            leader_, age_, v_t, r_aid_, lead_ = self._own_args
            a_mean = own_mean_accel(v_t, v_own, 0.5 * (v_l + v_r), tof, self.T, self._tau, self._a_max)
            f.c = radio_aids(leader_, age_, heading, x, y, v_t, a_mean, r_aid_, self.aid_timeout, lead_)[0]
        if self._own_noise:
            f.own_input_var = own_accel_noise_excess(self._enc_var, tof, self.T, self._tau, self._own_mean)
        if self.broadcasts:  # 7. own state and intent for the follower
            self._broadcast(t + tof, x, y, heading, v_own, v, mode)
        compute = self.clock.perf() - t0
        if tof + compute > self.T:
            self.deadline_overruns += 1
        nan = math.nan
        return (t, nan if z is None else z, c, nan if zu is None else zu, r, u, a, var_r, var_u, var_a,
                int(mode), v, w, d_l, d_r, age, tof, compute, event)

    def _calibrated_aids(self, leader, age, heading, x, y, v_own, a_own, r_aid):
        """radio_aids with the calibration keys (filter.leader_accel, input_split, speed_var_model): (c, zu, c_out)."""
        f = self.filter
        lead = None if (self._lead is None or leader is None) else self._lead.at(age)
        c_out = None
        if lead is not None and len(lead) == 4:  # LeaderZOH: (a now, dv, w, mean a over the period)
            lead, lead_mean = lead[:3], (lead[3], lead[1], lead[2])
            if self._split:
                c_out = radio_aids(leader, age, heading, x, y, v_own, a_own, r_aid, self.aid_timeout, lead)[0]
                lead = lead_mean
        if self._bearing:
            c, zu, vt = radio_aids(leader, age, heading, x, y, v_own, a_own, r_aid, self.aid_timeout, lead, True)
            if hasattr(f, "R_u"):
                f.R_u = speed_variance(self._speed_var, self._pos_var, vt, r_aid)
        else:
            c, zu = radio_aids(leader, age, heading, x, y, v_own, a_own, r_aid, self.aid_timeout, lead)
        if self._own_mean:
            if c_out is None:
                c_out = c  # a-hat with the own acceleration at the trigger; the held c is replaced after the command
            self._own_args = (leader, age, v_own, r_aid, lead)
        return c, zu, c_out

    def _xtalk_range(self, rho: float, stamp: float, t: float) -> float:
        """m, the range the predecessor's echoed ping reads as on a trigger at ``t`` (see :meth:`_masked`)."""
        return 0.5 * self._c * ((stamp + rho / self._c - t) % self.T)

    def _masked(self, z: float, rho: float, stamp: float, t: float) -> bool:
        """True if echo ``z`` (m, raw) is the predecessor's ping echoed by the agent ahead of it.

        Its predicted range is c/2 ((stamp + rho / c - t) mod T) (``rho``: the radio range, m; ``stamp``:
        the predecessor's newest broadcast, stamped when its own echo came back; ``t``: this trigger). It is
        refused when that lies clearly before the radio range (a cross-talk echo close to the true one is
        nearly right and is kept) and ``z`` is nearer to it than to the radio range in standard deviations.
        """
        z_x = self._xtalk_range(rho, stamp, t)
        if z_x > rho - self._xtalk_early:
            return False
        dx, dt = z - z_x, z - rho
        return dx * dx / self._xtalk_var_x < dt * dt / self._xtalk_var_t

    def take_delay(self) -> float:
        """s the executive stretches the cycle just run (re-phasing), once; 0 when none."""
        d, self._delay = self._delay, 0.0
        return d

    def _broadcast(self, t: float, x: float, y: float, heading: float, speed: float, v_cmd: float,
                   mode: Mode) -> None:
        """Broadcast own state: position fix, heading, odometry speed, commanded acceleration, intent."""
        accel = (v_cmd - self._v_cmd_prev) / self.T
        self._v_cmd_prev = v_cmd
        try:  # encode_payload(LeaderState(...)) of these fields, without the object (the same bytes and errors)
            payload = encode_fields(t, x, y, heading, speed, accel, INTENT_CODES[mode], self.tx_seq)
        except PayloadError:
            self.tx_refused += 1  # e.g. a NaN fix: never put a state on the air that cannot be decoded
            return
        self.tx_seq = (self.tx_seq + 1) % 65536
        self.radio_port.broadcast(payload)
