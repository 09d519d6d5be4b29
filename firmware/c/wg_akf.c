/*
 * The AKF: the 3-state KF of wingguard.estimation.kf plus the adaptive
 * transversal weight layer of wingguard.estimation.akf, in the default
 * configuration (`akf` / `akf-radio`: coupling "qscale", range-only layer,
 * M = 3, smoothed detector).
 *
 *   X_{k|k-1} = Phi X_{k-1|k-1} + G c_{k-1}          (c held over the period)
 *   P_{k|k-1} = Phi P Phi' + s_k Q
 *   y = z - H X ; S = H P H' + R ; gate: y^2/S > gate (at most MAX_REJECTS in a row)
 *   K = P H' / S ; X = X + K y ; P = (I-KH) P (I-KH)' + K R K'   (Joseph form)
 *   speed: the same with H = e_1 and R_u
 *   timeout (WG_CENSOR): the Tobit update "z > reach" (censored_update below)
 *   layer: nu = r - B'W ; g = P^w B ; s = B'g + xi ; K^w = g/s ;
 *          W += K^w nu ; P^w -= K^w g' ; P^w /= lambda while tr P^w < p_max
 *          -- computed in difference coordinates (see wg_akf_layer): the
 *          regressors are three nearly equal ranges, so in the Python's
 *          coordinates P^w has its smallest eigenvalue at ~1e-7 of its trace,
 *          float32's resolution, and g = P^w B is a cancellation of entries
 *          ~1 down to ~1e-4. With D = A B = [b0, b0 - b1, b1 - b2]' (exact
 *          in float32: Sterbenz), V = A^-T W and P^v = A^-T P^w A^-1 the
 *          same recursion holds with D, V, P^v in place of B, W, P^w, and
 *          the well-determined common-mode direction is the coordinate v0.
 *   detector: nubar += beta (nu - nubar) ; m += alpha (nu^2 - m) ;
 *             ratio = nubar^2 / (g m) ; s_{k+1} = clip(s_min + slope (ratio - 1))
 *
 * The covariance is kept as its six unique entries, like the Python.
 */
#include <math.h>
#include <string.h>
#include <stddef.h>
#include "wg.h"

/* Symmetric 3x3 matrices are kept as their six unique entries 00 01 02 11 12 22;
 * the loops below run over them with these index tables (flash is the scarce
 * resource: one loop body instead of six unrolled float expressions). */
static const uint8_t I6[6] = {0, 0, 0, 1, 1, 2};
static const uint8_t J6[6] = {0, 1, 2, 1, 2, 2};
static const uint8_t SYM[9] = {0, 1, 2, 1, 3, 4, 2, 4, 5};
static const int8_t Q0[6] = {3, -2, -1, 2, 1, 1};  /* A^-T A^-1 (wg_akf_init) */

typedef struct {
    float x[3];                         /* r (m), u (m/s), a or residual a (m/s^2) */
    float p[6];                         /* P */
    float c;                            /* m/s^2, known input of this step */
    float q_scale;                      /* s_k */
    float ratio;                        /* detector statistic */
    /* weight layer: B = [b0 b1 b2] (most recent first); V = A^-T W and
     * P^v = A^-T P^w A^-1 in the difference coordinates D = A B; detector */
    float b[3];
    float w[3];                         /* V */
    float q[6];                         /* P^v */
    float nb;                           /* EWMA of the weight innovation */
    float m;                            /* long-memory mean of nu^2 */
    uint8_t m_valid;                    /* m holds a value (Python: m is not NaN) */
    uint8_t hist;                       /* past estimates in B (0..3) */
    uint8_t initialized;
    uint8_t rejected;
    uint8_t consecutive;
    uint8_t rejected_u;                 /* this cycle's speed measurement was gated out */
    uint8_t consecutive_u;
} wg_akf_t;

/* ---- a float machine for the straight-line arithmetic (flash is the scarce resource) ----
 * SDCC spends 40-70 B of flash on each float operation written in C (operand loads from XRAM, pushes
 * for the reentrant call, the result's store); a program for this machine spends 3: one byte for the
 * operation and the destination, one for each operand. Its registers are one XRAM block: temporaries,
 * the constants (copied from flash at init) and the filter state F, all float32; each instruction
 * calls the same SDCC routine the C expression would (__fsadd, __fssub, __fsmul, __fsdiv) on the same
 * operands in the same order, so the results are the C's bit for bit (mcu.ref32 re-runs them). */
enum {
    /* temporaries */
    RT0, RT1, RT2, RT3, RT4, RT5, RT6, RT7,
    /* constants (VK below, in this order) */
    KT, KH, KQ00, KQ01, KQ02, KQ11, KQ12, KQ22,
#if WG_CENSOR
    KR, KREACH, KHALF, KM128, KONE, KP, KB1, KB2, KB3, KB4, KB5, KK, KK2,
#endif
    /* the filter state: wg_akf_t's floats */
    FX0, FX1, FX2, FP0, FP1, FP2, FP3, FP4, FP5, FC, FQS
};
#define NK (FX0 - KT)
static __code const float VK[NK] = {
    WG_T, WG_H, WG_Q00, WG_Q01, WG_Q02, WG_Q11, WG_Q12, WG_Q22,
#if WG_CENSOR
    WG_R, WG_CENSOR_REACH, WG_CENSOR_HALF_TOF, -0.0078125f, 1.0f, WG_TOBIT_P,
    WG_TOBIT_B1, WG_TOBIT_B2, WG_TOBIT_B3, WG_TOBIT_B4, WG_TOBIT_B5, WG_TOBIT_K, WG_TOBIT_K2,
#endif
};
#if WG_CALIB || WG_JUMP
/* the calibrated inputs' constants (docs/akf.md section 10.4): sources only, so past register 63 */
static __code const float VK2[] = {
    WG_ZOH_DT, WG_DECAY_K, 12.0f, 6.0f, 0.5f, 1.0f, WG_INV_WHEEL_TAU, WG_T_PER_TAU, 0.001f, WG_JUMP_K, WG_SV,
    WG_R_U, WG_POS_VAR, 0.0f, WG_INV_T,
};
#endif
#if WG_CALIB || WG_JUMP
struct zoh {                            /* firmware.aids.LeaderZOH's state */
    float e, w, an, dv, am;             /* the gap at the newest stamp, yaw rate; at(age): a now, dv, a mean */
    float h, spare, cmd;                /* its heading and command (copied as S's lh, ls, la) */
    uint32_t t_ms;                      /* its stamp */
    uint8_t valid, pad[3];
};
#endif
struct vregs {
    float t[KT];                        /* temporaries */
    float k[NK];                        /* constants */
    wg_akf_t f;                         /* the filter (its floats from register FX0 on) */
#if WG_CALIB || WG_JUMP
    uint8_t pad;                        /* the registers below start on a float */
    struct zoh z;                       /* firmware.aids.LeaderZOH (not reset with the filter) */
    struct {                            /* this cycle's inputs of the programs (sources only) */
        float lx, ly, lh, ls, la, x, y, hd, os, oa, ra;  /* wg_in's lx .. r_aid, in its order */
        float age, ch, sh, beta, cl, sl, cw, sw;  /* age s, the line of sight's cosines and sines */
        float vl, vr, vread, xtof;      /* own_mean: the new wheel targets (wg_out's order), the read, tof/tau */
        float pdx, pdy, pvl, ph;        /* the leader's part (aids_leader): its position, speed, heading now */
    } s;
    float k2[sizeof VK2 / sizeof(float)];
#endif
};
static WG_XDATA struct vregs V;
#define F V.f
#if WG_CALIB || WG_JUMP
#define RG(m) ((uint8_t)(offsetof(struct vregs, m) / 4))  /* the register of a float member of V */
#define K2(i) (RG(k2) + (i))                               /* VK2[i] */
#define KZDT K2(0)
#define KDEC K2(1)
#define K12 K2(2)
#define K6 K2(3)
#define K05 K2(4)
#define K1 K2(5)
#define KITAU K2(6)
#define KTT K2(7)
#define KMS K2(8)
#define KJUMP K2(9)
#define KSV K2(10)
#define KRU K2(11)
#define KPV K2(12)
#define KZERO K2(13)
#define KIT K2(14)
#define ZE RG(z.e)
#define ZW RG(z.w)
#define ZAN RG(z.an)
#define ZDV RG(z.dv)
#define ZAM RG(z.am)
#define ZCMD RG(z.cmd)
#define ZH RG(z.h)
#define SLX RG(s.lx)
#define SLY RG(s.ly)
#define SX RG(s.x)
#define SY RG(s.y)
#define SHD RG(s.hd)
#define SCH RG(s.ch)
#define SSH RG(s.sh)
#define SBETA RG(s.beta)
#define SLH RG(s.lh)
#define SLS RG(s.ls)
#define SLA RG(s.la)
#define SOS RG(s.os)
#define SOA RG(s.oa)
#define SAGE RG(s.age)
#define SCL RG(s.cl)
#define SSL RG(s.sl)
#define SCW RG(s.cw)
#define SSW RG(s.sw)
#define SRA RG(s.ra)
#define SVL RG(s.vl)
#define SVR RG(s.vr)
#define SVREAD RG(s.vread)
#define SXTOF RG(s.xtof)
#define SPDX RG(s.pdx)
#define SPDY RG(s.pdy)
#define SPH RG(s.ph)
#define SPVL RG(s.pvl)
#endif
#define VR ((WG_XDATA float *)&V)
/* one instruction: d = a OP b */
#define ADD(d, a, b) (d), (a), (b)
#define SUB(d, a, b) 0x40 | (d), (a), (b)
#define MUL(d, a, b) 0x80 | (d), (a), (b)
#define DIV(d, a, b) 0xC0 | (d), (a), (b)

#if WG_CALIB && defined(__SDCC)
/* the calibrated image runs ~150 instructions a cycle on the echo -> duties path: its machine keeps its
 * operands, pc and count in internal RAM (direct addressing, nothing to save around the float calls;
 * 12 B static) instead of the --stack-auto frame. The same routines on the same operands: the same bits. */
static __data float vm_a, vm_b;
static __data uint8_t vm_op, vm_n;
static const __code uint8_t *__data vm_pc;
static void vm(const __code uint8_t *pc, uint8_t n)
{
    vm_pc = pc;
    vm_n = n;
    do {
        vm_op = vm_pc[0];
        vm_a = VR[vm_pc[1]];
        vm_b = VR[vm_pc[2]];
        vm_pc += 3;
        if (vm_op < 0x40)
            vm_a = vm_a + vm_b;
        else if (vm_op < 0x80)
            vm_a = vm_a - vm_b;
        else if (vm_op < 0xC0)
            vm_a = vm_a * vm_b;
        else
            vm_a = vm_a / vm_b;
        VR[vm_op & 0x3F] = vm_a;
    } while (--vm_n);
}
#else
static void vm(const __code uint8_t *pc, uint8_t n)
{
    float a, b;
    uint8_t op;
    do {
        op = pc[0];
        a = VR[pc[1]];
        b = VR[pc[2]];
        pc += 3;
        if (op < 0x40)
            a = a + b;
        else if (op < 0x80)
            a = a - b;
        else if (op < 0xC0)
            a = a * b;
        else
            a = a / b;
        VR[op & 0x3F] = a;
    } while (--n);
}
#endif
#define VM(prog) vm(prog, sizeof(prog) / 3)

/* a0 b0 + a1 b1 + a2 b2, left to right */
static float dot3(const WG_XDATA float *a, const WG_XDATA float *b)
{
    float acc = a[0] * b[0];
    acc = acc + a[1] * b[1];
    return acc + a[2] * b[2];
}

void wg_akf_init(void)
{
    uint8_t i;
    for (i = 0; i < sizeof(wg_akf_t); i++)
        ((WG_XDATA uint8_t *)&F)[i] = 0;  /* x, P, B, the counters and flags; 0.0f is all zero bits */
    memcpy((void *)V.k, (void *)VK, sizeof VK);  /* the machine's constants */
#if WG_CALIB || WG_JUMP
    memcpy((void *)V.k2, (void *)VK2, sizeof VK2);
#endif
    F.q_scale = WG_S_MIN;  /* both couplings start from the quiet-flight Q */
    F.ratio = 1.0f;
    F.w[0] = 1.0f;  /* persistence: W = V = e_0 */
    /* P^w = p0 I  ->  P^v = p0 A^-T A^-1 = p0 [[3,-2,-1],[-2,2,1],[-1,1,1]] */
    for (i = 0; i < 6; i++)
        F.q[i] = WG_LAYER_P0 * (float)Q0[i];
}

/* Time update with the previous step's known acceleration held over T: the C it replaces, operation
 * for operation (tph(a, b, c) = a + T b + H c, tp(a, b) = a + T b, left to right):
 *   ca = x2 + c;  x0 = tph(x0, x1, ca);  x1 = tp(x1, ca)                           (x = Phi x + G c)
 *   a00 = tph(p0, p1, p2); a01 = tph(p1, p3, p4); a02 = tph(p2, p4, p5); a11 = tp(p3, p4); a12 = tp(p4, p5)
 *   p0 = tph(a00, a01, a02) + s Q00; p1 = tp(a01, a02) + s Q01; p2 = a02 + s Q02;
 *   p3 = tp(a11, a12) + s Q11; p4 = a12 + s Q12; p5 = p5 + s Q22               (P = A Phi' + s Q) */
#define TPH(d, a, b, c) MUL(RT6, KT, b), ADD(RT6, a, RT6), MUL(RT7, KH, c), ADD(d, RT6, RT7)
#define TP(d, a, b) MUL(RT6, KT, b), ADD(d, a, RT6)
#define SQ(d, a, q) MUL(RT7, FQS, q), ADD(d, a, RT7)
static __code const uint8_t PREDICT[] = {
    ADD(RT0, FX2, FC), TPH(FX0, FX0, FX1, RT0), TP(FX1, FX1, RT0),
    TPH(RT1, FP0, FP1, FP2), TPH(RT2, FP1, FP3, FP4), TPH(RT3, FP2, FP4, FP5), TP(RT4, FP3, FP4), TP(RT5, FP4, FP5),
    TPH(FP0, RT1, RT2, RT3), SQ(FP0, FP0, KQ00), TP(FP1, RT2, RT3), SQ(FP1, FP1, KQ01), SQ(FP2, RT3, KQ02),
    TP(FP3, RT4, RT5), SQ(FP3, FP3, KQ11), SQ(FP4, RT5, KQ12), SQ(FP5, FP5, KQ22),
};

void wg_akf_predict(void)
{
    if (F.initialized)
        VM(PREDICT);
}

/* One gated scalar update with H = e_col (the range, col 0, and the speed, col 1): y = z - x_col,
 * S = P_col,col + R; gated out (returns 1) while y^2/S > gate, at most MAX_REJECTS in a row; else
 * the Joseph form with c = P H' (column col of P): x = x + K y, P = P - K c' - c K' + S K K'.
 * One routine for both, and no call below it: the stack stays as deep as with a separate Joseph. */
static uint8_t gated_update(uint8_t col, float z, float R, WG_XDATA uint8_t *consecutive)
{
    static WG_XDATA float c[3];
    static WG_XDATA float k[3];
    float y = z - F.x[col];
    float S = F.p[SYM[4 * col]] + R;
    float iS;
    uint8_t i, j, n;
    if (y * y / S > WG_GATE && *consecutive < WG_MAX_REJECTS) {
        (*consecutive)++;  /* gated out as an outlier */
        return 1;
    }
    *consecutive = 0;
    iS = 1.0f / S;
    for (i = 0; i < 3; i++) {
        c[i] = F.p[SYM[3 * col + i]];
        k[i] = c[i] * iS;
    }
    for (i = 0; i < 3; i++)
        F.x[i] = F.x[i] + k[i] * y;
    for (n = 0; n < 6; n++) {
        i = I6[n];
        j = J6[n];
        F.p[n] = F.p[n] - k[i] * c[j] - c[i] * k[j] + S * k[i] * k[j];
    }
    return 0;
}

/* e^x for |x| <~ 1: the (2,2) Pade approximant (12 + 6x + x^2) / (12 - 6x + x^2), firmware.aids.exp_lag
 * (no expf is linked); own_motion's wheel lag (wg_fw.c) and the Tobit update's normal density */
float wg_pade(float x)
{
    float d = x * x + 12.0f;
    x = 6.0f * x;
    return (d + x) / (d - x);
}

#if WG_CALIB
/* ---- the calibrated radio aids (docs/akf.md section 10.4; firmware.aids, firmware.wingman._calibrated_aids) ----
 * Straight-line arithmetic as programs for the float machine, branches and trigonometry in C. */

/* RT1 = lag_decay(ms) = Pade(-ms / (2 tau))^2 (firmware.aids.lag_decay): 1 for ms <= 0, 0 from 4 tau on.
 * PADE2 (the last seven instructions) squares the (2,2) Pade approximant of RT1 in place, as wg_pade. */
static __code const uint8_t DECAY[] = {
    MUL(RT1, RT1, KDEC),
    MUL(RT2, RT1, RT1), ADD(RT2, RT2, K12), MUL(RT1, K6, RT1), ADD(RT3, RT2, RT1), SUB(RT2, RT2, RT1),
    DIV(RT1, RT3, RT2), MUL(RT1, RT1, RT1),
};
#define PADE2 (DECAY + 3)
static void decay(int16_t ms)
{
    float d = 0.0f;
    if (ms == WG_T_MS) {  /* one period, the common span (frames a period apart): the constant */
        V.t[RT1] = V.k2[0];
        return;
    }
    if (ms < WG_DECAY_MS) {
        d = 1.0f;
        if (ms > 0) {
            V.t[RT1] = (float)ms;
            VM(DECAY);
            return;
        }
    }
    V.t[RT1] = d;
}

/* LeaderZOH._carry: RT0 (the gap just after a step) carried span ms on, the leader's steps strictly inside
 * (at most 8) taken with its command: e = e D(T) + cmd T each, then e D(rest). Returns the steps taken. */
static __code const uint8_t ZSTEP[] = {MUL(RT0, RT0, KZDT), MUL(RT1, ZCMD, KT), ADD(RT0, RT0, RT1)};
static __code const uint8_t ZREST[] = {MUL(RT0, RT0, RT1)};
static WG_XDATA int16_t carry_rest;  /* span - n T: what carry left after its steps */
static uint8_t carry(int16_t span)
{
    uint8_t n = 0;
    while (span > WG_T_MS && n < 8) {
        VM(ZSTEP);
        span -= WG_T_MS;
        n++;
    }
    carry_rest = span;
    if (span) {  /* else e D(0) = e */
        decay(span);
        VM(ZREST);
    } else {
        V.t[RT1] = 1.0f;
    }
    return n;  /* RT1: D(rest) */
}

/* observe: e <- carry(e, dt) + a_c T (a_c T alone on the first frame); w = wrap(theta - heading) / dt */
static __code const uint8_t ZFIRST[] = {MUL(ZE, SLA, KT)};
static __code const uint8_t ZOBS[] = {MUL(RT1, SLA, KT), ADD(ZE, RT0, RT1), SUB(RT1, SLH, ZH)};
static __code const uint8_t ZTURN[] = {MUL(RT2, RT2, KMS), DIV(ZW, RT1, RT2)};
static __code const uint8_t ZTURN_T[] = {MUL(ZW, RT1, KIT)};
/* at(age): e_now = carry(e, age) (RT0); dv = n cmd T - (e_now - e); a_now = e_now / tau;
 * e_end = (e_now D(to) + cmd T) D(T - to), to = (n + 1) T - age; a_mean = (cmd T - (e_end - e_now)) / T */
static __code const uint8_t ZAT1[] = {
    MUL(RT4, RT4, ZCMD), MUL(RT4, RT4, KT), SUB(RT5, RT0, ZE), SUB(ZDV, RT4, RT5),
    MUL(RT6, RT0, RT1), MUL(RT7, ZCMD, KT), ADD(RT6, RT6, RT7), MUL(ZAN, RT0, KITAU),
};
static __code const uint8_t ZAT2[] = {MUL(RT6, RT6, ZAM), SUB(RT6, RT6, RT0), SUB(RT6, RT7, RT6), MUL(ZAM, RT6, KIT)};

static int16_t ms16(int32_t ms)
{
    return ms < 0 ? 0 : (ms > 30000 ? 30000 : (int16_t)ms);
}

/* radio_aids with the lead (a, dv, w) of LeaderZOH (or the broadcast command, w = 0), the split c / c_out
 * and the speed's variance from the bearing:
 *   vl = v_L + dv (>= 0 if v_L is), h = theta_L + w age (after the bearing), zu = vl cl - v_W cw,
 *   vt = vl sl - v_W sw, geo = vt^2 / r, c = a cl - a_W cw + geo - vl w sl,  (a: the mean over the period
 *   with input_split, else a_now), c_out = c + (a_now - a_mean) cl, R_u = R_U + POS_VAR vt^2 / r^2.
 * Registers: V.s.pvl vl and V.s.ph h (aids_leader), RT6 zu, RT5 vt then c, RT4 geo, RT3 R_u, RT0 c_out. */
static __code const uint8_t AID1_L[] = {  /* the leader's part: vl (RT6), h (RT7) */
#if WG_ZOH
    ADD(RT6, SLS, ZDV), MUL(RT7, ZW, SAGE), ADD(RT7, SLH, RT7),
#else
    MUL(RT6, SLA, SAGE), ADD(RT6, SLS, RT6), ADD(RT7, SLH, KZERO),
#endif
};
static __code const uint8_t AID1[] = {SUB(RT1, SPH, SBETA), SUB(RT2, SHD, SBETA)};  /* theta_L - beta, theta_W - beta */
static __code const uint8_t AID2[] = {
    MUL(RT1, SPVL, SCL), MUL(RT2, SOS, SCW), SUB(RT6, RT1, RT2),
    MUL(RT1, SPVL, SSL), MUL(RT2, SOS, SSW), SUB(RT5, RT1, RT2),
};
static __code const uint8_t AIDGEO[] = {  /* r_aid > 1: one division, 1/r in RT2 */
    DIV(RT2, K1, SRA), MUL(RT1, RT5, RT5), MUL(RT4, RT1, RT2),
    MUL(RT1, KPV, RT5), MUL(RT1, RT1, RT5), MUL(RT2, RT2, RT2), MUL(RT1, RT1, RT2), ADD(RT3, KRU, RT1),
};
static __code const uint8_t AID3[] = {
#if WG_SPLIT
    MUL(RT1, ZAM, SCL),
#elif WG_ZOH
    MUL(RT1, ZAN, SCL),
#else
    MUL(RT1, SLA, SCL),
#endif
    MUL(RT2, SOA, SCW), SUB(RT1, RT1, RT2), ADD(RT1, RT1, RT4), MUL(RT2, SPVL, ZW), MUL(RT2, RT2, SSL),
    SUB(RT5, RT1, RT2),
#if WG_SPLIT
    SUB(RT1, ZAN, ZAM), MUL(RT1, RT1, SCL), ADD(RT0, RT5, RT1),
#else
    ADD(RT0, RT5, KZERO),
#endif
};

/* the line of sight: the broadcast position extrapolated over the age (RT1, RT2: the leader's part), then
 * dx, dy (RT1, RT2) from the own fix and d2 (RT3); the same operations in the same order as one program */
static __code const uint8_t LOS_L[] = {
    MUL(RT1, SLS, SCH), MUL(RT1, RT1, SAGE), ADD(RT1, SLX, RT1),
    MUL(RT2, SLS, SSH), MUL(RT2, RT2, SAGE), ADD(RT2, SLY, RT2),
};
static __code const uint8_t LOS[] = {
    SUB(RT1, SPDX, SX), SUB(RT2, SPDY, SY), MUL(RT3, RT1, RT1), MUL(RT4, RT2, RT2), ADD(RT3, RT3, RT4),
};

/* cs[0] = cosf(x), cs[1] = sinf(x): one call site instead of two (flash) */
static void cossin(WG_XDATA float *cs, float x)
{
    cs[0] = cosf(x);
    cs[1] = sinf(x);
}

/* The leader's part of the aids, from V.s.lx .. la (its frame) and age_ms alone: the extrapolated position,
 * LeaderZOH's observe of a newer frame and at(age), the speed and heading now (V.s.pdx .. ph, V.z). It runs
 * on the echo path, or ahead of it in the echo wait (wg_radio_pre) once a frame is in: the same operations
 * on the same operands, so the same bits either way. Returns early if wg_stop. */
static WG_XDATA int32_t age_ms;  /* aids_leader's argument (a static: flash) */
static void aids_leader(void)
{
    V.s.age = (float)(age_ms < WG_AID_TIMEOUT_MS ? age_ms : WG_AID_TIMEOUT_MS) * 0.001f;
    cossin(&V.s.ch, V.s.lh);  /* ch, sh */
    VM(LOS_L);
    wg_xcopy(&V.s.pdx, &V.t[RT1], 2 * sizeof(float));  /* pdx, pdy */
    if (wg_stop)
        return;
#if WG_ZOH
    if (!V.z.valid || wg_in.leader_ms != V.z.t_ms) {  /* a newer leader frame: observe it */
        if (!V.z.valid) {
            VM(ZFIRST);
        } else {
            int16_t dt = ms16((int32_t)(wg_in.leader_ms - V.z.t_ms));
            V.t[RT0] = V.z.e;
            carry(dt);
            VM(ZOBS);
            V.t[RT1] = wg_wrap(V.t[RT1]);
            V.t[RT2] = (float)dt;
            V.z.w = 0.0f;
            if (dt == WG_T_MS)  /* a period apart, the common gap: times 1/T */
                VM(ZTURN_T);
            else if (dt > 0 && dt <= WG_TURN_GAP_MS)
                VM(ZTURN);
        }
        V.z.valid = 1;
        V.z.t_ms = wg_in.leader_ms;
        wg_xcopy(&V.z.h, &V.s.lh, 3 * sizeof(float));  /* heading, (speed), command */
    }
#endif
    if (age_ms > WG_AID_TIMEOUT_MS || wg_stop)
        return;
#if WG_ZOH
    {
        int16_t a = ms16(age_ms), to;
        uint8_t n;
        V.t[RT0] = V.z.e;
        n = carry(a);
        V.z.am = V.t[RT1];  /* D(rest), rest = a - n T: also D(T - to), the second factor of e_end */
        V.t[RT4] = (float)n;
        to = WG_T_MS - carry_rest;  /* (n + 1) T - a, without a multiplication (at most 5 steps: a <= 500 ms) */
        decay(to);
        VM(ZAT1);
        VM(ZAT2);
    }
#endif
    VM(AID1_L);
    if (V.t[RT6] < 0.0f && V.s.ls >= 0.0f)
        V.t[RT6] = 0.0f;
    wg_xcopy(&V.s.pvl, &V.t[RT6], 2 * sizeof(float));  /* pvl, ph */
}

#if WG_PRE
/* aids_leader computed ahead in the echo wait for the frame in wg_in's leader fields, LeaderZOH left as it was:
 * its new state kept in zp; pre says for which frame (this cycle's: wg_radio_pre_reset at each cycle's start) */
static WG_XDATA struct zoh zp, zb;
static WG_XDATA struct {
    uint32_t leader_ms;
    uint8_t done;
} pre;

void wg_radio_pre(int32_t age)
{
    age_ms = age;
    pre.done = 0;
    wg_xcopy(&V.s.lx, &wg_in.lx, 5 * sizeof(float));  /* lx, ly, lh, ls, la */
    wg_xcopy(&zb, &V.z, sizeof zb);
    aids_leader();
    wg_xcopy(&zp, &V.z, sizeof zp);
    wg_xcopy(&V.z, &zb, sizeof zb);
    if (wg_stop)
        return;  /* the echo came: incomplete, the echo path computes it */
    pre.leader_ms = wg_in.leader_ms;
    pre.done = 1;
}

uint8_t wg_radio_pre_due(uint32_t leader_ms)
{
    return !pre.done || pre.leader_ms != leader_ms;
}

void wg_radio_pre_reset(void)
{
    pre.done = 0;
}
#endif

uint8_t wg_radio_aids(uint8_t leader, int32_t age, float *c, float *zu)
{
    (void)c;
    (void)zu;  /* always wg_out.aid_c, aid_zu (wg_cycle.c) */
    age_ms = age;
    wg_xcopy(&V.s.lx, &wg_in.lx, 11 * sizeof(float));
    V.s.cw = 1.0f;  /* stale: c = -a_W */
    wg_out.aid_ru = WG_R_U;
    if (!leader)
        goto stale;
#if WG_PRE
    if (!wg_radio_pre_due(wg_in.leader_ms)) {
        wg_xcopy(&V.z, &zp, sizeof zp);  /* computed ahead for this frame: LeaderZOH's new state; V.s in place */
        if (wg_stop)
            return 0;
    } else
#endif
    {
#if WG_PRE
        pre.done = 0;  /* V.s's leader part is about to hold another frame's */
#endif
        aids_leader();
        if (wg_stop)
            return 0;  /* abandoned (wg_stop): the caller restores the state */
    }
    /* the line of sight as wg_aids.c has it (the autopilot's bearing too) */
    VM(LOS);
    wg_d2 = V.t[RT3];
    wg_beta = wg_d2 > 1.0f ? atan2f(V.t[RT2], V.t[RT1]) : wg_in.heading;
    V.s.beta = wg_beta;
    if (age_ms > WG_AID_TIMEOUT_MS)
        goto stale;
    VM(AID1);
    cossin(&V.s.cl, V.t[RT1]);  /* cl, sl */
    if (wg_stop)
        return 0;
    cossin(&V.s.cw, V.t[RT2]);  /* cw, sw */
    VM(AID2);
    if (V.s.ra > 1.0f) {
        VM(AIDGEO);
    } else {
        V.t[RT4] = 0.0f;        /* geo */
        V.t[RT3] = V.k2[11];    /* R_u = speed_var */
    }
    VM(AID3);
    wg_xcopy(&wg_out.aid_c, &V.t[RT5], 2 * sizeof(float));  /* aid_c, aid_zu <- c (RT5), zu (RT6) */
#if WG_C_OUT
    wg_out.aid_c_out = V.t[RT0];
#else
    wg_out.aid_c_out = V.t[RT5];
#endif
#if WG_BEARING
    wg_out.aid_ru = V.t[RT3];
#endif
    return 1;
stale:
    wg_out.aid_c = -wg_in.own_accel;
    wg_out.aid_c_out = wg_out.aid_c;
    return 0;
}

#if WG_OWN_MEAN && WG_USE_INPUT
/* own_accel = "period-mean", after the autopilot set the wheel targets (firmware.wingman: f.c = radio_aids(...,
 * own_mean_accel(...), ...)): a = ((v_read - v_t) + (cmd - v_read)(1 - D(T - tof))) / T, clipped, and the held
 * c's own term -a_W cw becomes -a cw: c += (a_W - a) cw. D's argument -(T - tof)/(2 tau) = (tof/tau - T/tau)/2. */
static __code const uint8_t OWN1[] = {SUB(RT1, SXTOF, KTT), MUL(RT1, RT1, K05)};
static __code const uint8_t OWN2[] = {
    ADD(RT0, SVL, SVR), MUL(RT0, K05, RT0), SUB(RT1, K1, RT1), SUB(RT2, RT0, SVREAD), MUL(RT2, RT2, RT1),
    SUB(RT3, SVREAD, SOS), ADD(RT2, RT3, RT2), MUL(RT2, RT2, KIT),
};
static __code const uint8_t OWN3[] = {SUB(RT3, SOA, RT2), MUL(RT3, RT3, SCW), ADD(FC, FC, RT3)};

void wg_own_mean(float v_read, float x_tof)
{
    V.s.vread = v_read;
    V.s.xtof = x_tof;
    wg_xcopy(&V.s.os, &wg_in.own_speed, 2 * sizeof(float));  /* v_t, a_W */
    wg_xcopy(&V.s.vl, &wg_out.vl, 2 * sizeof(float));       /* the new wheel targets */
    VM(OWN1);
    vm(PADE2, 7);
    VM(OWN2);
    V.t[RT2] = wg_clamp(V.t[RT2], -WG_MAX_WHEEL_ACCEL, WG_MAX_WHEEL_ACCEL);
    VM(OWN3);
}
#endif
#endif

#if WG_CENSOR
/* The Tobit update on an echo timeout, estimation.kf.KalmanFilter._censored_update: the range was beyond
 * the reach b (referred to the trigger with the predicted u), or the echo dropped out (probability p):
 *   S = P00 + R, s = sqrt(S), a = (b - r)/s, E = exp(-a^2/2) = Pade(-a^2/128)^64,
 *   M = E t (b1 + t (b2 + ... + t b5)) = sqrt(2 pi) Q(|a|), t = 1/(1 + p_AS |a|) (Abramowitz & Stegun 26.2.17),
 *   ell = (1-p) phi(a) / (p + (1-p) Q(a)) = E / (K + M) (a >= 0), E / (K2 - M) (a < 0),
 *   x = x + c ell / s,  P = P - (ell (ell - a) / S) c c',  c = column 0 of P (entries 5 .. 0: c stays old).
 * Nothing for a^2 > 64. Registers: RT0 S, RT1 s, RT2 a, RT3 E, RT4 t, RT5 M, ell; RT6 ell/s, RT7 kappa. */
#define PUPD(d, i, j) MUL(RT0, RT7, i), MUL(RT0, RT0, j), SUB(d, d, RT0)
static __code const uint8_t TOBIT_S[] = {ADD(RT0, FP0, KR)};
static __code const uint8_t TOBIT_A[] = {      /* a, and -a^2/128 in RT3 */
    MUL(RT2, FX1, KHALF), SUB(RT2, KREACH, RT2), SUB(RT2, RT2, FX0), DIV(RT2, RT2, RT1),
    MUL(RT3, RT2, RT2), MUL(RT3, RT3, KM128),
};
static __code const uint8_t TOBIT_E[] = {      /* E: six squarings; t */
    MUL(RT3, RT3, RT3), MUL(RT3, RT3, RT3), MUL(RT3, RT3, RT3), MUL(RT3, RT3, RT3), MUL(RT3, RT3, RT3),
    MUL(RT3, RT3, RT3),
    MUL(RT4, KP, RT4), ADD(RT4, KONE, RT4), DIV(RT4, KONE, RT4),
    MUL(RT5, KB5, RT4), ADD(RT5, RT5, KB4), MUL(RT5, RT5, RT4), ADD(RT5, RT5, KB3), MUL(RT5, RT5, RT4),
    ADD(RT5, RT5, KB2), MUL(RT5, RT5, RT4), ADD(RT5, RT5, KB1), MUL(RT5, RT5, RT4), MUL(RT5, RT3, RT5),
};
static __code const uint8_t TOBIT_UPD[] = {   /* ell, the gains, x and P */
    DIV(RT5, RT3, RT5), DIV(RT6, RT5, RT1), SUB(RT7, RT5, RT2), MUL(RT7, RT5, RT7), DIV(RT7, RT7, RT0),
    MUL(RT4, FP0, RT6), ADD(FX0, FX0, RT4), MUL(RT4, FP1, RT6), ADD(FX1, FX1, RT4),
    MUL(RT4, FP2, RT6), ADD(FX2, FX2, RT4),
    PUPD(FP5, FP2, FP2), PUPD(FP4, FP1, FP2), PUPD(FP3, FP1, FP1),
    PUPD(FP2, FP0, FP2), PUPD(FP1, FP0, FP1), PUPD(FP0, FP0, FP0),
};
static __code const uint8_t TOBIT_KM[] = {SUB(RT5, KK2, RT5)};  /* a < 0 */
static __code const uint8_t TOBIT_KP[] = {ADD(RT5, KK, RT5)};   /* a >= 0 */

static void censored_update(void)
{
    VM(TOBIT_S);
    V.t[RT1] = wg_root(V.t[RT0]);
    VM(TOBIT_A);
    if (V.t[RT3] < -0.5f || wg_stop)  /* a^2 > 64; or abandoned (wg_stop: computed ahead, the echo came) */
        return;
    V.t[RT3] = wg_pade(V.t[RT3]);
    V.t[RT4] = fabsf(V.t[RT2]);
    VM(TOBIT_E);
    if (wg_stop)
        return;
    vm(V.t[RT2] < 0.0f ? TOBIT_KM : TOBIT_KP, 1);
    VM(TOBIT_UPD);
}
#endif

#if WG_BEARING
#define WG_RU wg_in.r_u  /* speed_var_model = "bearing": this cycle's R_u (kf: R_u set before the step) */
#else
#define WG_RU WG_R_U
#endif
#if WG_JUMP
/* input_jump (kf.step): RT0 = c; v = (kappa d) d, d = c - c_held; P00 += (v h) h, P01 += (v h) T, P11 += (v T) T */
static __code const uint8_t JUMP1[] = {SUB(RT1, RT0, FC), MUL(RT0, KJUMP, RT1), MUL(RT0, RT0, RT1)};
static __code const uint8_t JSTALE[] = {ADD(RT0, RT0, KSV)};
static __code const uint8_t JUMP2[] = {
    MUL(RT1, RT0, KH), MUL(RT1, RT1, KH), ADD(FP0, FP0, RT1), MUL(RT1, RT0, KH), MUL(RT1, RT1, KT), ADD(FP1, FP1, RT1),
    MUL(RT1, RT0, KT), MUL(RT1, RT1, KT), ADD(FP3, FP3, RT1),
};
#endif

/* Measurement update (and the initialization on the first range).
 * Returns 1 if the layer must run this cycle (Python: _after_update called). */
uint8_t wg_akf_update(uint8_t have_z, float z, float c, uint8_t have_zu, float zu)
{
    float y, S;
#if !WG_USE_INPUT
    c = 0.0f;
#endif
#if !WG_USE_SPEED
    have_zu = 0;
#endif
    F.rejected = 0;  /* this cycle's range measurement was gated out */
    F.rejected_u = 0;
#if WG_JUMP
    if (F.initialized) {  /* kf.step: v = kappa (c - c_held)^2 (+ stale_input_var, the radio aid stale), P += v G G' */
        V.t[RT0] = c;
        VM(JUMP1);
#if WG_STALE_VAR && WG_USE_SPEED
        if (!have_zu)
            VM(JSTALE);
#endif
        VM(JUMP2);
    }
#endif
    if (F.initialized || have_z)
        F.c = c;
    if (!F.initialized) {
        if (!have_z)
            return 0;
        /* x and P are still all zero from wg_akf_init (the filter starts once, never again) */
        F.x[0] = z;
        if (have_zu)
            F.x[1] = zu;
        F.p[0] = WG_R;
        F.p[3] = have_zu ? WG_RU : WG_P0_U;
        F.p[5] = WG_P0_A;
        F.initialized = 1;
        return 1;
    }
#if WG_STALE_VAR && WG_USE_SPEED && !WG_JUMP
    if (!have_zu) {  /* the radio aid stale: the leader's unknown acceleration, v G G' (kf.step stale_input_var) */
        F.p[0] += WG_SV_HH;
        F.p[1] += WG_SV_HT;
        F.p[3] += WG_SV_TT;
    }
#endif
    if (have_z)
        F.rejected = gated_update(0, z, WG_R, &F.consecutive);
#if WG_CENSOR && WG_USE_SPEED
    else if ((wg_in.flags & WG_IN_TIMEOUT) && have_zu)  /* radio-aided: only with the radio fresh (kf.step) */
        censored_update();
#elif WG_CENSOR
    else if (wg_in.flags & WG_IN_TIMEOUT)
        censored_update();
#endif
    if (wg_stop)
        return 1;  /* abandoned: the caller restores the state */
    if (have_zu)  /* speed: H = e_1, c = column 1 of P; gated like a range outlier */
        F.rejected_u = gated_update(1, zu, WG_RU, &F.consecutive_u);
    return 1;
}

/* Weight layer on X_{k|k}: sets next step's Q scale (Python _after_update). */
void wg_akf_layer(void)
{
    static WG_XDATA float d[3];
    static WG_XDATA float g[3];
    static WG_XDATA float k[3];
    static WG_XDATA float row[3];
    float r, nu, s, is, q;
    uint8_t i, j, n;
    if (F.hist < 3) {  /* B_k still filling: no detection, quiet-flight Q */
        F.b[2] = F.b[1]; F.b[1] = F.b[0]; F.b[0] = F.x[0];
        F.hist++;
        q = WG_S_MIN + WG_SLOPE * (F.ratio - 1.0f);
    } else {
        /* tr P^w = tr(A' P^v A) = q00 + 2 (q11 + q22 + q01 - q12) */
        if (F.q[0] + 2.0f * (F.q[3] + F.q[5] + F.q[1] - F.q[4]) < WG_P_MAX) {  /* P_{k|k-1} = P_{k-1} / lambda */
            for (n = 0; n < 6; n++)
                F.q[n] *= WG_INV_LAMBDA;
        }
        r = F.x[0];
        d[0] = F.b[0];                                    /* D = [b0, b0 - b1, b1 - b2], exact */
        d[1] = F.b[0] - F.b[1];
        d[2] = F.b[1] - F.b[2];
        nu = r - dot3(d, F.w);                            /* nu = X - D'V (= X - B'W) */
        for (i = 0; i < 3; i++) {                         /* g = P^v D */
            for (j = 0; j < 3; j++)
                row[j] = F.q[SYM[3 * i + j]];
            g[i] = dot3(row, d);
        }
        s = dot3(d, g) + WG_XI;                           /* D'P^v D + xi (= B'P^w B + xi) */
        is = 1.0f / s;
        for (i = 0; i < 3; i++)
            k[i] = g[i] * is;                             /* K = P^v D / s */
        /* smoothed detector */
        F.nb = F.nb + WG_BETA * (nu - F.nb);
        if (F.m_valid) {
            F.m = F.m + WG_ALPHA * (nu * nu - F.m);
        } else {
            F.m = nu * nu;
            F.m_valid = 1;
        }
        F.ratio = F.m > 0.0f ? F.nb * F.nb / (WG_VAR_GAIN * F.m) : 0.0f;
        /* V = V + K nu ; P^v = P^v - K g' ; B <- [r, b0, b1] */
        for (i = 0; i < 3; i++)
            F.w[i] += k[i] * nu;
        for (n = 0; n < 6; n++)
            F.q[n] -= k[I6[n]] * g[J6[n]];
        F.b[2] = F.b[1]; F.b[1] = F.b[0]; F.b[0] = r;
        q = WG_S_MIN + WG_SLOPE * (F.ratio - 1.0f);  /* next step's Q scale */
    }
    F.q_scale = q < WG_S_MIN ? WG_S_MIN : (q > WG_S_MAX ? WG_S_MAX : q);
}

void wg_akf_estimate(void)
{
    wg_out.valid = F.initialized;
    wg_out.rejected = F.rejected;
    wg_out.rejected_u = F.rejected_u;
    wg_out.r = F.x[0];
    wg_out.u = F.x[1];
#if WG_USE_INPUT && WG_C_OUT
    wg_out.a = F.x[2] + wg_in.c_out;  /* a-hat with the input at the trigger (kf: c_out), not the held one */
#elif WG_USE_INPUT
    wg_out.a = F.x[2] + F.c;
#else
    wg_out.a = F.x[2];
#endif
    wg_out.var_r = F.p[0];
}

void wg_akf_variances(float *var_u, float *var_a)
{
    *var_u = F.p[3];
    *var_a = F.p[5];
}

float wg_akf_q_scale(void)
{
    return F.q_scale;
}

/* state copy for the compute-ahead of the no-echo branch (wg_main.c): 0 saves, 1 restores */
#if WG_CALIB || WG_JUMP
#define WG_AKF_SAVED (offsetof(struct vregs, s) - offsetof(struct vregs, f))  /* the filter and LeaderZOH */
#else
#define WG_AKF_SAVED sizeof(wg_akf_t)
#endif
static WG_XDATA uint8_t F_saved[WG_AKF_SAVED];

void wg_akf_save(uint8_t restore)
{
    wg_xfer(&F, F_saved, WG_AKF_SAVED, restore);
}
