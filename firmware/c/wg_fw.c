/*
 * One cycle of the wingman firmware after the echo, the twin of
 * wingguard.firmware.wingman.WingmanFirmware.cycle:
 *
 *   1. z = range_from_echo(ticks)              (None when no echo / timed out)
 *   2. radio: the accepted leader state        (judged byte by byte, wg_xbee.c)
 *   3. encoders, heading, position; own_motion(v, cmd, tof) -> own speed, accel at t;
 *      radio_aids(leader, age, ..., r_prev or z or 0) -> c, zu;
 *      z referred to the trigger (filter running) or the two-echo start-up check;
 *      filter step(z, c, zu)
 *   4. guard   5. autopilot, mixing   6. duties  (cmd = wheel targets)
 *
 * then, after the duties, the weight layer and the next cycle's prediction
 * (wg_cycle.c). The same steps, the same order, the same rules.
 */
#include <math.h>
#include <string.h>
#include "wg_fw.h"
#include <stddef.h>

/* the leader copy in wg_fw_cycle relies on these two layouts matching (a negative array size otherwise) */
typedef char wg_leader_layout_check[(offsetof(wg_in_t, laccel) - offsetof(wg_in_t, leader_ms)
                                     == offsetof(wg_leader_t, accel) - offsetof(wg_leader_t, t_ms)
                                     && offsetof(wg_in_t, lx) - offsetof(wg_in_t, leader_ms) == sizeof(uint32_t)
                                     && offsetof(wg_leader_t, x) - offsetof(wg_leader_t, t_ms) == sizeof(uint32_t)) ? 1 : -1];

WG_XDATA wg_in_t wg_in;    /* the compute's records (wg.h) */
WG_XDATA wg_out_t wg_out;
static WG_XDATA struct {
    float cmd_l, cmd_r;     /* last wheel speed targets, m/s */
    int16_t enc_l, enc_r;   /* encoder counts at the last cycle */
    uint8_t boot_have;      /* an echo is held for the start-up check */
    float boot_z;
    uint8_t reacq_have;     /* an echo is held for the re-acquisition check */
    float reacq_z;
} fw, s_fw;  /* s_fw: the copy for the compute-ahead of the no-echo branch */
#define cmd_l fw.cmd_l
#define cmd_r fw.cmd_r
#define enc_l fw.enc_l
#define enc_r fw.enc_r
#define boot_have fw.boot_have
#define boot_z fw.boot_z
#define reacq_have fw.reacq_have
#define reacq_z fw.reacq_z
static WG_XDATA uint32_t t_ms;          /* this cycle's t = k T */
static WG_XDATA uint8_t started;        /* a cycle was computed: its background is due */

void wg_fw_init(void)
{
    /* called once after reset: the C start-up (crtxclear) has zeroed every XRAM variable */
    wg_init();
    cmd_l = WG_V0;
    cmd_r = WG_V0;
}

static WG_XDATA uint32_t own_ticks;    /* own_motion's echo time, Timer0 counts (0: the timeout) */

/* firmware.aids.own_motion: own speed and acceleration at the trigger, the mean wheel speed read the
 * echo time (or the timeout) after it, referred back through the lag under the targets in effect
 * since the last read. A function of its own, without parameters: its temporaries are off the
 * stack before the aids' deep float calls (wg_fw_cycle's frame lies under the echo ISR's pushes
 * when the echo comes during the aids, and the stack has little to spare). */
#if WG_OWN_MEAN && WG_USE_INPUT
static WG_XDATA float own_read, own_x;  /* the mean wheel speed read and tof / tau, for wg_own_mean */
#endif
static void own_motion(void)
{
    float e, x, c;
    c = 0.5f * (cmd_l + cmd_r);                 /* cmd */
    e = 0.5f * wg_in.own_speed;                 /* v_read */
#if WG_OWN_MEAN && WG_USE_INPUT
    own_read = e;
#endif
    e = e - c;                                  /* v_read - cmd */
    x = WG_TIMEOUT_PER_TAU;                     /* tof / tau */
    if (own_ticks)
        x = (float)own_ticks * WG_TICK_PER_TAU;
#if WG_OWN_MEAN && WG_USE_INPUT
    own_x = x;
#endif
    e = e * wg_pade(x);                         /* e^x: Pade (2,2), firmware.aids.exp_lag (no expf is linked) */
    wg_in.own_speed = c + e;
    e = e * -WG_INV_WHEEL_TAU;
    if (e < -WG_MAX_WHEEL_ACCEL)
        e = -WG_MAX_WHEEL_ACCEL;
    if (e > WG_MAX_WHEEL_ACCEL)
        e = WG_MAX_WHEEL_ACCEL;
    wg_in.own_accel = e;
}

uint8_t wg_fw_cycle(uint32_t echo_ticks, const WG_XDATA wg_mbox_t *nav)
{
    uint8_t have_z, was_valid;
    float z, vl, vr;
    int16_t n;

    /* 1. range_from_echo: r = c(T) n tick / 2 (z below, after the encoders) */
    have_z = echo_ticks != 0 && echo_ticks <= WG_ECHO_MAX_COUNTS;
    /* 2. the leader state (newest accepted) */
#if WG_CENSOR
    wg_in.flags = have_z ? 0 : WG_IN_TIMEOUT;  /* no echo at all: the Tobit update's "beyond reach" */
#else
    wg_in.flags = 0;
#endif
    if (wg_leader.valid) {
        wg_in.flags |= WG_IN_LEADER;
        /* leader_ms, lx, ly, lheading, lspeed, laccel <- t_ms, x, y, heading, speed, accel: the same
         * 24 bytes in the same order in both records (checked below), one copy instead of six */
        wg_xcopy(&wg_in.leader_ms, &wg_leader.t_ms, sizeof(uint32_t) + 5 * sizeof(float));
    }
    /* 3. encoders (counts over the period), heading, position */
    n = nav->enc_left - enc_l;
    enc_l = nav->enc_left;
    vl = (float)n * WG_ENC_SPEED_PER_COUNT;
    n = nav->enc_right - enc_r;
    enc_r = nav->enc_right;
    vr = (float)n * WG_ENC_SPEED_PER_COUNT;
    wg_in.x = nav->x;
    wg_in.y = nav->y;
    wg_in.heading = nav->heading;
    wg_in.own_speed = vl + vr;  /* own_motion's input: twice the mean wheel speed read */
    own_ticks = echo_ticks;
    own_motion();
    /* step 1's range */
    z = have_z ? (float)echo_ticks * WG_RANGE_PER_COUNT : 0.0f;
    was_valid = wg_out.valid;  /* the filter ran before this cycle */
    wg_in.r_aid = was_valid ? wg_out.r : z;
    if (wg_stop)
        return 0;
    wg_aids();       /* radio aids c, zu and the bearing, on the chip */
    if (wg_stop)
        return 0;    /* computed ahead, and the echo came meanwhile: the caller restores the state */
    wg_in.c = wg_out.aid_c;
    wg_in.zu = wg_out.aid_zu;
#if WG_CALIB
    wg_in.c_out = wg_out.aid_c_out;  /* the calibrated aids (wg_akf.c): c at the trigger, the speed's variance */
    wg_in.r_u = wg_out.aid_ru;
#endif
    if (wg_out.aid_fresh)
        wg_in.flags |= WG_IN_ZU;
    /* recovering: an echo that disagrees with the radio range is refused */
    if (have_z && wg_guard_mode() == WG_RECOVER && wg_out.aid_fresh && fabsf(z - wg_radio_r) > WG_XTALK_TOL)
        have_z = 0;
    if (!wg_track_lost()) {
        reacq_have = 0;
    } else {
        /* the track is lost: re-acquire on two echoes in a row that agree, and restart the filter */
        if (have_z && reacq_have && fabsf(z - reacq_z) <= WG_BOOT_TOL) {
            wg_akf_init();
            was_valid = 0;
            boot_have = 1;
            boot_z = reacq_z;  /* the start-up rule below takes z: it agrees with the echo before */
        }
        reacq_have = have_z;
        reacq_z = z;
#if WG_CENSOR
        wg_in.flags &= ~WG_IN_TIMEOUT;  /* no Tobit update on a lost track: its estimate is a coasting guess */
#endif
        if (was_valid)
            have_z = 0;
    }
    if (have_z && was_valid) {
        /* refer_to_trigger: the echo reflected at t + tof/2 */
        z = z - wg_out.u * ((float)echo_ticks * WG_HALF_TICK_S);
    } else if (have_z) {
        /* start-up: start only on two echoes that agree */
        if (!boot_have || fabsf(z - boot_z) > WG_BOOT_TOL)
            have_z = 0;
        boot_have = 1;
        boot_z = z;
        if (!have_z)
            z = 0.0f;
    }
    if (have_z)
        wg_in.flags |= WG_IN_Z;
    wg_in.z = z;
    if (!wg_on_echo())  /* update, guard, autopilot, mixing */
        return 0;
    cmd_l = wg_out.vl;
    cmd_r = wg_out.vr;
    return 1;
}

void wg_fw_background(void)
{
    if (!started) {  /* cycle 0: no previous cycle; the marks are written all the same */
        started = 1;
        WG_PHASE(WG_PH_LAYER);
        WG_PHASE(WG_PH_PREDICT);
        return;
    }
#if WG_OWN_MEAN && WG_USE_INPUT
    /* the c the filter holds over the coming period: the own mean under the targets the last cycle set
     * (firmware.wingman sets it after the command; here off the echo -> duties path, before the prediction) */
    if (wg_out.valid)
        wg_own_mean(own_read, own_x);
#endif
    wg_background();
    t_ms += WG_T_MS;
}

void wg_fw_pre(void)
{
#if WG_CALIB && WG_PRE
    /* the frame the cycle would take now: the same copy as wg_fw_cycle's step 2 (which writes wg_in's leader
     * fields again before they are read; a restore after the compute-ahead rewinds them too) */
    if (wg_leader.valid && wg_radio_pre_due(wg_leader.t_ms)) {
        wg_xcopy(&wg_in.leader_ms, &wg_leader.t_ms, sizeof(uint32_t) + 5 * sizeof(float));
        wg_radio_pre((int32_t)(wg_now_ms - wg_in.leader_ms));  /* at this cycle's age, as wg_aids */
    }
#endif
}

static float nanf32(void)
{
    union { uint32_t u; float f; } v;
    v.u = 0x7FC00000UL;
    return v.f;
}

/* this cycle's CycleLog fields (firmware.wingman.CycleLog) */
void wg_log_cycle(WG_XDATA WG_VOLATILE wg_log_t *log)
{
    uint8_t f = log->flags;
    log->z = (wg_in.flags & WG_IN_Z) ? wg_in.z : nanf32();
    log->c = wg_in.c;
    log->zu = (wg_in.flags & WG_IN_ZU) ? wg_in.zu : nanf32();
    if (wg_out.valid) {
        wg_xcopy((WG_XDATA void *)&log->r, &wg_out.r, 4 * sizeof(float));  /* r, u, a, var_r */
    } else {
        uint8_t i;
        for (i = 0; i < 6; i++)
            (&log->r)[i] = nanf32();  /* r, u, a, var_r, var_u, var_a */
    }
    wg_xcopy((WG_XDATA void *)&log->v_cmd, &wg_out.v, 2 * sizeof(float));   /* v, omega */
    wg_xcopy((WG_XDATA void *)&log->duty_left, &wg_out.dl, 2 * sizeof(float));  /* duties */
    log->radio_age_ms = (wg_in.flags & WG_IN_LEADER) ? (int32_t)(t_ms - wg_in.leader_ms) : WG_RADIO_AGE_NEVER;
    if (wg_in.flags & WG_IN_Z)
        f |= WG_LOG_Z;
    if (wg_in.flags & WG_IN_ZU)
        f |= WG_LOG_ZU;
    if (wg_in.flags & WG_IN_LEADER)
        f |= WG_LOG_LEADER;
    log->flags = f;
    if (wg_out.rejected)
        wg_status.gated_outliers++;
    if (wg_out.rejected_u)
        wg_status.gated_outliers++;
}

/* Everything the cycle after the echo changes, saved before the no-echo branch is computed
 * ahead of the timeout and restored if an echo comes after all (wg_main.c). */
static WG_XDATA wg_in_t s_in;
static WG_XDATA wg_out_t s_out;

void wg_fw_save(uint8_t restore)
{
    wg_akf_save(restore);
    wg_guard_save(restore);
    wg_ap_save(restore);
    wg_cycle_save(restore);
    wg_xfer(&wg_in, &s_in, sizeof(wg_in_t), restore);
    wg_xfer(&wg_out, &s_out, sizeof(wg_out_t), restore);
    wg_xfer(&fw, &s_fw, sizeof fw, restore);
}
