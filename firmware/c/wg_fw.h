/*
 * The flight firmware around the compute (wg.h): the per-cycle twin of
 * wingguard.firmware.wingman.WingmanFirmware.cycle (wg_fw.c), the XBee
 * receiver (wg_xbee.c) and the records the board and the PIL harness see
 * (wg_board.h).
 */
#ifndef WG_FW_H_INCLUDED
#define WG_FW_H_INCLUDED

#include "wg.h"
#include "wg_board.h"

#ifdef __SDCC
#define WG_VOLATILE volatile
#else
#define WG_VOLATILE
#endif

/* a decoded leader state (radio payload v2) */
typedef struct {
    uint8_t valid;
    uint32_t t_ms;
    float x, y, heading, speed, accel;
    uint8_t maneuver;
    uint16_t seq;
} wg_leader_t;

/* the records at their fixed XRAM addresses (wg_board.h); the build checks that the
 * linker's own XRAM ends below WG_RING_ADDR */
#ifdef __SDCC
#define wg_status (*(__xdata volatile wg_status_t *)WG_STATUS_ADDR)
#define wg_log (*(__xdata volatile wg_log_t *)WG_LOG_ADDR)
#define wg_mbox (*(__xdata volatile wg_mbox_t *)WG_MBOX_ADDR)
#define wg_ring ((__xdata volatile uint8_t *)WG_RING_ADDR)
#else
extern wg_status_t wg_status;  /* host builds (tests of the parser) */
extern wg_log_t wg_log;
#endif
extern WG_XDATA wg_leader_t wg_leader;   /* the accepted leader state (newest) */

/* XBee receiver: one UART byte; a completed leader state is judged against cycle time t_ms */
void wg_radio_init(void);
void wg_radio_byte(uint8_t b, uint32_t t_ms);
uint16_t wg_crc16(const WG_XDATA uint8_t *p, uint8_t len);

/* the cycle, after the echo (steps 1-6 of WingmanFirmware.cycle, up to the duties) */
void wg_fw_init(void);
/* returns 0 if wg_stop (the echo, when computing ahead) was set meanwhile: state to restore */
uint8_t wg_fw_cycle(uint32_t echo_ticks, const WG_XDATA wg_mbox_t *nav);
void wg_fw_background(void);
void wg_fw_pre(void);  /* in the echo wait: the aids' leader part for the newest frame, if due (WG_PRE) */
void wg_fw_save(uint8_t restore);  /* all state the cycle changes: 0 saves, 1 restores */
void wg_log_cycle(WG_XDATA WG_VOLATILE wg_log_t *log);

#endif
