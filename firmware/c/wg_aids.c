/*
 * What the wingman knows besides its range (wingguard.firmware.aids.radio_aids):
 *
 *   beta    = atan2(leader - own position)       (bearing of the line of sight)
 *   u_radio = v_L cos(theta_L - beta) - v_W cos(theta_W - beta)
 *   c       = a_L cos(theta_L - beta) - a_W cos(theta_W - beta) + v_perp^2 / r
 *
 * Only the wingman's own term remains when the radio data is stale. It
 * needs no range, so the cyclic executive runs it during the echo wait.
 * Returns 1 if zu was measured (fresh radio data).
 */
#include <math.h>
#include "wg.h"

WG_XDATA float wg_beta, wg_d2;  /* line of sight, shared with the autopilot's bearing (wg_control.c) */

#if !WG_CALIB  /* else: wg_akf.c */
uint8_t wg_radio_aids(uint8_t leader, int32_t age_ms, float *c, float *zu)
{
    float age, vl, h, ch, sh, dx, dy, cl, sl, cw, sw, vt, geo;
    if (!leader) {
        *c = -wg_in.own_accel;
        return 0;
    }
    /* the line of sight to the broadcast position extrapolated over the age, a stale one over the aid
     * timeout only: the aids' and, fresh or stale, the autopilot's bearing (Autopilot.bearing) */
    age = (float)(age_ms < WG_AID_TIMEOUT_MS ? age_ms : WG_AID_TIMEOUT_MS) * 0.001f;
    h = wg_in.lheading;
    ch = cosf(h);
    sh = sinf(h);
    dx = wg_in.lx + wg_in.lspeed * ch * age - wg_in.x;
    dy = wg_in.ly + wg_in.lspeed * sh * age - wg_in.y;
    wg_d2 = dx * dx + dy * dy;
    wg_beta = wg_d2 > 1.0f ? atan2f(dy, dx) : wg_in.heading;
    if (wg_stop)
        return 0;  /* abandoned (computed ahead, the echo came): the caller restores the state */
    if (age_ms > WG_AID_TIMEOUT_MS) {
        *c = -wg_in.own_accel;
        return 0;
    }
    vl = wg_in.lspeed + wg_in.laccel * age;
    if (vl < 0.0f && wg_in.lspeed >= 0.0f)
        vl = 0.0f;
    cl = cosf(h - wg_beta);
    sl = sinf(h - wg_beta);
    if (wg_stop)
        return 0;
    cw = cosf(wg_in.heading - wg_beta);
    sw = sinf(wg_in.heading - wg_beta);
    *zu = vl * cl - wg_in.own_speed * cw;
    vt = vl * sl - wg_in.own_speed * sw;
    geo = wg_in.r_aid > 1.0f ? vt * vt / wg_in.r_aid : 0.0f;
    *c = wg_in.laccel * cl - wg_in.own_accel * cw + geo;
    return 1;
}
#endif
