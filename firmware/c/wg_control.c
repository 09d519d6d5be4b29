/*
 * Formation keeping, evasion and the failsafe slow-down
 * (wingguard.control.autopilot.Autopilot), then differential-drive mixing
 * with yaw priority and the inverse L298N motor map
 * (wingguard.control.mixing.mix, control.motor_map.duty_for_speed):
 *
 *   v* = v_L + kp (r_hat - D) + kd u_hat      (formation, ramp-limited)
 *   v_{l,r} = v -/+ omega b / 2               (forward speed gives way first)
 *   d = sign(v) min(1, (|v| / k_v + V_dead) / (V_supply - V_drop))
 */
#include <math.h>
#include <string.h>
#include "wg.h"

#define WG_PI 3.14159265f
#define WG_TWO_PI 6.28318531f

static WG_XDATA struct {
    float v_ref;          /* m/s, shared speed reference */
    float evade_heading;  /* rad */
    float bearing_err;    /* rad, low-passed bearing error to the leader */
    float bearing_now;    /* rad, this cycle's bearing error (wg_ap_bearing) */
} ap, s_ap;  /* s_ap: the copy for the compute-ahead of the no-echo branch (wg_main.c) */
#define v_ref ap.v_ref
#define evade_heading ap.evade_heading
#define bearing_err ap.bearing_err
#define bearing_now ap.bearing_now
WG_XDATA float wg_radio_r;            /* m, radio range, valid if wg_out.aid_fresh */

void wg_ap_init(void)
{
    v_ref = WG_V0;  /* the rest is zero from the C start-up (crtxclear); wg_init runs once after reset */
}

/* Angle wrapped to [-pi, pi) (Python: (a + pi) % (2 pi) - pi; here by steps of 2 pi, without floorf:
 * the angles it gets are differences of two wrapped ones, within one turn of the range) */
float wg_wrap(float angle)
{
    while (angle >= WG_PI)
        angle -= WG_TWO_PI;
    while (angle < -WG_PI)
        angle += WG_TWO_PI;
    return angle;
}

/* square root by Newton's method from the halved exponent (3 steps reach float32 precision): libm's
 * sqrtf would cost 0.9 KB of flash (also the Tobit update's, wg_akf.c) */
float wg_root(float x)
{
    union { float f; uint32_t u; } g;
    uint8_t i;
    if (x <= 0.0f)
        return 0.0f;
    g.f = x;
    g.u = (g.u >> 1) + 0x1FC00000UL;
    for (i = 0; i < 3; i++)
        g.f = 0.5f * (g.f + x / g.f);
    return g.f;
}

float wg_clamp(float v, float lo, float hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

static float ramp(float target, float up_T, float down_T)
{
    float dv = target - v_ref, v;
    dv = dv > up_T ? up_T : (dv < -down_T ? -down_T : dv);
    v = v_ref + dv;
    v_ref = v < 0.0f ? 0.0f : (v > WG_V_MAX ? WG_V_MAX : v);
    return v_ref;
}

/* This cycle's bearing error to the leader (Autopilot.bearing), once per cycle during the echo wait.
 * The radio aids' line of sight (wg_beta, wg_d2: fresh, to the broadcast position extrapolated over the age;
 * stale, to where the broadcast puts the leader now or where it stopped) minus own heading (0 within 1 m),
 * and the radio range if fresh. */
void wg_ap_bearing(uint8_t leader)
{
    if (!leader)
        return;
    bearing_now = wg_d2 > 1.0f ? wg_wrap(wg_beta - wg_in.heading) : 0.0f;
    if (wg_out.aid_fresh)
        wg_radio_r = wg_root(wg_d2);
}

static float steer(uint8_t leader, float limit)
{
    if (!leader)
        return 0.0f;
    bearing_err += 0.4f * (bearing_now - bearing_err);  /* ~0.25 s low-pass */
    return wg_clamp(WG_K_HEADING * bearing_err, -limit, limit);
}

static float lead_speed(uint8_t leader, float age)
{
    float v_lead = v_ref;
    if (leader) {
        v_lead = wg_in.lspeed + wg_in.laccel * age;
        if (v_lead < 0.0f)
            v_lead = 0.0f;
    }
    return v_lead;
}

/* Autopilot.command: (v, omega) for the guard's mode into wg_out.v, wg_out.w; ev != 0 on the cycle
 * the mode was entered.
 *   FORMATION  v* = v_L + kp (r_hat - D) + kd u_hat, comfortable braking
 *   RECOVER    the same on the radio range and the radio speed (if the radio is fresh, else as
 *              FAILSAFE), the closing term capped at recover_closing, braking at least as hard as
 *              the leader's broadcast command and at most the evasion's authority
 *   FAILSAFE   slow to failsafe_speed
 *   EVADE      brake at full authority turning to the evasion heading; once stopped, point the
 *              ranger at the leader again */
void wg_ap_command(uint8_t mode, uint8_t ev, uint8_t leader, float age)
{
    float target, law, r = wg_out.r, u = wg_out.u, down_T = WG_FM_DECEL_T;
    uint8_t recover = mode == WG_RECOVER && wg_out.aid_fresh;
    if (mode == WG_EVADE) {
        if (ev && leader)
            evade_heading = wg_in.heading + (bearing_now < 0.0f ? WG_EVADE_OFFSET : -WG_EVADE_OFFSET);
        else if (ev)
            evade_heading = wg_in.heading + WG_EVADE_OFFSET;
        wg_out.v = ramp(0.0f, 0.0f, WG_EVADE_DECEL_T);
        if (wg_out.v != 0.0f || !leader) {
            wg_out.w = wg_clamp(2.0f * wg_wrap(evade_heading - wg_in.heading), -WG_EVADE_YAW_RATE, WG_EVADE_YAW_RATE);
            return;
        }
    } else {
        if (!wg_out.valid) {  /* no estimate yet: feed-forward only (Python: r_hat, u_hat NaN) */
            r = WG_D;
            u = 0.0f;
        }
        if (recover) {
            r = wg_radio_r;
            u = (wg_in.flags & WG_IN_ZU) ? wg_in.zu : 0.0f;
            down_T = wg_clamp(-wg_in.laccel, WG_FM_DECEL, WG_EVADE_DECEL) * WG_T;
        }
        if (mode == WG_FORMATION || recover) {
            law = WG_KP_SEP * (r - WG_D) + WG_KD_SEP * u;
            if (recover && law > WG_RECOVER_CLOSING)
                law = WG_RECOVER_CLOSING;
            target = lead_speed(leader, age) + law;
        } else {
            target = v_ref < WG_FS_SPEED ? v_ref : WG_FS_SPEED;
        }
        wg_out.v = ramp(target, WG_FM_ACCEL_T, down_T);
    }
    wg_out.w = steer(leader, WG_FM_YAW_RATE);
}

float wg_duty_for_speed(float v)
{
    float d;
    if (v == 0.0f)
        return 0.0f;
    d = (fabsf(v) * WG_INV_SPEED_PER_VOLT + WG_DEADBAND_V) * WG_INV_DRIVE_V;
    if (d > 1.0f)
        d = 1.0f;
    return v < 0.0f ? -d : d;
}

void wg_mix(float v, float w)
{
    float half = wg_clamp(WG_HALF_WHEEL_BASE * w, -WG_V_MAX, WG_V_MAX);
    float room = WG_V_MAX - fabsf(half);
    v = wg_clamp(v, -room, room);
    wg_out.vl = v - half;
    wg_out.vr = v + half;
    wg_out.dl = wg_duty_for_speed(wg_out.vl);
    wg_out.dr = wg_duty_for_speed(wg_out.vr);
}

void wg_ap_save(uint8_t restore)
{
    wg_xfer(&ap, &s_ap, sizeof ap, restore);
}
