/* The eq. 1 angle lookup, inline for the NNS distance loop: the same function as sp_angle_q13
 * (sp_fixed.c, golden.angle_q13), reformulated so that one shift pair replaces the per-octave branch.
 *
 * For T = 2^28 - |dot| >= SP_ANGLE_DIRECT and c = clz(T), u = (T << c) >> (31 - SEG - INTERP) has
 * 1 + SEG + INTERP bits: its top SEG + 1 bits are 2^SEG + m (the knot within the octave e = 31 - c)
 * and its low INTERP bits the interpolation fraction. In octaves with fewer than INTERP fraction
 * bits (fb = e - SEG < INTERP) the shift is a left shift by INTERP - fb and the fraction is
 * frac * 2^(INTERP - fb); then ((b - a) * frac * 2^(INTERP-fb) + 2^(INTERP-1)) >> INTERP
 * == ((b - a) * frac + 2^(fb-1)) >> fb exactly (numerator and divisor scaled by the same power of
 * two; fb = 0 gives a in both), so the result is bit-identical. The knot index is
 * DIRECT + (e - MIN_EXP) * KNOTS + m = (31 - MIN_EXP - c) * KNOTS + (u >> INTERP), because
 * DIRECT == 2^SEG. firmware/tests/test_kernels.c compares it with sp_angle_q13 over every T < 2^20
 * and a sweep up to 2^28. */
#ifndef SP_ARCCOS_H
#define SP_ARCCOS_H

#include <stdint.h>

#include "sp_scheme.h"

#if SP_ANGLE_DIRECT != (1 << SP_ANGLE_SEG_BITS)
#error "sp_arccos.h assumes SP_ANGLE_DIRECT == 2^SP_ANGLE_SEG_BITS"
#endif

static inline int32_t sp_angle_q13_fast(uint32_t abs_dot_q28, const uint16_t *table)
{
    const uint32_t one = (uint32_t)SP_PRODUCT_ONE;
    const uint32_t t = abs_dot_q28 >= one ? 0u : one - abs_dot_q28;
    if (t < (uint32_t)SP_ANGLE_DIRECT) return table[t];
    const uint32_t c = (uint32_t)__builtin_clz(t);
    const uint32_t u = (t << c) >> (31 - SP_ANGLE_SEG_BITS - SP_ANGLE_INTERP_BITS);
    const uint16_t *k = table + (31u - SP_ANGLE_MIN_EXP - c) * SP_ANGLE_KNOTS + (u >> SP_ANGLE_INTERP_BITS);
    const int32_t a = k[0], b = k[1];
    const int32_t frac = (int32_t)(u & ((1u << SP_ANGLE_INTERP_BITS) - 1u));
    return a + (((b - a) * frac + (1 << (SP_ANGLE_INTERP_BITS - 1))) >> SP_ANGLE_INTERP_BITS);
}

#endif /* SP_ARCCOS_H */
