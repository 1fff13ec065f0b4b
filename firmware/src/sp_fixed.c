/* Fixed-point quaternion maths; see sp_fixed.h and codegen/golden.py (the reference). */
#include "sp_fixed.h"

int16_t sp_sat16(int64_t v)
{
    if (v > INT16_MAX) return INT16_MAX;
    if (v < INT16_MIN) return INT16_MIN;
    return (int16_t)v;
}

static int16_t round_q28(int64_t s) { return sp_sat16((s + SP_Q_ROUND) >> SP_Q_FRAC_BITS); }

void sp_qmul(const int16_t a[4], const int16_t b[4], int16_t out[4])
{
    const int64_t aw = a[0], ax = a[1], ay = a[2], az = a[3];
    const int64_t bw = b[0], bx = b[1], by = b[2], bz = b[3];
    const int64_t w = aw * bw - ax * bx - ay * by - az * bz;
    const int64_t x = aw * bx + ax * bw + ay * bz - az * by;
    const int64_t y = aw * by - ax * bz + ay * bw + az * bx;
    const int64_t z = aw * bz + ax * by - ay * bx + az * bw;
    out[0] = round_q28(w);
    out[1] = round_q28(x);
    out[2] = round_q28(y);
    out[3] = round_q28(z);
}

void sp_qmul_bounded(const int16_t a[4], const int16_t b[4], int16_t out[4])
{
    /* |a|, |b| components <= 17408 (1.0625): each sum <= 4 * 17408^2 < 2^31 - 2^13 */
    const int32_t aw = a[0], ax = a[1], ay = a[2], az = a[3];
    const int32_t bw = b[0], bx = b[1], by = b[2], bz = b[3];
    const int32_t w = aw * bw - ax * bx - ay * by - az * bz;
    const int32_t x = aw * bx + ax * bw + ay * bz - az * by;
    const int32_t y = aw * by - ax * bz + ay * bw + az * bx;
    const int32_t z = aw * bz + ax * by - ay * bx + az * bw;
    out[0] = sp_sat16((w + SP_Q_ROUND) >> SP_Q_FRAC_BITS);
    out[1] = sp_sat16((x + SP_Q_ROUND) >> SP_Q_FRAC_BITS);
    out[2] = sp_sat16((y + SP_Q_ROUND) >> SP_Q_FRAC_BITS);
    out[3] = sp_sat16((z + SP_Q_ROUND) >> SP_Q_FRAC_BITS);
}

void sp_qmul_conj_bounded(const int16_t a[4], const int16_t b[4], int16_t out[4])
{
    const int16_t c[4] = {a[0], (int16_t)-a[1], (int16_t)-a[2], (int16_t)-a[3]};
    sp_qmul_bounded(c, b, out);
}

void sp_qmul_conj(const int16_t a[4], const int16_t b[4], int16_t out[4])
{
    int16_t c[4];
    c[0] = a[0];
    c[1] = sp_sat16(-(int32_t)a[1]);
    c[2] = sp_sat16(-(int32_t)a[2]);
    c[3] = sp_sat16(-(int32_t)a[3]);
    sp_qmul(c, b, out);
}

void sp_canonical(int16_t q[4])
{
    if (q[0] < 0) {
        for (int i = 0; i < 4; i++) q[i] = sp_sat16(-(int32_t)q[i]);
    }
}

uint32_t sp_isqrt32(uint32_t n)
{
    /* Newton's method from above: x0 = 2^ceil(bits/2) >= sqrt(n); x_{k+1} = (x_k + n / x_k) / 2
     * decreases until it reaches floor(sqrt(n)) exactly (a few hardware divisions) */
    if (n < 2) return n;
    const int bits = 32 - __builtin_clz(n);
    uint32_t x = (uint32_t)1 << ((bits + 1) / 2);
    for (;;) {
        const uint32_t y = (x + n / x) >> 1;
        if (y >= x) return x;
        x = y;
    }
}

uint32_t sp_isqrt64(uint64_t n)
{
    if (n <= UINT32_MAX) return sp_isqrt32((uint32_t)n);
    uint64_t r = 0, bit = (uint64_t)1 << 62;
    while (bit > n) bit >>= 2;
    while (bit) {
        if (n >= r + bit) {
            n -= r + bit;
            r = (r >> 1) + bit;
        } else {
            r >>= 1;
        }
        bit >>= 2;
    }
    return (uint32_t)r;
}

static int32_t div_round_away(int32_t a, int32_t b)
{ /* b > 0 */
    return a >= 0 ? (a + b / 2) / b : -((-a + b / 2) / b);
}

void sp_normalize(const int16_t y[4], int16_t out[4])
{
    uint64_t n2 = 0;
    for (int i = 0; i < 4; i++) n2 += (uint64_t)((int32_t)y[i] * (int32_t)y[i]); /* <= 2^32 */
    /* 2^32 only for (-32768, -32768, -32768, -32768), whose norm is exactly 2^16 (it wrapped to 0
     * in 32 bits, and the identity came out where the golden model gives (-8192, ...)) */
    const uint32_t r = n2 > 0xFFFFFFFFu ? 65536u : sp_isqrt32((uint32_t)n2);
    if (r == 0) {
        out[0] = SP_Q_ONE;
        out[1] = out[2] = out[3] = 0;
        return;
    }
    for (int i = 0; i < 4; i++) out[i] = sp_sat16(div_round_away((int32_t)y[i] * SP_Q_ONE, (int32_t)r));
}

void sp_inclination(const int16_t p[4], int16_t out[4])
{
    const int64_t w = p[0], x = p[1], y = p[2], z = p[3];
    int64_t fx = (int64_t)SP_PRODUCT_ONE - 2 * (y * y + z * z); /* exact Q28 */
    int64_t fy = 2 * (x * y + w * z);
    const uint64_t ax = (uint64_t)(fx < 0 ? -fx : fx), ay = (uint64_t)(fy < 0 ? -fy : fy);
    const uint64_t m = ax > ay ? ax : ay;
    int16_t qz[4] = {SP_Q_ONE, 0, 0, 0};
    if (m != 0) {
        const int bits = 64 - __builtin_clzll(m);
        const int k = bits > SP_INCL_BITS ? bits - SP_INCL_BITS : 0;
        const int32_t fx14 = (int32_t)(fx >> k), fy14 = (int32_t)(fy >> k); /* |.| <= 2^SP_INCL_BITS */
        const uint32_t h = sp_isqrt32((uint32_t)(fx14 * fx14) + (uint32_t)(fy14 * fy14));
        if (h != 0) {
            const int32_t t = div_round_away(fy14 * (1 << SP_INCL_SIN_FRAC_BITS), (int32_t)h); /* sin(yaw), Q16 */
            const int32_t afx = fx14 < 0 ? -fx14 : fx14;
            /* the larger half-angle component from a square root, the other from sin yaw = 2 c s */
            const uint32_t q = ((uint32_t)((int32_t)h + afx) << SP_INCL_SIN_FRAC_BITS) / h;
            const int32_t big = (int32_t)sp_isqrt32(q << SP_INCL_HALF_SHIFT);
            const int32_t small = big ? div_round_away((t < 0 ? -t : t) * (1 << SP_INCL_HALF_SHIFT), big) : 0;
            int32_t c = fx14 >= 0 ? big : small;
            int32_t s = fx14 >= 0 ? small : big;
            if (fy14 < 0) s = -s;
            qz[0] = sp_sat16(c);
            qz[3] = sp_sat16(-s);
        }
    }
    sp_qmul_bounded(qz, p, out); /* |qz| <= 1, |p| <= 1.01 (validated input) */
}

int32_t sp_angle_q13(uint32_t abs_dot_q28, const uint16_t *table)
{
    const uint32_t one = (uint32_t)SP_PRODUCT_ONE;
    const uint32_t t = abs_dot_q28 >= one ? 0u : one - abs_dot_q28;
    if (t < (uint32_t)SP_ANGLE_DIRECT) return table[t];
    const int e = 31 - __builtin_clz(t); /* floor(log2 t), one CLZ on Cortex-M */
    const int fb = e - SP_ANGLE_SEG_BITS;
    const uint32_t m = (t >> fb) - (uint32_t)SP_ANGLE_DIRECT;
    uint32_t frac = t & ((1u << fb) - 1u);
    int bits = fb;
    if (bits > SP_ANGLE_INTERP_BITS) {
        frac >>= (bits - SP_ANGLE_INTERP_BITS);
        bits = SP_ANGLE_INTERP_BITS;
    }
    const uint32_t base = (uint32_t)SP_ANGLE_DIRECT + (uint32_t)(e - SP_ANGLE_MIN_EXP) * SP_ANGLE_KNOTS + m;
    const int32_t a = table[base], b = table[base + 1];
    return a + (int32_t)(((b - a) * (int32_t)frac + ((1 << bits) >> 1)) >> bits);
}
