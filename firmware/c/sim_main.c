/*
 * s51 harness: the firmware's cycle with its inputs and outputs in XRAM.
 *
 * The Python driver (wingguard.mcu.sim) stops the simulator at every phase
 * mark (an event breakpoint on writes to the phase port, P1), pokes the
 * next cycle's inputs into wg_in at the WG_PH_WAIT stop, and reads wg_out
 * there (it then holds the previous cycle's results). On the board,
 * wg_in would be filled by the echo timer capture, the UART ISR's XBee
 * frame parser and the odometry/navigation drivers.
 */
#include <C8051F000.h>
#include "wg.h"

__xdata wg_in_t wg_in;  /* the records of wg.h */
__xdata wg_out_t wg_out;

void main(void)
{
    WDTCN = 0xDE;  /* watchdog off (C8051F0xx unlock sequence) */
    WDTCN = 0xAD;
    wg_init();
    for (;;) {
        WG_PHASE(WG_PH_WAIT);           /* trigger the ranger; inputs arrive */
#if WG_CALIB && WG_PRE && defined(WG_HARNESS_PRE)
        /* the test build: the calibrated aids' leader part computed ahead, as in the flight image's echo wait */
        if (wg_in.flags & WG_IN_LEADER)
            wg_radio_pre((int32_t)(wg_now_ms - wg_in.leader_ms));
#endif
        wg_aids();       /* during the echo wait */
        wg_on_echo();    /* echo in -> duties out */
        WG_PHASE(WG_PH_OUTPUT);
        wg_background();         /* layer now, prediction for the next cycle */
    }
}
