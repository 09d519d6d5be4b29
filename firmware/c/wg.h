/*
 * wingguard wingman flight computer: the per-cycle compute, in portable C
 * for SDCC's mcs51 target (C8051F015 class: CIP-51, 32 KB flash, 256 B
 * internal RAM + 2 KB XRAM).
 *
 * The Python package is the reference; every routine here names the Python
 * function it mirrors:
 *
 *   wg_aids_*      wingguard.firmware.aids.radio_aids
 *   wg_akf_*       wingguard.estimation.kf.KalmanFilter.step (predict, range
 *                  update with NIS gate, Joseph form, _censored_update,
 *                  _speed_update) and
 *                  wingguard.estimation.akf.AdaptiveKalmanFilter
 *                  ._after_update_fast (range-only weight layer, M = 3,
 *                  forgetting with the p_max bound, smoothed detector,
 *                  Q scale)
 *   wg_guard_*     wingguard.guard.logic.Guard.update
 *   wg_ap_*        wingguard.control.autopilot.Autopilot
 *   wg_mix         wingguard.control.mixing.mix + motor_map.duty_for_speed
 *
 * Arithmetic is float32 (SDCC's float). Time is kept as integer
 * milliseconds, the way a 1 kHz timer tick and the radio payload's ms time
 * stamp give it to the firmware: no float time, so no rounding at the
 * guard's dwell and timeout comparisons. No dynamic memory: all state is
 * static (XRAM under --model-large).
 *
 * The parameters come from wg_params.h, generated from a scenario by
 * wingguard.mcu (firmware/c/default/wg_params.h is the `paper` / `akf-radio-tobit` one).
 */
#ifndef WG_H_INCLUDED
#define WG_H_INCLUDED

#include <stdint.h>
#include <wg_params.h> /* from the include path: the build's generated one (default/ for the paper scenario) */

/* storage of the state and of the I/O records: XRAM on the 8051 */
#ifdef __SDCC
#define WG_XDATA __xdata
#else
#define WG_XDATA
#endif

/* ---- guard modes (wingguard.types.Mode) -------------------------------- */
#define WG_FORMATION 0
#define WG_EVADE 1
#define WG_FAILSAFE 2
#define WG_RECOVER 3  /* range lost, radio fresh: closing in on the radio range (docs/outage.md) */

/* ---- guard events: the transition made this cycle, and why ------------- */
#define WG_EV_NONE 0
#define WG_EV_EVADE_THRESHOLD 1   /* r_hat <= r_warn */
#define WG_EV_EVADE_PREDICTIVE 2  /* predicted r <= r_warn */
#define WG_EV_RELEASE 3           /* EVADE -> FORMATION */
#define WG_EV_FS_NO_ESTIMATE 4    /* -> FAILSAFE: no range estimate yet */
#define WG_EV_FS_NO_RANGE 5       /* -> FAILSAFE: range_timeout */
#define WG_EV_FS_VARIANCE 6       /* -> FAILSAFE: var_r > var_bound */
#define WG_EV_FS_NO_RADIO 7       /* -> FAILSAFE: radio_timeout */
#define WG_EV_FS_CLEARED 8        /* FAILSAFE -> FORMATION */
#define WG_EV_RECOVER 9           /* -> RECOVER: recovering on radio range */
#define WG_EV_ECHOES_BACK 10      /* RECOVER -> FORMATION */
#define WG_EV_EVADE_RADIO 11      /* closing on radio range: predicted <= r_warn (track lost) */
#define WG_EV_RELEASE_RADIO 12    /* EVADE -> FORMATION on the radio range (track lost) */
#define WG_CENSOR_PINGS 3         /* pings in a row without an echo taken: nothing confirmed within reach */

/* ---- input flags --------------------------------------------------------- */
#define WG_IN_Z 0x01       /* a range measurement arrived this cycle */
#define WG_IN_ZU 0x02      /* a radio-aided relative speed is available */
#define WG_IN_LEADER 0x04  /* at least one leader frame was ever received */
#define WG_IN_TIMEOUT 0x08 /* the echo wait ran to its timeout (no echo at all): the Tobit update's cue */

/* What one cycle's drivers hand the compute (the ports of
 * wingguard.firmware.ports, after the echo timer and the XBee frame parser). */
typedef struct {
    uint8_t flags;       /* WG_IN_* */
    float z;             /* m, range referred to the trigger time */
    float c;             /* m/s^2, known relative acceleration (radio aids) */
    float zu;            /* m/s, radio-aided relative speed */
    uint32_t leader_ms;  /* ms, time stamp of the last leader frame */
    float lx, ly;        /* m, leader position (payload float32) */
    float lheading;      /* rad */
    float lspeed;        /* m/s */
    float laccel;        /* m/s^2, leader commanded acceleration */
    float x, y;          /* m, own position fix */
    float heading;       /* rad, own heading sensor */
    float own_speed;     /* m/s, wheel odometry */
    float own_accel;     /* m/s^2, own predicted acceleration */
    float r_aid;         /* m, range used by the aids' geometric term */
    float c_out;         /* m/s^2, the known input at the trigger, for a-hat (WG_C_OUT: input_split / own_accel) */
    float r_u;           /* (m/s)^2, this cycle's speed variance (WG_BEARING: speed_var_model "bearing") */
} wg_in_t;

/* What one cycle decided (the firmware's CycleLog). */
typedef struct {
    float r, u, a;       /* estimate: m, m/s, m/s^2 (NaN-free: see valid) */
    float var_r;         /* m^2 */
    float v, w;          /* m/s, rad/s: autopilot command */
    float vl, vr;        /* m/s: wheel speed targets */
    float dl, dr;        /* PWM duty per wheel, [-1, 1] */
    float aid_c;         /* m/s^2: radio_aids' c */
    float aid_zu;        /* m/s: radio_aids' zu (if aid_fresh) */
    float q_scale;       /* next step's Q scale */
    uint8_t valid;       /* estimator initialized */
    uint8_t mode;        /* WG_FORMATION | WG_EVADE | WG_FAILSAFE */
    uint8_t event;       /* WG_EV_* */
    uint8_t rejected;    /* the range measurement was gated out */
    uint8_t aid_fresh;   /* radio data fresh enough for aids */
    uint8_t rejected_u;  /* the speed measurement was gated out */
    uint32_t k;          /* cycle counter */
    float aid_c_out;     /* m/s^2: radio_aids' c at the trigger (WG_C_OUT; = aid_c otherwise) */
    float aid_ru;        /* (m/s)^2: the speed's variance from the bearing (WG_BEARING; WG_R_U otherwise) */
} wg_out_t;

/* ---- phases (each a GPIO mark on the board, an s51 breakpoint here) ----- */
#define WG_PH_WAIT 0x10       /* cycle start: drivers have filled the input */
#define WG_PH_AIDS 0x11       /* radio aids (during the echo wait) */
#define WG_PH_BEARING 0x12    /* line of sight to the leader (during the echo wait) */
#define WG_PH_UPDATE 0x13     /* echo in: range + speed update */
#define WG_PH_GUARD 0x14
#define WG_PH_AUTOPILOT 0x15
#define WG_PH_MIX 0x16
#define WG_PH_OUTPUT 0x17     /* duties written: harness bookkeeping */
#define WG_PH_LAYER 0x18      /* weight layer + detector + Q scale */
#define WG_PH_PREDICT 0x19    /* time update for the next cycle */

#if defined(WG_PHASE_PORT) && defined(__SDCC)
/* timing build: each phase writes its id to a port (a scope/logic-analyzer pin
 * on the board; an s51 event breakpoint in the simulator) */
__sfr __at(WG_PHASE_PORT) wg_phase_port;
#define WG_PHASE(id) (wg_phase_port = (id))
#else
#define WG_PHASE(id) /* nothing */
#endif

/* The cycle's input and output records: one of each, global (the image that
 * links the compute defines them: sim_main.c or wg_fw.c). Globals, not pointer
 * parameters: with --stack-auto every access through a parameter reloads it
 * from the stack, and flash is the scarce resource. */
extern WG_XDATA wg_in_t wg_in;
extern WG_XDATA wg_out_t wg_out;

/* ---- the cyclic executive's compute ------------------------------------ */
void wg_init(void);
/* during the echo wait: radio aids (c, zu) and the bearing to the leader */
void wg_aids(void);
/* echo in -> duty out: the critical path after the echo; 0 if abandoned (wg_stop) */
uint8_t wg_on_echo(void);

/* Set by the echo's interrupt while the no-echo branch is computed ahead (wg_main.c; 0 in the vector
 * harness): the compute checks it between its steps and returns early, the caller restores the state
 * and computes the cycle on the echo. */
#ifdef __SDCC
extern volatile __data uint8_t wg_stop;
#else
extern volatile uint8_t wg_stop;
#endif
/* after the duties are out: layer for this cycle, predict for the next */
void wg_background(void);

/* ---- blocks (also callable one by one) ---------------------------------- */
void wg_akf_init(void);
void wg_akf_predict(void);
uint8_t wg_akf_update(uint8_t have_z, float z, float c, uint8_t have_zu, float zu);
void wg_akf_layer(void);
void wg_akf_estimate(void);
void wg_akf_variances(float *var_u, float *var_a);
float wg_akf_q_scale(void);

void wg_guard_init(void);
/* also reads wg_radio_r (valid if wg_out.aid_fresh) and wg_timeouts */
uint8_t wg_guard_update(uint32_t t_ms, uint8_t valid, float r, float u, float a, float var_r,
                        uint32_t range_age_ms, int32_t radio_age_ms);
uint8_t wg_guard_mode(void);

void wg_ap_init(void);
void wg_ap_bearing(uint8_t leader);
void wg_ap_command(uint8_t mode, uint8_t ev, uint8_t leader, float age);  /* -> wg_out.v, wg_out.w */
uint8_t wg_track_lost(void);  /* filter running, no accepted range for range_timeout or var_r > var_bound */

/* this cycle's line of sight from the radio aids (wg_aids.c): bearing and squared distance to the
 * predecessor's extrapolated position, valid if wg_out.aid_fresh; wg_radio_r is its root (wg_ap_bearing) */
extern WG_XDATA float wg_beta, wg_d2, wg_radio_r;
extern WG_XDATA uint8_t wg_timeouts;  /* pings in a row without an echo for the filter (wg_cycle.c) */

uint8_t wg_radio_aids(uint8_t leader, int32_t age_ms, float *c, float *zu);

float wg_duty_for_speed(float v);
void wg_mix(float v, float w);

float wg_wrap(float angle);
float wg_root(float x);  /* square root, float32-exact enough (wg_control.c) */
float wg_pade(float x);  /* e^x for |x| <~ 1: the (2,2) Pade approximant (wg_akf.c; firmware.aids.exp_lag) */

#if WG_CALIB
/* the calibrated radio aids (docs/akf.md section 10.4) replace wg_aids.c's radio_aids: wg_akf.c, on its
 * float machine (LeaderZOH, the turn, the split c / c_out, the bearing's speed variance) */
void wg_own_mean(float v_read, float x_tof);  /* own_accel = "period-mean": the held c after the command */
#if WG_PRE
/* the leader's part of the aids for the frame in wg_in's leader fields, ahead of the echo (bit for bit what the
 * echo path would compute; kept for that frame, cycle and LeaderZOH state); due: not yet computed for them */
void wg_radio_pre(int32_t age_ms);
uint8_t wg_radio_pre_due(uint32_t leader_ms);
void wg_radio_pre_reset(void);  /* a new cycle: nothing computed ahead for it yet */
extern WG_XDATA uint32_t wg_now_ms;  /* ms, this cycle's t = k T (wg_cycle.c) */
#endif
#endif
float wg_clamp(float v, float lo, float hi);  /* (wg_control.c) */

/* n (1..255) bytes from XRAM to XRAM (wg_cycle.c): memcpy's bytes at a quarter of its time */
void wg_xcopy(WG_XDATA void *dst, const WG_XDATA void *src, uint8_t n);
/* state copies for the compute-ahead of the no-echo branch: 0 saves, 1 restores */
void wg_xfer(WG_XDATA void *live, WG_XDATA void *saved, uint8_t n, uint8_t restore);
void wg_akf_save(uint8_t restore);
void wg_guard_save(uint8_t restore);
void wg_ap_save(uint8_t restore);
void wg_cycle_save(uint8_t restore);

#endif
