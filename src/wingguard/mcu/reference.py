"""The Python reference on the same vectors, and the comparison with the 8051.

:func:`reference_run` runs the Python blocks exactly as the firmware's
cycle (:class:`wingguard.firmware.wingman.WingmanFirmware`, steps 3-6)
strings them together: the registry's estimator, :class:`Guard`,
:class:`Autopilot`, :func:`mix`, and :func:`radio_aids` on the recorded
arguments. Only time differs in form: the C keeps integer milliseconds, so
the reference gets its times as exact decimals (``Decimal(ms) / 1000``)
instead of float ``k * T``, whose rounding decides ties at the guard's
dwell and timeouts (``t - entered >= min_dwell`` with both multiples of
0.1 s) one way or the other at random.

:mod:`.agreement` holds the 8051 to it.
"""

from __future__ import annotations

import math
from decimal import Decimal

import numpy as np

from ..config import Scenario
from ..control.autopilot import Autopilot
from ..control.mixing import mix
from ..estimation.registry import make_estimator
from ..acoustics import speed_of_sound
from ..firmware.aids import LeaderZOH, radio_aids, radio_range, speed_variance
from ..guard import Guard
from .vectors import CycleVectors

__all__ = ["EVENT_CODES", "reference_run", "event_code"]

# reason prefixes of wingguard.guard.logic.Guard -> WG_EV_* of firmware/c/wg.h
EVENT_CODES = (
    ("r_hat <= r_warn", 1), ("predicted r", 2), ("r_hat > ", 3), ("no range estimate", 4),
    ("no range for", 5), ("range variance", 6), ("no radio for", 7), ("failsafe cleared", 8),
    ("recovering on radio range", 9), ("echoes back", 10), ("closing on radio range", 11), ("radio range", 12),
)


def event_code(reason: str) -> int:
    """The firmware's event code for a Guard transition reason."""
    for prefix, code in EVENT_CODES:
        if reason.startswith(prefix):
            return code
    raise ValueError(f"unknown guard reason {reason!r}")


def reference_run(scn: Scenario, vec: CycleVectors, filter_name: str = "akf-radio",
                  guard_enabled: bool = True, estimates: dict[str, np.ndarray] | None = None,
                  nav32: bool = False) -> dict[str, np.ndarray]:
    """The Python blocks on the vectors: the same fields as the firmware's ``wg_out_t``.

    Parameters
    ----------
    estimates : dict, optional
        Use these (r, u, a, var_r, valid, rejected per cycle, e.g. the 8051's
        own) instead of running the Python estimator, so that the guard,
        autopilot and mixing are compared on identical inputs.
    nav32 : bool
        Round the own position fix, heading, odometry and aids range to
        float32 first, as the firmware receives them (the leader's fields
        are float32 already, from the radio payload): at a few hundred
        metres from the origin that rounding alone moves the bearing to the
        leader by ~1e-6 rad.
    """
    f = make_estimator(filter_name, scn)
    # the calibrated inputs (docs/akf.md section 10.4): the filter takes the stream's c_out and R_u, as
    # `wingguard filters` feeds them; the aids twin firmware.wingman._calibrated_aids on the vectors, with a
    # LeaderZOH that observes each cycle's newest leader frame (the C's rule: the vectors hold one a cycle)
    fc = scn.filter
    zoh = LeaderZOH(scn.robot.wheel_tau, scn.period) if fc.leader_accel == "zoh-turn" else None
    split = zoh is not None and fc.input_split
    bearing = fc.speed_var_model == "bearing"
    pos_var = scn.radio.position_noise_std ** 2 + scn.robot.position_noise_std ** 2
    use_input, use_speed = getattr(f, "use_input", False), getattr(f, "use_speed", False)
    c_outs = vec.stream.c_out if (vec.stream.c_out is not None and use_input) else None
    zu_vars = vec.stream.zu_var if (vec.stream.zu_var is not None and use_speed) else None
    reach = 0.5 * speed_of_sound(scn.sensor.air_temperature) * scn.sensor.echo_timeout
    guard = Guard(scn.guard, enabled=guard_enabled, reach=reach, recover=scn.control.recover_closing > 0.0)
    ap = Autopilot(scn.control, scn.robot, scn.desired_separation, scn.period, v0=scn.leader.cruise_speed,
                   fresh=scn.filter.aid_timeout)
    timeouts = 0  # echo timeouts in a row (the vectors' NaN z)
    n, T_ms, s = len(vec), vec.period_ms, vec.stream
    cols = {k: np.full(n, math.nan) for k in ("r", "u", "a", "var_r", "v", "w", "vl", "vr", "dl", "dr",
                                               "aid_c", "aid_zu", "q_scale", "aid_c_out", "aid_ru")}
    ints = {k: np.zeros(n, dtype=np.int64) for k in ("valid", "mode", "event", "rejected", "rejected_u", "aid_fresh")}
    last_range_ms = 0
    ms = Decimal(1000)
    for k in range(n):
        t_ms = k * T_ms
        t = Decimal(t_ms) / ms
        z = None if s.z[k] != s.z[k] else float(s.z[k])
        zu = None if s.zu[k] != s.zu[k] else float(s.zu[k])
        leader = vec.leader[k]
        age_ms = vec.age_ms(k)
        age = age_ms / 1000.0 if leader is not None else math.inf
        # radio aids on the stream generator's own arguments
        nav = vec.nav[k].astype(np.float32) if nav32 else vec.nav[k]
        x, y, heading, own_v, own_a, r_aid = (float(v) for v in nav)
        if zoh is not None and leader is not None and (zoh.t is None or leader.t > zoh.t):
            zoh.observe(leader.t, leader.accel_cmd, leader.heading)
        lead = lead_now = None
        if zoh is not None and leader is not None:
            an, dv, w, am = zoh.at(age)
            lead_now = (an, dv, w)
            lead = (am, dv, w) if split else lead_now
        c_aid, zu_aid, vt = radio_aids(leader, age, heading, x, y, own_v, own_a, r_aid, scn.filter.aid_timeout,
                                       lead, True)
        cols["aid_c_out"][k] = (radio_aids(leader, age, heading, x, y, own_v, own_a, r_aid, scn.filter.aid_timeout,
                                           lead_now)[0] if split else c_aid)
        cols["aid_ru"][k] = speed_variance(fc.speed_var, pos_var, vt, r_aid) if bearing else fc.speed_var
        cols["aid_c"][k] = c_aid
        ints["aid_fresh"][k] = zu_aid is not None
        cols["aid_zu"][k] = math.nan if zu_aid is None else zu_aid
        radio_r = radio_range(leader, age, x, y) if zu_aid is not None else math.nan
        timeouts = timeouts + 1 if z is None else 0
        # estimator
        if estimates is None:
            speed_rejects = getattr(f, "rejects_speed", 0)
            if zu_vars is not None and zu_vars[k] == zu_vars[k]:
                f.R_u = float(zu_vars[k])
            if c_outs is not None:
                f.step(z, float(s.c[k]), zu, c_out=float(c_outs[k]))
            else:
                f.step(z, float(s.c[k]), zu)
            ints["rejected_u"][k] = getattr(f, "rejects_speed", 0) > speed_rejects
            initialized = f.initialized
            rejected = bool(getattr(f, "rejected", False)) if z is not None else False
            r, u, a = f.estimate if initialized else (math.nan, math.nan, math.nan)
            var_r = f.variances[0] if initialized else math.inf
            q_scale = f.q_scale
        else:
            initialized, rejected = bool(estimates["valid"][k]), bool(estimates["rejected"][k])
            r, u, a, var_r = ((float(estimates[key][k]) for key in ("r", "u", "a", "var_r")) if initialized
                              else (math.nan, math.nan, math.nan, math.inf))
            q_scale = float(estimates["q_scale"][k])
        if z is not None and not rejected:
            last_range_ms = t_ms
        # guard (exact decimal times, see the module docstring)
        radio_age = Decimal(age_ms) / ms if leader is not None else t
        radio_u = zu_aid if (zu_aid is not None and not use_speed) else math.nan  # a range-only row (wg_guard.c)
        event = guard.update(t, r, u, a, var_r, Decimal(t_ms - last_range_ms) / ms, radio_age, None, math.nan,
                             radio_r, timeouts, radio_u)
        mode = guard.mode
        # autopilot and mixing
        v, w = ap.command(mode, event is not None, r, u, leader, age, x, y, heading, radio_r,
                          math.nan if zu is None else zu)
        vl, vr, dl, dr = mix(v, w, scn.robot.wheel_base, scn.robot.max_wheel_speed, scn.motor)
        for name, val in (("r", r), ("u", u), ("a", a), ("var_r", var_r), ("v", v), ("w", w),
                          ("vl", vl), ("vr", vr), ("dl", dl), ("dr", dr), ("q_scale", q_scale)):
            cols[name][k] = val
        ints["valid"][k] = initialized
        ints["mode"][k] = int(mode)
        ints["event"][k] = 0 if event is None else event_code(event.reason)
        ints["rejected"][k] = rejected
    return cols | ints
