/*
 * The cyclic executive's compute (wingguard.firmware.wingman.WingmanFirmware.cycle,
 * steps 3-6), split around the echo so that the echo wait is not wasted:
 *
 *   trigger ranger ──┬── echo wait (~87 ms at 15 m) ──┬── echo in
 *                    │  wg_aids: radio aids and the   │  wg_on_echo: update, guard,
 *                    │  bearing to the leader         │  autopilot, mix -> duties out
 *                    │  [prediction already done]     │  wg_background: weight layer,
 *                    │                                │  predict for the next cycle
 *
 * The prediction of cycle k+1 needs only X_{k|k}, P_{k|k}, c_k and the Q
 * scale set by the layer at k, so computing it at the end of cycle k gives
 * bit for bit the estimates of predicting at the start of k+1 (the Python
 * order); only the echo -> duty latency changes. Likewise the radio aids and
 * the bearing to the leader need no range: they run before the echo.
 */
#include <string.h>
#include "wg.h"

static WG_XDATA uint32_t k;              /* cycle counter */
WG_XDATA uint32_t wg_now_ms;             /* ms, this cycle's start (k T) */
#define now_ms wg_now_ms
static WG_XDATA struct {
    uint32_t last_range_ms;  /* ms, last accepted range (boot counts as news) */
    uint8_t run_layer;       /* the filter ran an update this cycle */
} cy, s_cy;  /* s_cy: the copy for the compute-ahead of the no-echo branch (wg_main.c) */
#define last_range_ms cy.last_range_ms
#define run_layer cy.run_layer
WG_XDATA uint8_t wg_timeouts, s_timeouts;  /* echo timeouts in a row, this cycle's included */
#ifdef __SDCC
volatile __data uint8_t wg_stop;
#else
volatile uint8_t wg_stop;
#endif

void wg_init(void)
{
    wg_akf_init();
    wg_guard_init();
    wg_ap_init();
    k = 0;
    now_ms = 0;
    last_range_ms = 0;
    run_layer = 0;
    wg_timeouts = 0;
}

uint8_t wg_track_lost(void)
{
    return wg_out.valid && (now_ms - last_range_ms > WG_RANGE_TIMEOUT_MS || wg_out.var_r > WG_VAR_BOUND);
}

void wg_aids(void)
{
    int32_t age_ms;
    WG_PHASE(WG_PH_AIDS);
    age_ms = (int32_t)(now_ms - wg_in.leader_ms);
    wg_out.aid_fresh = wg_radio_aids(wg_in.flags & WG_IN_LEADER, age_ms, &wg_out.aid_c, &wg_out.aid_zu);
    if (wg_stop)
        return;
    WG_PHASE(WG_PH_BEARING);
    wg_ap_bearing(wg_in.flags & WG_IN_LEADER);
}

#if WG_CALIB && WG_PRE
#endif

uint8_t wg_on_echo(void)
{
    uint32_t t_ms;
    int32_t age_ms, radio_age_ms;
    uint8_t leader, mode, ev;

    WG_PHASE(WG_PH_UPDATE);
    if (wg_in.flags & WG_IN_Z)  /* pings in a row without an echo for the filter (timed out, or refused) */
        wg_timeouts = 0;
    else if (wg_timeouts < 255)
        wg_timeouts++;
    run_layer = wg_akf_update(wg_in.flags & WG_IN_Z, wg_in.z, wg_in.c, wg_in.flags & WG_IN_ZU, wg_in.zu);
    if (wg_stop)
        return 0;
    wg_akf_estimate();
    if ((wg_in.flags & WG_IN_Z) && !wg_out.rejected)
        last_range_ms = now_ms;

    WG_PHASE(WG_PH_GUARD);
    t_ms = now_ms;
    leader = wg_in.flags & WG_IN_LEADER;
    age_ms = (int32_t)(t_ms - wg_in.leader_ms);
    radio_age_ms = leader ? age_ms : (int32_t)t_ms;  /* since boot if nothing heard yet */
    ev = wg_guard_update(t_ms, wg_out.valid, wg_out.r, wg_out.u, wg_out.a, wg_out.var_r,
                         t_ms - last_range_ms, radio_age_ms);
    mode = wg_guard_mode();
    wg_out.mode = mode;
    wg_out.event = ev;
    if (wg_stop)
        return 0;

    WG_PHASE(WG_PH_AUTOPILOT);
    /* age in s; slightly negative if the frame came during the echo wait */
    wg_ap_command(mode, ev, leader, (float)age_ms * 0.001f);
    if (wg_stop)
        return 0;

    WG_PHASE(WG_PH_MIX);
    wg_mix(wg_out.v, wg_out.w);
    wg_out.k = k;
    return 1;
}

void wg_background(void)
{
    WG_PHASE(WG_PH_LAYER);
    if (run_layer)
        wg_akf_layer();
    wg_out.q_scale = wg_akf_q_scale();

    WG_PHASE(WG_PH_PREDICT);
    wg_akf_predict();
    k++;
    now_ms += WG_T_MS;
#if WG_CALIB && WG_PRE
    wg_radio_pre_reset();  /* computed ahead for the last cycle's age: not this one's */
#endif
}

/* n (1..255) bytes XRAM to XRAM through __xdata pointers: ~25 CIP-51 clocks a byte, where memcpy's generic
 * pointers cost ~100 (a __gptrget and a __gptrput call per byte); the same bytes */
void wg_xcopy(WG_XDATA void *dst, const WG_XDATA void *src, uint8_t n)
{
    WG_XDATA uint8_t *d = (WG_XDATA uint8_t *)dst;
    const WG_XDATA uint8_t *s = (const WG_XDATA uint8_t *)src;
    do {
        *d++ = *s++;
    } while (--n);
}

void wg_xfer(WG_XDATA void *live, WG_XDATA void *saved, uint8_t n, uint8_t restore)
{
    if (restore)
        wg_xcopy(live, saved, n);
    else
        wg_xcopy(saved, live, n);
}

void wg_cycle_save(uint8_t restore)
{
    wg_xfer(&cy, &s_cy, sizeof cy, restore);
    wg_xfer(&wg_timeouts, &s_timeouts, 1, restore);
}
