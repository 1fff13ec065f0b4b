/* The dense-layer kernel: int8 weights, int16 Q14 activations, int32 accumulators.
 * Both paths compute the same exact integer sums (no overflow, proven by codegen), so they are
 * bit-identical; tests/test_kernels.c checks it on host (emulated SIMD) and on the Cortex-M4. */
#include "sp_kernels.h"

int16_t sp_requant(int32_t acc, int32_t mult, uint8_t shift, uint8_t hidden) {
    const int64_t p = (int64_t)acc * (int64_t)mult;
    int32_t y;
    if (shift >= 33) {
        /* floor((p + 2^(n-1)) / 2^n) == (floor(p / 2^(n-1)) + 1) >> 1, from the high word */
        const int32_t t = (int32_t)(p >> 32) >> (shift - 33);
        y = (t >> 1) + (t & 1);
    } else {
        const int64_t r = (p + ((int64_t)1 << (shift - 1))) >> shift;
        y = r > INT32_MAX ? INT32_MAX : (r < INT32_MIN ? INT32_MIN : (int32_t)r);
    }
    if (hidden) {
        if (y > 16384) y = 16384;
        if (y < -16384) y = -16384;
        return (int16_t)y;
    }
    if (y > INT16_MAX) y = INT16_MAX;
    if (y < INT16_MIN) y = INT16_MIN;
    return (int16_t)y;
}

void sp_dense_portable(const sp_dense_layer *L, const int16_t *x, int16_t *y) {
    const int n_chunks = L->in_pad / 4;
    const int8_t *w = L->weight;
    for (int g = 0; g < L->out_pad / 4; g++) {
        int32_t acc[4];
        for (int r = 0; r < 4; r++) acc[r] = L->bias[4 * g + r];
        for (int c = 0; c < n_chunks; c++) {
            const int16_t *xc = x + 4 * c;
            for (int r = 0; r < 4; r++) {
                const int8_t *b = w + 4 * r; /* bytes (w0, w2, w1, w3) */
                acc[r] += (int32_t)xc[0] * b[0] + (int32_t)xc[1] * b[2] + (int32_t)xc[2] * b[1] +
                          (int32_t)xc[3] * b[3];
            }
            w += 16;
        }
        for (int r = 0; r < 4; r++) {
            const int o = 4 * g + r;
            y[o] = sp_requant(acc[r], L->mult[o], L->shift[o], L->hidden);
        }
    }
}

#if SP_HAVE_SIMD
void sp_dense_simd(const sp_dense_layer *L, const int16_t *x, int16_t *y) {
    const int n_chunks = L->in_pad / 4;
    const int8_t *w = L->weight;
    for (int g = 0; g < L->out_pad / 4; g++) {
        int32_t a0 = L->bias[4 * g], a1 = L->bias[4 * g + 1], a2 = L->bias[4 * g + 2], a3 = L->bias[4 * g + 3];
        const int16_t *xp = x;
        for (int c = 0; c < n_chunks; c++) {
            const uint32_t x01 = sp_ld32(xp), x23 = sp_ld32(xp + 2);
            const uint32_t w0 = sp_ld32(w), w1 = sp_ld32(w + 4), w2 = sp_ld32(w + 8), w3 = sp_ld32(w + 12);
            a0 = SP_SMLAD(SP_SXTB16(w0), x01, a0);
            a0 = SP_SMLAD(SP_SXTB16_ROR8(w0), x23, a0);
            a1 = SP_SMLAD(SP_SXTB16(w1), x01, a1);
            a1 = SP_SMLAD(SP_SXTB16_ROR8(w1), x23, a1);
            a2 = SP_SMLAD(SP_SXTB16(w2), x01, a2);
            a2 = SP_SMLAD(SP_SXTB16_ROR8(w2), x23, a2);
            a3 = SP_SMLAD(SP_SXTB16(w3), x01, a3);
            a3 = SP_SMLAD(SP_SXTB16_ROR8(w3), x23, a3);
            w += 16;
            xp += 4;
        }
        const int o = 4 * g;
        y[o] = sp_requant(a0, L->mult[o], L->shift[o], L->hidden);
        y[o + 1] = sp_requant(a1, L->mult[o + 1], L->shift[o + 1], L->hidden);
        y[o + 2] = sp_requant(a2, L->mult[o + 2], L->shift[o + 2], L->hidden);
        y[o + 3] = sp_requant(a3, L->mult[o + 3], L->shift[o + 3], L->hidden);
    }
}
#endif

void sp_dense(const sp_dense_layer *layer, const int16_t *x, int16_t *y) {
#if SP_HAVE_SIMD && !defined(SP_EMULATE_SIMD)
    sp_dense_simd(layer, x, y);
#else
    sp_dense_portable(layer, x, y);
#endif
}

int sp_dense_is_simd(void) {
#if SP_HAVE_SIMD && !defined(SP_EMULATE_SIMD)
    return 1;
#else
    return 0;
#endif
}
