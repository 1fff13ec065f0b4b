/* The dense-layer kernel: int8 weights, int16 Q14 activations, int32 accumulators.
 * Both paths compute the same exact integer sums (no overflow, proven by codegen), so they are
 * bit-identical; tests/test_kernels.c checks it on host (emulated SIMD) and on the Cortex-M4. */
#include "sp_kernels.h"

#include <string.h>

static inline int16_t requant(int32_t acc, int32_t mult, uint8_t shift, uint8_t hidden)
{
    const int64_t p = (int64_t)acc * (int64_t)mult;
    int32_t y;
    if (shift >= 33) {
        /* floor((p + 2^(n-1)) / 2^n) == (floor(p / 2^(n-1)) + 1) >> 1, from the high word */
        const int32_t t = (int32_t)(p >> 32) >> (shift - 33);
        y = (t + 1) >> 1;
    } else {
        const int64_t r = (p + ((int64_t)1 << (shift - 1))) >> shift;
        y = r > INT32_MAX ? INT32_MAX : (r < INT32_MIN ? INT32_MIN : (int32_t)r);
    }
    if (hidden) {
        if (y > SP_ACT_MAX) y = SP_ACT_MAX;
        if (y < SP_ACT_MIN) y = SP_ACT_MIN;
        return (int16_t)y;
    }
    if (y > INT16_MAX) y = INT16_MAX;
    if (y < INT16_MIN) y = INT16_MIN;
    return (int16_t)y;
}

int16_t sp_requant(int32_t acc, int32_t mult, uint8_t shift, uint8_t hidden)
{
    return requant(acc, mult, shift, hidden);
}
#define sp_requant requant

static void requant_all(const sp_dense_layer *L, const int32_t *acc, int16_t *y)
{
    const int32_t *mult = L->mult;
    const uint8_t *shift = L->shift;
    const int n = L->out_pad;
    if (L->min_shift >= 33) {
        /* every shift >= 33 (typical: weight scales below 2^-2): the rounding bit lies in the high
         * word of the 64-bit product, so one SMULL and two shifts give the exact result;
         * out_pad is a multiple of 4, so 4 outputs per iteration */
        const int32_t lo = L->hidden ? SP_ACT_MIN : INT16_MIN, hi_lim = L->hidden ? SP_ACT_MAX : INT16_MAX;
        for (int o = 0; o < n; o += 4) {
            for (int r = 0; r < 4; r++) {
                const int32_t hi = (int32_t)(((int64_t)acc[o + r] * mult[o + r]) >> 32);
                int32_t v = ((hi >> (shift[o + r] - 33)) + 1) >> 1;
                v = v > hi_lim ? hi_lim : v;
                v = v < lo ? lo : v;
                y[o + r] = (int16_t)v;
            }
        }
        return;
    }
    if (L->hidden) {
        for (int o = 0; o < n; o++) y[o] = sp_requant(acc[o], mult[o], shift[o], 1);
    } else {
        for (int o = 0; o < n; o++) y[o] = sp_requant(acc[o], mult[o], shift[o], 0);
    }
}

void sp_dense_portable(const sp_dense_layer *L, const int16_t *x, int16_t *y, int32_t *acc)
{
    const int n_chunks = L->in_pad / 4;
    const int8_t *w = L->weight;
    for (int g = 0; g < L->out_pad / 4; g++) {
        int32_t *a = acc + 4 * g;
        for (int r = 0; r < 4; r++) a[r] = L->bias[4 * g + r];
        for (int c = 0; c < n_chunks; c++) {
            const int16_t *xc = x + 4 * c;
            for (int r = 0; r < 4; r++) {
                const int8_t *b = w + 4 * r; /* bytes (w0, w2, w1, w3) */
                a[r] += (int32_t)xc[0] * b[0] + (int32_t)xc[1] * b[2] + (int32_t)xc[2] * b[1] + (int32_t)xc[3] * b[3];
            }
            w += 16;
        }
    }
    requant_all(L, acc, y);
}

/* The hand-written layer kernels: ARMv7E-M (Cortex-M4/M7/M33, DSP extension) and ARMv6-M
 * (Cortex-M0/M0+), both with the requantisation fused in. */
#if defined(SP_USE_ASM) && defined(__ARM_ARCH_6M__) && !defined(SP_PORTABLE)
#define SP_ASM_ARMV6M 1
#else
#define SP_ASM_ARMV6M 0
#endif
#if (SP_HAVE_SIMD && defined(SP_USE_ASM)) || SP_ASM_ARMV6M
/* The arguments of the fused kernels, read by offset in the assembly (0, 4, ..., 28). */
typedef struct {
    const int8_t *w;
    const int32_t *bias;
    const int32_t *mult;
    const uint8_t *shift;
    int16_t *y;
    uint32_t n_chunks, n_groups, hidden;
} sp_fused_args;
typedef char sp_fused_args_layout[(sizeof(sp_fused_args) == 32 && sizeof(void *) == 4) ? 1 : -1];
static inline sp_fused_args fused_args(const sp_dense_layer *L, int16_t *y)
{
    const sp_fused_args a = {L->weight, L->bias,        L->mult,         L->shift,
                             y,         L->in_pad / 4u, L->out_pad / 4u, L->hidden ? 1u : 0u};
    return a;
}
#endif

#if SP_ASM_ARMV6M
/* firmware/src/sp_mac_armv6m.S: MULS inner loop, 4 rows per pass, the requantisation with 16-bit
 * partial products (ARMv6-M has no 64-bit multiply); its clamps are the scheme's limits */
#if SP_ACT_MIN != -SP_ACT_MAX || SP_ACT_MAX != SP_Q_ONE
#error "sp_dense_fused_armv6m: the hidden clamp is [-2^14, 2^14]"
#endif
void sp_dense_fused_armv6m(const int16_t *x, const sp_fused_args *a);
#endif

#if SP_HAVE_SIMD
#if defined(SP_USE_ASM)
/* firmware/src/sp_mac4_armv7em.S: the same loop in assembly (gcc spills the intrinsic version) */
void sp_mac_layer_armv7em(const int16_t *x, const int8_t *w, uint32_t n_chunks, uint32_t n_groups, const int32_t *bias,
                          int32_t *acc);
/* the layer with the requantisation fused in (every shift >= 33; y 4-byte aligned); its hardtanh is
 * (SSAT16(t) + 1) >> 1, which is the scheme's clamp only for these limits */
#if SP_ACT_MIN != -SP_ACT_MAX || 2 * SP_ACT_MAX != INT16_MAX + 1
#error "sp_dense_fused_armv7em: the SSAT16 hardtanh needs SP_ACT_MAX == -SP_ACT_MIN == (INT16_MAX + 1) / 2"
#endif
void sp_dense_fused_armv7em(const int16_t *x, const sp_fused_args *a);
#else
/* One chunk (4 inputs) of the 4 rows of a group with ACLE intrinsics: the inputs (x 4-byte aligned)
 * and the 4 weight words (aligned by codegen) are loaded with LDRD, once for the 4 rows; per row
 * SXTB16, SXTB16 ROR 8 and two SMLAD. gcc fuses the 32-bit loads only when it knows the
 * alignment, hence __builtin_assume_aligned. */
#define SP_ACLE_CHUNK()                                                                                     \
    do {                                                                                                    \
        const int16_t *xa = __builtin_assume_aligned(xp, 4);                                                \
        const int8_t *wq = __builtin_assume_aligned(w, 4);                                                  \
        const uint32_t x01 = sp_ld32(xa), x23 = sp_ld32(xa + 2);                                            \
        const uint32_t w0 = sp_ld32(wq), w1 = sp_ld32(wq + 4), w2 = sp_ld32(wq + 8), w3 = sp_ld32(wq + 12); \
        a0 = SP_SMLAD(SP_SXTB16_ROR8(w0), x23, SP_SMLAD(SP_SXTB16(w0), x01, a0));                           \
        a1 = SP_SMLAD(SP_SXTB16_ROR8(w1), x23, SP_SMLAD(SP_SXTB16(w1), x01, a1));                           \
        a2 = SP_SMLAD(SP_SXTB16_ROR8(w2), x23, SP_SMLAD(SP_SXTB16(w2), x01, a2));                           \
        a3 = SP_SMLAD(SP_SXTB16_ROR8(w3), x23, SP_SMLAD(SP_SXTB16(w3), x01, a3));                           \
        w += 16;                                                                                            \
        xp += 4;                                                                                            \
    } while (0)

/* 4 output rows per pass with ACLE intrinsics, accumulators to acc[]; the chunk loop runs on the
 * input pointer (no counter; unrolling it twice makes gcc 12 spill: 2 996 instead of 2 938 ticks). */
static void sp_mac_layer_acle(const int16_t *x, const int8_t *w, uint32_t n_chunks, uint32_t n_groups,
                              const int32_t *bias, int32_t *acc)
{
    const int16_t *const xend = x + 4u * n_chunks;
    for (uint32_t g = 0; g < n_groups; g++) {
        int32_t a0 = bias[4 * g], a1 = bias[4 * g + 1], a2 = bias[4 * g + 2], a3 = bias[4 * g + 3];
        for (const int16_t *xp = x; xp != xend;) SP_ACLE_CHUNK();
        acc[4 * g] = a0;
        acc[4 * g + 1] = a1;
        acc[4 * g + 2] = a2;
        acc[4 * g + 3] = a3;
    }
}
#endif

void sp_dense_simd(const sp_dense_layer *L, const int16_t *x, int16_t *y, int32_t *acc)
{
#if defined(SP_USE_ASM)
    if (L->min_shift >= 33) {
        const sp_fused_args a = fused_args(L, y);
        sp_dense_fused_armv7em(x, &a);
        (void)acc;
        return;
    }
    sp_mac_layer_armv7em(x, L->weight, L->in_pad / 4u, L->out_pad / 4u, L->bias, acc);
#else
    sp_mac_layer_acle(x, L->weight, L->in_pad / 4u, L->out_pad / 4u, L->bias, acc);
#endif
    requant_all(L, acc, y);
}
#endif

void sp_dense(const sp_dense_layer *layer, const int16_t *x, int16_t *y, int32_t *acc)
{
#if SP_HAVE_SIMD && !defined(SP_EMULATE_SIMD)
    sp_dense_simd(layer, x, y, acc);
#elif SP_ASM_ARMV6M
    if (layer->min_shift >= 33) {
        const sp_fused_args a = fused_args(layer, y);
        sp_dense_fused_armv6m(x, &a);
        return;
    }
    sp_dense_portable(layer, x, y, acc);
#else
    sp_dense_portable(layer, x, y, acc);
#endif
}

int sp_dense_is_simd(void)
{
#if SP_HAVE_SIMD && !defined(SP_EMULATE_SIMD)
    return 1;
#else
    return 0;
#endif
}
