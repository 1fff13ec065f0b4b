/* Nearest-neighbour search (paper eqs. 1-3) in fixed point; see codegen/golden.py. */
#include "sp_arccos.h"
#include "sp_fixed.h"
#include "sp_kernels.h"

static inline int32_t dot_q28(const int16_t *a, const int16_t *b)
{
#if SP_HAVE_SIMD && !defined(SP_EMULATE_SIMD)
    return SP_SMLAD(sp_ld32(a), sp_ld32(b), SP_SMUAD(sp_ld32(a + 2), sp_ld32(b + 2)));
#else
    return (int32_t)a[0] * b[0] + (int32_t)a[1] * b[1] + (int32_t)a[2] * b[2] + (int32_t)a[3] * b[3];
#endif
}

/* smallest value v such that at least `need` entries (of those passing the filter) are <= v:
 * found with one histogram of SP_NNS_HIST_BINS bins; *below gets the count strictly below v's bin */
static uint32_t hist_find(const uint16_t *hist, uint32_t need, uint32_t *below)
{
    uint32_t cum = 0, b = 0;
    for (; b < SP_NNS_HIST_BINS - 1; b++) {
        if (cum + hist[b] >= need) break;
        cum += hist[b];
    }
    *below = cum;
    return b;
}

/* the ARMv6-M (Cortex-M0/M0+) assembly: firmware/src/sp_nns_armv6m.S */
#if defined(SP_USE_ASM) && defined(__ARM_ARCH_6M__) && !defined(SP_PORTABLE)
#define NNS_ASM_ARMV6M 1
#else
#define NNS_ASM_ARMV6M 0
#endif

#if defined(SP_USE_ASM) && SP_HAVE_SIMD
/* firmware/src/sp_nns_armv7em.S: the distance loop below, with the angle lookup, in assembly. It
 * spells the scheme's angle-table and histogram constants; they are checked here. */
void sp_nns_dist_armv7em(const int16_t *x, uint32_t n_features, const int16_t *protos, uint32_t n_protos,
                         const uint16_t *table, int32_t *dist, uint16_t *hist, int32_t out[3]);
#define NNS_DIST_ASM sp_nns_dist_armv7em
#elif NNS_ASM_ARMV6M
/* firmware/src/sp_nns_armv6m.S: the same contract with ARMv6-M instructions (no CLZ, no SMLAD) */
void sp_nns_dist_armv6m(const int16_t *x, uint32_t n_features, const int16_t *protos, uint32_t n_protos,
                        const uint16_t *table, int32_t *dist, uint16_t *hist, int32_t out[3]);
#define NNS_DIST_ASM sp_nns_dist_armv6m
#endif
#if defined(NNS_DIST_ASM)
#if SP_PRODUCT_ONE != 0x10000000 || SP_ANGLE_DIRECT != 16 || SP_ANGLE_SEG_BITS + SP_ANGLE_INTERP_BITS != 16 || \
    SP_ANGLE_MIN_EXP != 4 || SP_ANGLE_KNOTS != 17 || SP_NNS_HIST_BITS != 9
#error "sp_nns_armv7em.S / sp_nns_armv6m.S assume the angle table and histogram of the current scheme"
#endif
#endif

int sp_nns_select(const int16_t *x, uint8_t n_features, const int16_t *protos, uint16_t n_protos, uint16_t k,
                  const uint16_t *angle_table, int32_t *dist, uint16_t *hist, uint16_t *sel, int32_t *dmax,
                  uint16_t *nearest)
{
    const uint32_t stride = 4u * n_features;
    const int select = k < n_protos;
    int32_t best = INT32_MAX, worst = 0;
    uint16_t best_i = 0;
    /* the first radix-select histogram (D >> SP_NNS_HIST_BITS) is counted while the distances are
     * computed, which saves a pass over dist[] */
#if defined(NNS_DIST_ASM)
    for (int b = 0; b < SP_NNS_HIST_BINS; b++) hist[b] = 0;
    int32_t res[3];
    NNS_DIST_ASM(x, n_features, protos, n_protos, angle_table, dist, hist, res);
    worst = res[2];
    best_i = (uint16_t)res[1];
    (void)best;
    (void)stride;
#else
    if (select)
        for (int b = 0; b < SP_NNS_HIST_BINS; b++) hist[b] = 0;
    const int16_t *pp = protos;
    for (uint32_t p = 0; p < n_protos; p++) {
        int32_t d = 0;
        for (uint32_t s = 0; s < stride; s += 4) {
            int32_t dot = dot_q28(x + s, pp + s);
            if (dot < 0) dot = -dot;
            d += sp_angle_q13_fast((uint32_t)dot, angle_table);
        }
        pp += stride;
        dist[p] = d;
        if (d < best) {
            best = d;
            best_i = (uint16_t)p;
        }
        if (d > worst) worst = d;
        if (select) hist[(uint32_t)d >> SP_NNS_HIST_BITS]++;
    }
#endif
    *nearest = best_i;
    if (!select) {
        for (uint32_t p = 0; p < n_protos; p++) sel[p] = (uint16_t)p;
        *dmax = worst;
        return n_protos;
    }
    /* radix select of the k-th smallest distance: high bits (counted above), then low bits within
     * the bin */
    uint32_t below_hi, below_lo;
    const uint32_t hi = hist_find(hist, k, &below_hi);
    for (int b = 0; b < SP_NNS_HIST_BINS; b++) hist[b] = 0;
    for (uint32_t p = 0; p < n_protos; p++) {
        if (((uint32_t)dist[p] >> SP_NNS_HIST_BITS) == hi) hist[dist[p] & (SP_NNS_HIST_BINS - 1)]++;
    }
    const uint32_t lo = hist_find(hist, k - below_hi, &below_lo);
    const int32_t vk = (int32_t)((hi << SP_NNS_HIST_BITS) | lo);
    uint32_t ties = k - below_hi - below_lo; /* entries equal to vk to take, lowest index first */
    int n = 0;
    for (uint32_t p = 0; p < n_protos; p++) {
        const int32_t d = dist[p];
        if (d < vk) {
            sel[n++] = (uint16_t)p;
        } else if (d == vk && ties) {
            sel[n++] = (uint16_t)p;
            ties--;
        }
    }
    *dmax = vk;
    return n;
}

#if NNS_ASM_ARMV6M
/* floor(a * b / 2^32) from 16-bit halves (ARMv6-M has no 32x32->64 multiply; libgcc's
 * __aeabi_lmul costs about 40 instructions): a*b = p3 2^32 + (p1 + p2) 2^16 + p0, and the carry
 * into the high word is that of (p1 & 0xffff) + (p2 & 0xffff) + (p0 >> 16) < 3 * 2^16. */
static inline uint32_t mulhi_u32(uint32_t a, uint32_t b)
{
    const uint32_t al = a & 0xffffu, ah = a >> 16, bl = b & 0xffffu, bh = b >> 16;
    const uint32_t p0 = al * bl, p1 = al * bh, p2 = ah * bl, p3 = ah * bh;
    const uint32_t mid = (p0 >> 16) + (p1 & 0xffffu) + (p2 & 0xffffu);
    return p3 + (p1 >> 16) + (p2 >> 16) + (mid >> 16);
}
#endif

void sp_nns_weights(const int32_t *dist, const uint16_t *sel, uint16_t k, int32_t dmax, uint16_t *w)
{
    uint64_t total = 0;
    int32_t dmin = dmax;
    for (int l = 0; l < k; l++) {
        const int32_t d = dist[sel[l]];
        total += (uint64_t)(dmax - d);
        dmin = d < dmin ? d : dmin;
    }
    if (total == 0) {
        for (int l = 0; l < k; l++) w[l] = (uint16_t)(SP_NNS_WEIGHT_ONE / k);
        return;
    }
    /* w = (u * 2^15 + U/2) / U with 32-bit arithmetic when every numerator fits (the usual case:
     * U < 2^32 and the largest u, that of the smallest distance, below 2^17 with no carry out of
     * the sum), in a loop without the 64-bit fallback; else each quotient in 64 bits */
    const uint32_t umax = (uint32_t)(dmax - dmin), u32 = (uint32_t)total, half = u32 >> 1;
    if ((total >> 32) != 0 || (umax >> (32 - SP_NNS_WEIGHT_BITS)) != 0 || (umax << SP_NNS_WEIGHT_BITS) + half < half) {
        for (int l = 0; l < k; l++) {
            const uint64_t num = ((uint64_t)(uint32_t)(dmax - dist[sel[l]]) << SP_NNS_WEIGHT_BITS) + total / 2;
            w[l] = (uint16_t)(num / total);
        }
        return;
    }
#if NNS_ASM_ARMV6M
    /* ARMv6-M has no divide instruction (libgcc's __udivsi3: about 55 instructions): one division
     * gives r = floor((2^32 - 1) / U), then q' = floor(num * r / 2^32) satisfies q - 2 <= q' <= q
     * for q = floor(num / U) and num < 2^32 (num * r / 2^32 < num / U, and
     * > num / U - num / (U 2^32) - num / 2^32 > num / U - 2), so at most two corrections give q. */
    const uint32_t recip = 0xffffffffu / u32;
    /* num = (dmax - d) 2^15 + U/2 = top - d 2^15 modulo 2^32, exact since num < 2^32 (checked) */
    const uint32_t top = ((uint32_t)dmax << SP_NNS_WEIGHT_BITS) + half;
    for (int l = 0; l < k; l++) {
        const uint32_t num = top - ((uint32_t)dist[sel[l]] << SP_NNS_WEIGHT_BITS);
        uint32_t q = mulhi_u32(num, recip), rem = num - q * u32;
        if (rem >= u32) {
            q++;
            rem -= u32;
        }
        if (rem >= u32) q++;
        w[l] = (uint16_t)q;
    }
#else
    for (int l = 0; l < k; l++)
        w[l] = (uint16_t)((((uint32_t)(dmax - dist[sel[l]]) << SP_NNS_WEIGHT_BITS) + half) / u32);
#endif
}

/* Eq. 2 for one neighbour: acc[4o + c] += s_o * p[4o + c] with s_o = +-wl, the sign making
 * <p_o, first_o> >= 0. The SIMD form multiplies the halfwords in place (SMLABB/SMLABT: the bottom
 * halfword of s, so |s| must fit int16, i.e. wl <= 32767; wl = 32768, one neighbour with all the
 * weight, takes the plain form). Both add the same exact products (no overflow:
 * |acc| <= (2^15 + k) * 2^14 < 2^31), so the result does not depend on the form. */
#if defined(SP_USE_ASM) && SP_HAVE_SIMD
/* firmware/src/sp_nns_armv7em.S: the SIMD form below in 14 instructions per output quaternion */
void sp_nns_blend_one_armv7em(const int16_t *p, const int16_t *first, uint32_t n_outputs, int32_t wl, int32_t *acc);
#endif

static void blend_one(const int16_t *p, const int16_t *first, uint32_t n_outputs, int32_t wl, int32_t *acc)
{
#if defined(SP_USE_ASM) && SP_HAVE_SIMD
    if (wl <= INT16_MAX && n_outputs > 0) {
        sp_nns_blend_one_armv7em(p, first, n_outputs, wl, acc);
        return;
    }
#elif SP_HAVE_SIMD
    if (wl <= INT16_MAX) {
        for (uint32_t o = 0; o < n_outputs; o++) {
            const uint32_t q01 = sp_ld32(p), q23 = sp_ld32(p + 2);
            const int32_t dot = SP_SMLAD(q01, sp_ld32(first), SP_SMUAD(q23, sp_ld32(first + 2)));
            const int32_t s = dot < 0 ? -wl : wl;
            acc[0] = SP_SMLABB((uint32_t)s, q01, acc[0]);
            acc[1] = SP_SMLABT((uint32_t)s, q01, acc[1]);
            acc[2] = SP_SMLABB((uint32_t)s, q23, acc[2]);
            acc[3] = SP_SMLABT((uint32_t)s, q23, acc[3]);
            p += 4;
            first += 4;
            acc += 4;
        }
        return;
    }
#endif
    for (uint32_t o = 0; o < n_outputs; o++) {
        const int32_t s = dot_q28(p, first) < 0 ? -wl : wl;
        acc[0] += s * p[0];
        acc[1] += s * p[1];
        acc[2] += s * p[2];
        acc[3] += s * p[3];
        p += 4;
        first += 4;
        acc += 4;
    }
}

#if NNS_ASM_ARMV6M
/* firmware/src/sp_nns_armv6m.S: the neighbour loop below (and blend_one's plain form) in assembly,
 * its arguments read by offset (0, 4, ..., 24) */
typedef struct {
    const int16_t *proto_out;
    const uint16_t *sel;
    const uint16_t *w;
    uint32_t k;
    const int16_t *first;
    int32_t *acc;
    uint32_t n_outputs;
} sp_blend_args;
typedef char sp_blend_args_layout[(sizeof(sp_blend_args) == 28 && sizeof(void *) == 4) ? 1 : -1];
void sp_nns_blend_armv6m(const sp_blend_args *a);
#endif

void sp_nns_blend(const int16_t *proto_out, uint8_t n_outputs, const uint16_t *sel, const uint16_t *w, uint16_t k,
                  uint16_t nearest, int32_t *acc, int16_t *y)
{
    const uint32_t stride = 4u * n_outputs;
    for (uint32_t i = 0; i < stride; i++) acc[i] = 0;
    const int16_t *first = proto_out + nearest * stride;
#if NNS_ASM_ARMV6M
    if (k > 0 && n_outputs > 0) {
        const sp_blend_args a = {proto_out, sel, w, k, first, acc, n_outputs};
        sp_nns_blend_armv6m(&a);
        k = 0; /* done: only the rounding below is left */
    }
#endif
    for (int l = 0; l < k; l++) {
        const int32_t wl = w[l];
        if (wl == 0) continue; /* adds nothing (the farthest selected always has weight 0) */
        blend_one(proto_out + sel[l] * stride, first, n_outputs, wl, acc);
    }
    for (uint32_t i = 0; i < stride; i++)
        y[i] = sp_sat16(((int64_t)acc[i] + SP_NNS_WEIGHT_ROUND) >> SP_NNS_WEIGHT_BITS);
}
