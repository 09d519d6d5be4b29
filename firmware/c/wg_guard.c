/*
 * The anti-collision logic (wingguard.guard.logic.Guard.update):
 *
 *   FORMATION -> EVADE     r_hat <= r_warn (or the predictive trigger)
 *   EVADE -> FORMATION     after min_dwell, r_hat > r_warn + margin, u_hat >= release_rate
 *   -> FAILSAFE            no estimate yet; range silent > range_timeout;
 *                          var_r > var_bound; radio silent > radio_timeout
 *   FAILSAFE -> FORMATION  when the cause clears; EVADE always wins.
 *   -> RECOVER             the range lost (silent or var_r > bound), the radio fresh with a
 *                          radio range: close in on it; RECOVER -> FORMATION when echoes are back
 *
 * While the track is lost the radio range decides instead of r_hat (the trigger on it carried
 * over the horizon at u_hat, and the EVADE release); outside FORMATION, WG_CENSOR_PINGS echo
 * timeouts in a row lift r_hat to the ranger's reach for the trigger.
 *
 * Times are integer ms; the thresholds in ms are computed exactly from the
 * scenario (>= dwell, > timeouts) by wingguard.mcu.params.
 */
#include "wg.h"
#if WG_TRIGGER_PREDICTIVE
#include <math.h>
#endif

static WG_XDATA struct {
    uint8_t mode;
    uint32_t entered_ms;  /* time the current mode was entered */
    uint8_t cause;        /* current failsafe cause (WG_EV_FS_*), 0 if none */
} gd, s_gd;  /* s_gd: the copy for the compute-ahead of the no-echo branch (wg_main.c) */
#define mode gd.mode
#define entered_ms gd.entered_ms
#define cause gd.cause

void wg_guard_init(void)
{
    mode = WG_FORMATION;
    entered_ms = 0;
    cause = 0;
}

uint8_t wg_guard_mode(void)
{
    return mode;
}

uint8_t wg_guard_update(uint32_t t_ms, uint8_t valid, float r, float u, float a, float var_r,
                        uint32_t range_age_ms, int32_t radio_age_ms)
{
    uint8_t new_mode, ev, trig, fs, lost, have_rr = wg_out.aid_fresh;
#if !WG_TRIGGER_PREDICTIVE
    (void)a;
#endif
#if !WG_USE_SPEED
    /* the track lost and the radio deciding: a range-only u-hat is a coast with nothing behind it (a held
     * closing rate keeps EVADE from releasing on the radio range), so the rules take the radio's relative speed */
    if (valid && have_rr && (range_age_ms > WG_RANGE_TIMEOUT_MS || var_r > WG_VAR_BOUND))
        u = wg_out.aid_zu;
#endif
    if (!valid) {  /* no estimate yet: nothing to evade from; not safe either once the ranger stays silent */
        if (mode == WG_FAILSAFE || range_age_ms <= WG_RANGE_TIMEOUT_MS)
            return WG_EV_NONE;
        new_mode = WG_FAILSAFE;
        ev = WG_EV_FS_NO_ESTIMATE;
        cause = ev;
    } else if (mode == WG_EVADE) {
        /* the track lost: a fresh radio range decides the release instead of r_hat */
        lost = have_rr && range_age_ms > WG_RANGE_TIMEOUT_MS;
        if (!(t_ms - entered_ms >= WG_DWELL_MS && (lost ? wg_radio_r : r) > WG_R_RELEASE && u >= WG_RELEASE_RATE))
            return WG_EV_NONE;
        new_mode = WG_FORMATION;
        ev = lost ? WG_EV_RELEASE_RADIO : WG_EV_RELEASE;
    } else {
        lost = range_age_ms > WG_RANGE_TIMEOUT_MS || var_r > WG_VAR_BOUND;  /* the track is lost */
        trig = WG_EV_NONE;
#if WG_GUARD_ENABLED
        if (lost && have_rr) {
            /* r_hat has no range behind it: the radio range over the horizon at u_hat */
            if (wg_radio_r + (u < 0.0f ? u : 0.0f) * WG_HORIZON <= WG_R_WARN)
                trig = WG_EV_EVADE_RADIO;
        } else {
            if (wg_timeouts >= WG_CENSOR_PINGS && (lost || mode != WG_FORMATION) && r < WG_REACH)
                r = WG_REACH;  /* nothing answered inside the reach */
            if (r <= WG_R_WARN) {
                trig = WG_EV_EVADE_THRESHOLD;
            }
#if WG_TRIGGER_PREDICTIVE
            else if (r + u * WG_HORIZON + 0.5f * (a < 0.0f ? a : 0.0f) * (WG_HORIZON * WG_HORIZON)
                     - WG_SIGMA_K * sqrtf(var_r > 0.0f ? var_r : 0.0f) <= WG_R_WARN) {
                trig = WG_EV_EVADE_PREDICTIVE;
            }
#endif
        }
#endif
        fs = WG_EV_NONE;
        if (trig)
            ;
        else if (range_age_ms > WG_RANGE_TIMEOUT_MS)
            fs = WG_EV_FS_NO_RANGE;
        else if (var_r > WG_VAR_BOUND)
            fs = WG_EV_FS_VARIANCE;
        else if (radio_age_ms > WG_RADIO_TIMEOUT_MS)
            fs = WG_EV_FS_NO_RADIO;
        if (trig) {
            new_mode = WG_EVADE;
            ev = trig;
        } else if (fs) {
            /* the range lost but the radio fresh: close in on the radio range */
            new_mode = WG_RECOVER_ENABLED && fs != WG_EV_FS_NO_RADIO && have_rr && radio_age_ms <= WG_RADIO_TIMEOUT_MS
                       ? WG_RECOVER : WG_FAILSAFE;
            cause = fs;
            if (new_mode == mode)
                return WG_EV_NONE;  /* still failing safe (or recovering), perhaps for another reason */
            ev = new_mode == WG_RECOVER ? WG_EV_RECOVER : fs;
        } else if (mode == WG_RECOVER) {
            new_mode = WG_FORMATION;
            ev = WG_EV_ECHOES_BACK;
        } else if (mode == WG_FAILSAFE) {
            new_mode = WG_FORMATION;
            ev = WG_EV_FS_CLEARED;
        } else {
            return WG_EV_NONE;
        }
    }
    mode = new_mode;
    entered_ms = t_ms;
    if (new_mode != WG_FAILSAFE && new_mode != WG_RECOVER)
        cause = 0;
    return ev;
}

void wg_guard_save(uint8_t restore)
{
    wg_xfer(&gd, &s_gd, sizeof gd, restore);
}
