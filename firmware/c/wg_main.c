/*
 * The wingman flight computer on the C8051F015: reset, clock, crossbar and
 * ports, the watchdog, the 1 kHz timebase, the HC-SR04 driver, UART0 with
 * its receive ring, the L298N outputs, the encoder counter, and the 100 ms
 * cyclic executive around the compute (wg_fw.c).
 *
 *   cycle k (k T):  CYCLE  trigger 10 us  TRIGGER  layer(k-1) predict(k)  -- echo wait:
 *                   parse UART --  ECHO (echo's falling edge, or 98 ms)  mailbox  compute
 *                   duties OUTPUT  IDLE  -- parse UART (judged for k+1) --
 *
 * The previous cycle's background (weight layer, prediction) runs right after
 * the trigger, inside the echo wait, so that nothing but the measurement
 * update, guard, autopilot and mixing stands between the echo (or the 98 ms
 * timeout) and the duties, and the next trigger is never delayed.
 *
 * Timer0 (mode 1, GATE0) counts SYSCLK while /INT0 (the echo) is high;
 * its overflow interrupt extends it; the falling edge (IT0 = 1) ends the
 * echo. Timer1 makes the UART baud. Timer2 is the 1 kHz timebase, its
 * reload alternating so the mean tick is exactly 1 ms. PCA0 modules 0/1
 * are the 8-bit PWM of the two motors, 2/3 count the encoder edges.
 *
 * The watchdog (WDTCN, interval 4^10 SYSCLK = 47 ms at 22.1184 MHz) is
 * serviced by the timebase interrupt, and only while the executive has
 * checked in within WG_WD_CHECKIN_MS: a hung cycle (or a dead timebase)
 * stops the service and the watchdog resets the part.
 */
#include <C8051F000.h>
#include "wg_fw.h"

/* The C8051F0xx's page register for MOVX @Ri is EMI0CN, not P2 (SDCC's default
 * _XPAGE): P2 is the mark port, and the C runtime's start-up must not write it. */
__sfr __at(0xAF) _XPAGE;

#ifdef WG_TEST_HOOKS
#define wg_test_hang (*(__xdata volatile uint8_t *)WG_TEST_ADDR)  /* 1: the next cycle hangs; 2: it stalls 40 ms */
#endif

static volatile __data uint8_t rx_head, rx_tail;  /* ring indices (8 bit: wrap at 256) */
static volatile __data uint32_t tick;             /* ms since boot */
static volatile __data uint16_t checkin;          /* low 16 bits of tick at the last check-in */
static volatile __data uint8_t t0_hi;             /* Timer0 overflows during the echo */
static volatile __data uint8_t echo_done;
static volatile __data uint8_t echo_head;         /* ring head at the echo's falling edge */
static volatile __data uint32_t echo_count;
static __data uint8_t t2_acc;

static __xdata wg_mbox_t nav;  /* this cycle's copy of the mailbox */

#define RELOAD(n) (0x10000UL - (n))

/* ---- interrupts (prototypes must be visible in main's file: they are here) ---- */
void int0_isr(void) __interrupt(0)   /* echo fell */
{
    TR0 = 0;
    EX0 = 0;
    if (TF0) {  /* an overflow not yet counted */
        TF0 = 0;
        t0_hi++;
    }
    echo_count = ((uint32_t)t0_hi << 16) | ((uint16_t)TH0 << 8) | TL0;
    echo_head = rx_head;
    echo_done = 1;
    wg_stop = 1;  /* if the no-echo branch is being computed ahead: abandon it at its next step */
}

void t0_isr(void) __interrupt(1)     /* echo longer than 65536 counts */
{
    t0_hi++;
}

void uart_isr(void) __interrupt(4)
{
    uint8_t b;
    if (RI) {
        RI = 0;
        b = SBUF;
        if ((uint8_t)(rx_head + 1) == rx_tail) {
            wg_status.uart_overflow++;  /* ring full: the byte is lost (the parser resyncs) */
        } else {
            wg_ring[rx_head] = b;
            rx_head++;
        }
    }
    if (TI)
        TI = 0;
}

void t2_isr(void) __interrupt(5)     /* 1 kHz timebase */
{
    TF2 = 0;
    tick++;
    t2_acc += WG_T2_REM;  /* the next period: base or base + 1 counts, exact 1 ms on average */
    if (t2_acc >= WG_T2_DEN) {
        t2_acc -= WG_T2_DEN;
        RCAP2L = RELOAD(WG_T2_BASE + 1) & 0xFF;
        RCAP2H = RELOAD(WG_T2_BASE + 1) >> 8;
    } else {
        RCAP2L = RELOAD(WG_T2_BASE) & 0xFF;
        RCAP2H = RELOAD(WG_T2_BASE) >> 8;
    }
    if ((uint16_t)((uint16_t)tick - checkin) <= WG_WD_CHECKIN_MS)
        WDTCN = 0xA5;  /* the executive is alive: service the watchdog */
}

void pca_isr(void) __interrupt(9)    /* encoder edges (channel A both edges, B = direction) */
{
    if (CCF2) {
        CCF2 = 0;
        if (P0_6 == P1_6) wg_mbox.enc_left--; else wg_mbox.enc_left++;
    }
    if (CCF3) {
        CCF3 = 0;
        if (P0_7 == P1_7) wg_mbox.enc_right--; else wg_mbox.enc_right++;
    }
    CF = 0;
}

/* ---- helpers ---- */
static uint32_t now_tick(void)
{
    uint32_t a;
    EA = 0;
    a = tick;
    EA = 1;
    return a;
}

static uint16_t t2_now(void)
{
    uint8_t h, l;
    do {
        h = TH2;
        l = TL2;
    } while (h != TH2);
    return ((uint16_t)h << 8) | l;
}

static void check_in(void)
{
    EA = 0;
    checkin = (uint16_t)tick;
    EA = 1;
}

/* parse the ring up to (not including) index stop, judging leader states against t_ms */
static void parse_until(uint8_t stop, uint32_t t_ms)
{
    while (rx_tail != stop) {
        wg_radio_byte(wg_ring[rx_tail], t_ms);
        rx_tail++;
    }
}

static uint8_t pwm_byte(float d, uint8_t *on)
{
    float m = d < 0.0f ? -d : d;
    uint16_t n = (uint16_t)(m * 256.0f + 0.5f);  /* duty in 1/256 */
    *on = n != 0;
    return n >= 256 ? 0 : (uint8_t)(256 - n);    /* (256 - PCA0CPHn) / 256 = duty */
}

static void set_duty(float dl, float dr)
{
    uint8_t cph, on;
    cph = pwm_byte(dl, &on);
    PCA0CPH0 = cph;
    PCA0CPM0 = on ? 0x42 : 0x00;  /* ECOM | PWM, or off (output low) */
    P1_2 = dl > 0.0f;  /* IN1 left forward */
    P1_3 = dl < 0.0f;  /* IN2 left reverse */
    cph = pwm_byte(dr, &on);
    PCA0CPH1 = cph;
    PCA0CPM1 = on ? 0x42 : 0x00;
    P1_4 = dr > 0.0f;  /* IN3 right forward */
    P1_5 = dr < 0.0f;  /* IN4 right reverse */
}

static uint8_t osc_init(void)
{
    uint16_t i;
#if WG_XTAL
    OSCXCN = 0x67;                 /* crystal oscillator mode, XFCN = 111 (f > 6.7 MHz) */
    for (i = 0; i < 300; i++)      /* > 1 ms at the 2 MHz reset clock before polling XTLVLD */
        ;
    for (i = 0; i < WG_XTAL_POLLS && !(OSCXCN & 0x80); i++)
        ;
    OSCICN = 0x88;                 /* missing-clock detector on, SYSCLK = external crystal */
    /* If the crystal never reported valid (s51 does not model it), it is selected all the
     * same: a dead crystal trips the missing-clock detector, the next boot's RSTSRC says so. */
    return (OSCXCN & 0x80) ? 0 : 0x80;
#else
    OSCICN = 0x87;                 /* missing-clock detector on, internal oscillator, 16 MHz */
    for (i = 0; i < WG_XTAL_POLLS && !(OSCICN & 0x10); i++)  /* IFRDY */
        ;
    return (OSCICN & 0x10) ? 0 : 0x80;
#endif
}

static void board_init(void)
{
    XBR0 = WG_XBR0;
    XBR1 = WG_XBR1;
    XBR2 = WG_XBR2;
    PRT0CF = 0x34;  /* push-pull: P0.2 TX0, P0.4 CEX0, P0.5 CEX1 */
    PRT1CF = 0x3E;  /* push-pull: P1.1 TRIG, P1.2..P1.5 IN1..IN4 */
    PRT2CF = 0xFF;  /* mark port */
    PRT3CF = 0x01;  /* LED */
    P1 = 0xC1;      /* inputs (P1.0, P1.6, P1.7) high, outputs low: motors coasting */
    P3_0 = 0;

    /* Timer0: mode 1, gated by /INT0; Timer1: mode 2 (baud); all three timers on SYSCLK */
    TMOD = 0x29;
    CKCON = 0x38;   /* T2M | T1M | T0M */
    TH1 = WG_TH1;
    TL1 = WG_TH1;
#if WG_SMOD
    PCON |= 0x80;
#endif
    TR1 = 1;
    SCON = 0x50;    /* UART0 mode 1, 8N1, receive enabled */
    IT0 = 1;        /* /INT0 falling edge */
    ET0 = 1;
    ES = 1;

    /* Timer2: 16-bit auto-reload timebase */
    T2CON = 0x00;
    RCAP2L = RELOAD(WG_T2_BASE) & 0xFF;
    RCAP2H = RELOAD(WG_T2_BASE) >> 8;
    TL2 = RCAP2L;
    TH2 = RCAP2H;
    ET2 = 1;
    TR2 = 1;

    /* PCA0 on SYSCLK/12: modules 0/1 PWM (off until the first duty), 2/3 capture both edges */
    PCA0MD = 0x00;
    PCA0CPM0 = 0x00;
    PCA0CPM1 = 0x00;
    PCA0CPM2 = 0x31;  /* CAPP | CAPN | ECCF */
    PCA0CPM3 = 0x31;
    PCA0CN = 0x40;    /* CR: run */
    EIE1 |= 0x08;     /* EPCA0 */
}

void main(void)
{
    uint32_t next, cycle_tick, t_judge, echo_ticks, t_next;
    uint16_t trig_tick, c0;
    uint8_t stuck, rs, stop, echo_mark_tick, ahead;

    WDTCN = 0x07;   /* watchdog interval 4^(3+7) SYSCLK */
    WDTCN = 0xFF;   /* and locked on: it cannot be disabled any more */
    rs = RSTSRC;
    if ((rs & 0x02) || wg_status.version != WG_INTERFACE_VERSION) {  /* power-on: counters from 0 */
        uint8_t i;
        for (i = 0; i < sizeof(wg_status_t); i++)
            ((volatile __xdata uint8_t *)&wg_status)[i] = 0;
        wg_status.version = WG_INTERFACE_VERSION;
    }
    if (rs & 0x08)
        wg_status.wdt_resets++;
    rs |= osc_init();
    wg_status.reset_source = rs;
    wg_status.k = 0;
    board_init();
    wg_fw_init();
    wg_radio_init();
    nav.enc_left = wg_mbox.enc_left;
    nav.enc_right = wg_mbox.enc_right;
    rx_head = rx_tail = 0;
    checkin = 0;
    EA = 1;

    next = now_tick() + 1;
    t_next = 0;
    for (;;) {
        /* ---- idle until k T: bytes now belong to cycle k (judged against its t) ---- */
        t_judge = t_next;  /* the coming cycle's t = k T */
        while ((int32_t)(now_tick() - next) < 0) {
            check_in();
            parse_until(rx_head, t_judge);
        }
        cycle_tick = next;
        next += WG_T_MS;
        check_in();
        WG_PHASE(WG_MARK_CYCLE);
#ifdef WG_TEST_HOOKS
        if (wg_test_hang == 1)
            for (;;)
                ;  /* a hung cycle: the watchdog must reset the part */
#endif
        /* ---- trigger: 10 us pulse, Timer0 armed (gated by the echo) ---- */
        TR0 = 0;
        TH0 = 0;
        TL0 = 0;
        TF0 = 0;
        t0_hi = 0;
        echo_done = 0;
        wg_stop = 0;
        IE0 = 0;
        TR0 = 1;
        c0 = TL2;
        P1_1 = 1;
        while ((uint8_t)(TL2 - c0) < WG_TRIG_COUNTS)
            ;
        P1_1 = 0;
        stuck = TL0 != 0 || TH0 != 0;  /* the echo line was high before the ping */
        if (stuck) {
            TR0 = 0;
            wg_status.echo_stuck++;
        } else {
            IE0 = 0;
            EX0 = 1;
        }
        trig_tick = (uint16_t)now_tick();
        WG_PHASE(WG_MARK_TRIGGER);
        /* ---- the previous cycle's background, now in the echo wait: weight layer and
         * this cycle's prediction (the echo, if it comes meanwhile, is held by Timer0) ---- */
        wg_fw_background();
        check_in();
        /* the state the cycle changes, copied now for the no-echo branch computed ahead (it is the same
         * at the ahead point: nothing in the echo wait changes it), so that the branch does not copy it */
        wg_fw_save(0);
        WG_PHASE(WG_MARK_WAIT);
        /* ---- echo wait: parse the UART meanwhile ---- */
        ahead = 0;
        for (;;) {
            uint16_t waited = (uint16_t)now_tick() - trig_tick;
            if (echo_done || waited >= WG_ECHO_TIMEOUT_MS)
                break;
            check_in();
            parse_until(rx_head, t_judge);
            if (ahead)
                continue;
#if WG_CALIB && WG_PRE
            /* the aids' leader part for the newest frame, ahead of the echo (abandoned if the echo comes
             * meanwhile); none in the last WG_PRE_MS before the ahead point, which it would delay */
            if (waited < WG_AHEAD_MS - WG_PRE_MS)
                wg_fw_pre();
#endif
            if (!echo_done && (uint16_t)((uint16_t)now_tick() - trig_tick) >= WG_AHEAD_MS) {
                /* No echo yet, WG_AHEAD_MS after the trigger: compute the no-echo branch now, on
                 * the mailbox and the radio state of this moment, so that the timeout only has to
                 * write the duties (the 2 ms after a 98 ms timeout hold no compute). If an echo
                 * still comes, the state is restored and the cycle computed on it. */
                WG_PHASE(WG_MARK_AHEAD);
                EA = 0;
                wg_xcopy(&nav, (WG_XDATA void *)&wg_mbox, sizeof nav);
                EA = 1;
                ahead = 1;
                if (!wg_fw_cycle(0, &nav)) {
                    wg_fw_save(1);  /* the echo came meanwhile: abandoned at the next step, state restored */
                    ahead = 0;
                }
                check_in();
                WG_PHASE(WG_MARK_WAIT);
            }
        }
        EX0 = 0;
        TR0 = 0;
        if (echo_done) {
            echo_ticks = echo_count;
            stop = echo_head;  /* bytes after the echo's fall belong to the next cycle */
            if (echo_ticks == 0 || echo_ticks > WG_ECHO_MAX_COUNTS) {
                echo_ticks = 0;
                wg_status.echo_timeouts++;
            }
        } else {
            echo_ticks = 0;
            stop = rx_head;
            if (!stuck)
                wg_status.echo_timeouts++;
        }
        parse_until(stop, t_judge);
        echo_mark_tick = (uint8_t)now_tick();
        c0 = t2_now();
        WG_PHASE(WG_MARK_ECHO);
#ifdef WG_TEST_HOOKS
        if (wg_test_hang == 2) {  /* a 40 ms stall without parsing: the UART ring overflows */
            wg_test_hang = 0;
            trig_tick = (uint16_t)now_tick();
            while ((uint16_t)((uint16_t)now_tick() - trig_tick) < 40)
                check_in();
        }
#endif
        if (ahead && echo_ticks) {
            wg_fw_save(1);  /* an echo after all: forget the no-echo branch */
            ahead = 0;
        }
        if (!ahead) {
            /* ---- the mailbox, once ---- */
            EA = 0;
            wg_xcopy(&nav, (WG_XDATA void *)&wg_mbox, sizeof nav);  /* nav = wg_mbox, a quarter of memcpy's time */
            EA = 1;
            check_in();
            /* ---- compute up to the duties ---- */
            wg_stop = 0;  /* not abandoned: the echo's interrupt is off (EX0 = 0) */
            wg_fw_cycle(echo_ticks, &nav);
        }
        set_duty(wg_out.dl, wg_out.dr);
        P3_0 = wg_out.mode == WG_FAILSAFE;
        {
            /* SYSCLK cycles, +-1 per ms (a sum, not a product: no 32-bit multiply in flash): the ticks since
             * the ECHO mark times the period plus Timer2's signed difference (it reloads once a tick, so it is
             * below c0 when a tick came after it; read unsigned, that added 65,536 counts, 2.96 ms) */
            uint32_t clocks = (uint32_t)(int32_t)(int16_t)(t2_now() - c0);
            uint8_t ms = (uint8_t)now_tick() - echo_mark_tick;
            while (ms--)
                clocks += WG_T2_BASE;
            wg_log.compute_clocks = clocks;
        }
        wg_log.flags = (echo_ticks ? 0 : WG_LOG_ECHO_TIMEOUT) | (stuck ? WG_LOG_ECHO_STUCK : 0);
        if ((uint32_t)(now_tick() - cycle_tick) >= WG_T_MS) {
            wg_status.deadline_overruns++;  /* duties out after the period: Python's tof + compute > T */
            wg_log.flags |= WG_LOG_OVERRUN;
        }
        WG_PHASE(WG_PH_OUTPUT);
        check_in();
        /* ---- the log of this cycle ---- */
        {
            float vu, va;
            wg_log.k = wg_out.k;
            wg_log.echo_ticks = echo_ticks;
            wg_log.mode = wg_out.mode;
            wg_log.event = wg_out.event;
            wg_log.nav_seq = nav.seq;
            wg_log.flags |= (wg_out.valid ? WG_LOG_VALID : 0) | (wg_out.rejected ? WG_LOG_REJECTED : 0);
            wg_log_cycle(&wg_log);
            if (wg_out.valid) {
                wg_akf_variances(&vu, &va);
                wg_log.var_u = vu;
                wg_log.var_a = va;
            }
        }
        wg_log.q_scale = wg_out.q_scale;  /* the Q scale of this cycle's prediction */
        wg_status.k++;
        t_next += WG_T_MS;
        check_in();
        WG_PHASE(WG_MARK_IDLE);
    }
}
