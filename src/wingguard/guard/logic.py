"""The anti-collision logic: FORMATION / EVADE / FAILSAFE, pure and per cycle.

The paper's rule, with DESIGN.md section 5's additions:

* FORMATION -> EVADE when the estimated range reaches the warning
  threshold, r_hat <= r_warn (``threshold`` trigger), or when the range
  predicted over a horizon does (``predictive`` trigger,
  r_hat + u_hat h + min(a_hat, 0) h^2 / 2 - k sigma_r <= r_warn), or
  (``probabilistic`` trigger, docs/alerting.md) when the probability that
  the true range falls below r_safe before the wingman, braking now, has
  stopped reaches ``p_alert``: a Gaussian tail of the predicted minimum
  range, with the estimate's covariance carried to the time of that
  minimum and inflated by the radio aid's age. It never looks at r_warn.
* EVADE -> FORMATION only after ``min_dwell`` in EVADE, with
  r_hat > r_warn + ``release_margin`` (hysteresis) and u_hat >=
  ``release_rate`` (opening: the paper's "positive relative velocity").
* FAILSAFE (slow down) when not evading and the range sensor has been
  silent for ``range_timeout``, the range variance exceeds ``var_bound``,
  or the radio has been silent for ``radio_timeout``; it clears when the
  cause does. EVADE always wins over FAILSAFE.
* RECOVER (docs/outage.md) when the range is lost (no range for
  ``range_timeout``, or its variance above ``var_bound``) but the radio is
  fresh and gives a radio range (the distance between the predecessor's
  broadcast position and the own fix): the autopilot closes in slowly on
  that range until echoes return (RECOVER -> FORMATION), never closer than
  the desired separation; RECOVER -> EVADE when the radio range, carried
  over ``horizon`` at the closing rate u_hat (radio-aided), reaches
  r_warn (r_hat is not used while the track is lost: nothing measured it;
  the same rule applies in any mode then, and EVADE is released on the
  radio range too; a row whose u_hat does not take the radio's speed
  passes it as ``radio_u``, which stands in for its coasted u_hat then);
  RECOVER -> FAILSAFE when the radio goes silent too (then the
  wingman holds: slows to the failsafe speed, heading held).
* An echo timeout is information: the leader is beyond the ranger's reach
  or not in its cone. Outside FORMATION or with the track lost, after
  ``CENSOR_PINGS`` pings in a row without an echo the firmware takes
  (timed out, or an unconfirmed echo it refused: one that disagrees with the
  radio range while recovering, or the first of two while re-acquiring a
  lost track) the triggers see max(r_hat, reach): a predicted range that
  drifted below the reach while nothing confirmed answers inside it is not
  evaded from.

Every transition is returned as an :class:`Event` with time, r_hat, u_hat
and the reason, for the run's event log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

from ..config import GuardConfig
from ..types import Mode

__all__ = ["Guard", "Event", "stopping_minimum", "breach_probability"]

# Cycle times are k*T in binary floating point: 2.3 - 1.3 is 0.9999999999999998, so a 1 s dwell
# would end a cycle late at some start cycles. Durations compare with this slack (well under T).
TIME_EPS = 1e-6  # s
# pings in a row without an echo the firmware takes that say "nothing confirmed within reach in the cone" (a
# dropout is 2% of pings: three in a row with the leader in reach and in the cone is 8e-6); outside FORMATION
# or with the track lost the triggers then see r >= reach
CENSOR_PINGS = 3


def stopping_minimum(r: float, u: float, a: float, v_own: float, decel: float,
                     latency: float) -> tuple[float, float, float]:
    """Smallest range if the wingman starts braking now, and when.

    The wingman holds its speed ``v_own`` for ``latency`` s, then brakes at
    ``decel`` to a stop; the leader, at speed ``v_own + u`` (>= 0), keeps
    the estimated relative acceleration ``a`` until it stops. After the
    wingman has stopped the range cannot shrink (the leader never
    reverses), so the minimum is over [0, latency + v_own / decel]; on each
    of the at most three pieces between the breakpoints the range rate is
    linear, so the minimum is an end point or the piece's stationary point.

    Returns
    -------
    (r_min, t_min, t_lead) : tuple of float
        The minimum range (m), its time (s), and min(t_min, leader's stop
        time), the time over which u and a act on r_min: dr_min/du = t_lead
        and dr_min/da = t_lead^2 / 2 (envelope theorem), which is what
        carries the covariance to the minimum.
    """
    v_l = v_own + u
    if v_l < 0.0:
        v_l = 0.0
    t_l = -v_l / a if a < 0.0 else math.inf  # leader stops
    t_w = latency + v_own / decel  # wingman stops
    r_min, t_min = r, 0.0
    t0, rr, rate = 0.0, r, v_l - v_own
    for t1 in sorted((latency, t_l, t_w)):
        if t1 > t_w:
            t1 = t_w
        if t1 <= t0:
            continue
        slope = (a if t0 < t_l else 0.0) + (decel if t0 >= latency else 0.0)  # d(rate)/dt on this piece
        dt = t1 - t0
        if rate < 0.0 < slope and -rate / slope < dt:
            ts = -rate / slope
            rs = rr - rate * rate / (2.0 * slope)
            if rs < r_min:
                r_min, t_min = rs, t0 + ts
        rr += rate * dt + 0.5 * slope * dt * dt
        rate += slope * dt
        if rr < r_min:
            r_min, t_min = rr, t1
        t0 = t1
    return r_min, t_min, min(t_min, t_l)


def breach_probability(r_min: float, sigma: float, r_safe: float) -> float:
    """P(true minimum < r_safe) for a Gaussian minimum N(r_min, sigma^2)."""
    if sigma <= 0.0:
        return 1.0 if r_min < r_safe else 0.0
    return 0.5 * math.erfc((r_min - r_safe) / (math.sqrt(2.0) * sigma))


@dataclass(frozen=True, slots=True)
class Event:
    """A mode transition or a failsafe cause appearing/clearing."""

    t: float  # s
    r_hat: float  # m
    u_hat: float  # m/s
    old: Mode
    new: Mode
    reason: str

    def line(self) -> str:
        """One line of the event log."""
        return (f"t={self.t:7.2f} s  r_hat={self.r_hat:6.2f} m  u_hat={self.u_hat:+5.2f} m/s  "
                f"{self.old.name} -> {self.new.name}  ({self.reason})")


class Guard:
    """Per-cycle collision logic.

    Parameters
    ----------
    cfg : GuardConfig
        Thresholds (m), dwell (s), release rate (m/s), failsafe timeouts (s)
        and variance bound (m^2), trigger type and its horizon (s).
    enabled : bool
        False runs formation keeping only (the unmitigated twin); failsafes
        still apply so the comparison isolates the evasion logic.
    evade_decel : float, optional
        The evasion's braking authority (control.evade_decel), m/s^2; the
        probabilistic trigger counts on ``stop_share`` of it and, without
        it, falls back to r_hat <= r_warn.
    reach : float, optional
        The ranger's reach (its echo timeout as a range), m: what an echo
        timeout says (module docstring). inf: timeouts say nothing.
    recover : bool
        Enter RECOVER when the range is lost and a radio range is there
        (False: FAILSAFE holds, as before).
    """

    def __init__(self, cfg: GuardConfig, enabled: bool = True, evade_decel: float | None = None,
                 reach: float = math.inf, recover: bool = True) -> None:
        self.cfg = cfg
        self.enabled = enabled
        self.reach = reach  # m, farthest range the ranger reports (its echo timeout); inf = no censoring
        self.recover = recover  # RECOVER on the radio range (control.recover_closing > 0)
        self.stop_decel: Any = None if evade_decel is None else cfg.stop_share * evade_decel  # m/s^2
        self.mode = Mode.FORMATION
        self.entered = 0.0  # s, time the current mode was entered
        self.cause = ""  # current failsafe cause, "" if none
        # p >= p_alert  <=>  r_min <= r_safe + z sigma: the decision needs no erfc (the 8051 keeps z)
        self.z_alert = NormalDist().inv_cdf(1.0 - cfg.p_alert)
        self.last_p = math.nan  # probabilistic trigger: the breach probability at its last alert (for logs)
        self.t_first: Any = None  # time of the first estimate
        # the probabilistic rule waits until the track has had echoes for track_settle: the time since the first
        # estimate counts only over cycles in which an echo was taken (a track whose echoes were masked or lost
        # since it started still rests on its first one or two, with the start-up covariance)
        self.settled = 0.0  # s of track with echoes
        self._t_prev: Any = None  # s, the previous cycle with an estimate

    def _probabilistic(self, r: float, u: float, a: float, cov, v_own: float, radio_age: float) -> str:
        """Alert reason, or "", from the breach probability over the stopping manoeuvre."""
        c = self.cfg
        r_min, t_min, te = stopping_minimum(r, u, a, v_own, self.stop_decel, c.stop_latency)
        p00, p01, p02, p11, p12, p22 = cov
        A = float(radio_age)
        if A > 0.0 and c.age_q > 0.0:
            if A > c.radio_timeout:  # beyond it the failsafe governs; do not let the inflation run away
                A = c.radio_timeout
            q = c.age_q
            p11 += q * A * A * A / 3.0
            p12 += q * A * A / 2.0
            p22 += q * A
        var = (p00 + 2.0 * te * p01 + te * te * (p02 + p11) + te * te * te * p12 + 0.25 * te * te * te * te * p22
               + c.sigma_model * c.sigma_model)
        sigma = math.sqrt(var) if var > 0.0 else 0.0
        if r_min - self.z_alert * sigma <= c.r_safe:
            p = breach_probability(r_min, sigma, c.r_safe)
            self.last_p = p
            return (f"P(r < r_safe) {p:.1e} >= {c.p_alert:g}: r_min {r_min:.2f} m in {t_min:.1f} s, "
                    f"sigma {sigma:.2f} m")
        return ""

    def _trigger(self, t, r: float, u: float, a: float, var_r: float, cov=None, v_own: float = math.nan,
                 radio_age: float = 0.0, radio_r: float = math.nan, censored: bool = False,
                 by_radio: bool = False) -> str:
        c = self.cfg
        if by_radio:
            # r_hat has no range behind it: the radio range and the radio-aided rate decide, over the horizon
            # (the recovery may close at up to the wheels' limit when the leader brakes)
            r_pred = radio_r + (u if u < 0.0 else 0.0) * c.horizon
            if r_pred <= c.r_warn:
                return (f"closing on radio range {radio_r:.2f} m: {r_pred:.2f} m in {c.horizon:g} s "
                        f"<= r_warn {c.r_warn:g} m")
            return ""
        if censored and r < self.reach:
            r = self.reach  # nothing answered inside the reach: the range is at least that (or not in the cone)
        if (c.trigger == "probabilistic" and cov is not None and self.stop_decel is not None
                and u == u and a == a and v_own == v_own):
            # a track is confirmed before it alerts (the filter's start-up covariance is its prior, not news,
            # and the first estimate may rest on one spurious echo): until then only r_hat <= r_safe alerts
            if self.settled >= c.track_settle - TIME_EPS:
                return self._probabilistic(r, u, a, cov, v_own, radio_age)
            return f"r_hat <= r_safe {c.r_safe:g} m (track settling)" if r <= c.r_safe else ""
        # threshold, predictive, and the probabilistic rule's fallback without a
        # rate estimate, covariance, own speed or braking authority (the raw row; callers that pass only var_r)
        if r <= c.r_warn:
            return f"r_hat <= r_warn {c.r_warn:g} m"
        if c.trigger == "predictive":
            h = c.horizon
            r_pred = r + u * h + 0.5 * min(a, 0.0) * h * h - c.sigma_k * math.sqrt(max(var_r, 0.0))
            if r_pred <= c.r_warn:
                return f"predicted r {r_pred:.2f} m in {h:g} s <= r_warn {c.r_warn:g} m"
        return ""

    def _failsafe_cause(self, var_r: float, range_age: float, radio_age: float) -> str:
        c = self.cfg
        if range_age > c.range_timeout + TIME_EPS:
            return f"no range for {range_age:.1f} s"
        if var_r > c.var_bound:
            return f"range variance {var_r:.2f} m^2 > {c.var_bound:g}"
        if radio_age > c.radio_timeout + TIME_EPS:
            return f"no radio for {radio_age:.1f} s"
        return ""

    def update(self, t: float, r: float, u: float, a: float, var_r: float,
               range_age: float, radio_age: float, cov=None, v_own: float = math.nan,
               radio_r: float = math.nan, timeouts: int = 0, radio_u: float = math.nan) -> Event | None:
        """Advance one cycle; returns the transition made, if any.

        Parameters
        ----------
        t : float
            Now, s.
        r, u, a : float
            Estimated range (m), range rate (m/s, negative = closing), its rate (m/s^2).
        var_r : float
            Variance of the range estimate, m^2.
        range_age, radio_age : float
            Time since the last accepted range measurement / radio frame, s.
        cov : sequence of 6 floats, optional
            Covariance of (r, u, a): P00 P01 P02 P11 P12 P22 (probabilistic trigger).
        v_own : float, optional
            The wingman's own speed from odometry, m/s (probabilistic trigger).
            Without ``cov``, ``v_own`` or a rate estimate the probabilistic
            trigger falls back to r_hat <= r_warn.
        radio_r : float, optional
            Range from the predecessor's fresh radio position fix and the own
            fix, m (NaN: none fresh): what RECOVER closes in on.
        timeouts : int
            Pings in a row, this cycle's included, that gave the filter no echo
            (timed out, or refused by the firmware as unconfirmed).
        radio_u : float, optional
            The radio's relative speed, m/s, given by a caller whose u_hat
            does not take it (a range-only row; NaN: none). While the track
            is lost and the radio range is fresh it replaces u: u_hat is a
            coast with nothing behind it then, and a held closing rate would
            keep EVADE from releasing on the radio range.
        """
        c = self.cfg
        mode = self.mode
        if (radio_u == radio_u and r == r and radio_r == radio_r
                and (range_age > c.range_timeout + TIME_EPS or var_r > c.var_bound)):
            u = radio_u
        if r == r:
            if self.t_first is None:
                self.t_first = t
            elif c.trigger == "probabilistic":
                dt = t - self._t_prev
                if range_age < dt:  # an echo was taken since the previous cycle (exact: both are t - an earlier t)
                    self.settled += dt
            self._t_prev = t
        if r != r:  # no estimate yet: nothing to evade from; not safe either once the ranger stays silent
            if mode == Mode.FAILSAFE or range_age <= c.range_timeout + TIME_EPS:
                return None
            new, reason = Mode.FAILSAFE, f"no range estimate for {range_age:.1f} s"
            self.cause = reason
        elif mode == Mode.EVADE:
            # without a rate estimate (the raw row) the release rests on r alone
            r_rel = c.r_warn + c.release_margin
            # the track lost (nothing measured r_hat for range_timeout): a fresh radio range decides instead
            by_radio = radio_r == radio_r and range_age > c.range_timeout + TIME_EPS
            rr = radio_r if by_radio else r
            if not (t - self.entered >= c.min_dwell - TIME_EPS and rr > r_rel and (u != u or u >= c.release_rate)):
                return None
            new, reason = Mode.FORMATION, (f"radio range {rr:.1f} m > {r_rel:g} m and u_hat >= {c.release_rate:g} m/s"
                                           if by_radio else f"r_hat > {r_rel:g} m and u_hat >= {c.release_rate:g} m/s")
        else:
            lost = range_age > c.range_timeout + TIME_EPS or var_r > c.var_bound  # the track is lost
            censored = timeouts >= CENSOR_PINGS and (lost or mode != Mode.FORMATION)
            by_radio = lost and radio_r == radio_r
            trig = (self._trigger(t, r, u, a, var_r, cov, v_own, radio_age, radio_r, censored, by_radio)
                    if self.enabled else "")
            cause = "" if trig else self._failsafe_cause(var_r, range_age, radio_age)
            range_lost = cause.startswith(("no range", "range variance"))
            if trig:
                new, reason = Mode.EVADE, trig
            elif cause:
                # the range is lost but the radio is fresh: close in on the radio range
                target = (Mode.RECOVER if self.recover and range_lost and radio_r == radio_r
                          and radio_age <= c.radio_timeout + TIME_EPS else Mode.FAILSAFE)
                self.cause = cause
                if target == mode:
                    return None  # still failing safe (or recovering), perhaps for another reason
                new = target
                reason = f"recovering on radio range {radio_r:.1f} m ({cause})" if new == Mode.RECOVER else cause
            elif mode == Mode.RECOVER:
                new, reason = Mode.FORMATION, f"echoes back: r_hat {r:.1f} m, radio range {radio_r:.1f} m"
            elif mode == Mode.FAILSAFE:
                new, reason = Mode.FORMATION, f"failsafe cleared (was: {self.cause})"
            else:
                return None
        ev = Event(t, r, u, mode, new, reason)
        self.mode, self.entered = new, t
        if new not in (Mode.FAILSAFE, Mode.RECOVER):
            self.cause = ""
        return ev
