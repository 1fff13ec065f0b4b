/* 16-bit SIMD helpers: ACLE intrinsics on Cortex-M with the DSP extension, an exact C emulation
 * elsewhere (SP_EMULATE_SIMD, so the host can test the SIMD kernels bit for bit). */
#ifndef SP_SIMD_H
#define SP_SIMD_H

#include <stdint.h>
#include <string.h>

#if defined(__ARM_FEATURE_SIMD32) && __ARM_FEATURE_SIMD32 && !defined(SP_PORTABLE)
#include <arm_acle.h>
#define SP_HAVE_SIMD 1
#define SP_SXTB16(x) ((uint32_t)__sxtb16((int8x4_t)(x)))
/* SXTB16 with its built-in rotation (gcc does not fuse a separate ROR into it) */
static inline uint32_t sp_sxtb16_ror8(uint32_t x)
{
    uint32_t r;
    __asm("sxtb16 %0, %1, ror #8" : "=r"(r) : "r"(x));
    return r;
}
#define SP_SXTB16_ROR8(x)   sp_sxtb16_ror8((uint32_t)(x))
#define SP_SMLAD(a, b, acc) __smlad((int16x2_t)(a), (int16x2_t)(b), (acc))
#define SP_SMUAD(a, b)      __smuad((int16x2_t)(a), (int16x2_t)(b))
/* acc + bottom(a) * bottom(b), acc + bottom(a) * top(b) (signed halfwords) */
#define SP_SMLABB(a, b, acc) __smlabb((int32_t)(a), (int32_t)(b), (acc))
#define SP_SMLABT(a, b, acc) __smlabt((int32_t)(a), (int32_t)(b), (acc))
#elif defined(SP_EMULATE_SIMD)
#define SP_HAVE_SIMD         1
static inline uint32_t sp_emu_sxtb16(uint32_t x)
{
    uint32_t lo = (uint32_t)(uint16_t)(int16_t)(int8_t)(uint8_t)(x & 0xffu);
    uint32_t hi = (uint32_t)(uint16_t)(int16_t)(int8_t)(uint8_t)((x >> 16) & 0xffu);
    return lo | (hi << 16);
}
static inline int32_t sp_emu_smlad(uint32_t a, uint32_t b, int32_t acc)
{
    int32_t p0 = (int32_t)(int16_t)(uint16_t)(a & 0xffffu) * (int32_t)(int16_t)(uint16_t)(b & 0xffffu);
    int32_t p1 = (int32_t)(int16_t)(uint16_t)(a >> 16) * (int32_t)(int16_t)(uint16_t)(b >> 16);
    /* the hardware wraps modulo 2^32; codegen proves the sums never overflow */
    return (int32_t)((uint32_t)acc + (uint32_t)p0 + (uint32_t)p1);
}
#define SP_SXTB16(x)         sp_emu_sxtb16((uint32_t)(x))
#define SP_SXTB16_ROR8(x)    sp_emu_sxtb16(((uint32_t)(x) >> 8) | ((uint32_t)(x) << 24))
#define SP_SMLAD(a, b, acc)  sp_emu_smlad((uint32_t)(a), (uint32_t)(b), (acc))
#define SP_SMUAD(a, b)       sp_emu_smlad((uint32_t)(a), (uint32_t)(b), 0)
static inline int32_t sp_emu_smlabx(uint32_t a, uint32_t b_half, int32_t acc)
{
    const int32_t p = (int32_t)(int16_t)(uint16_t)(a & 0xffffu) * (int32_t)(int16_t)(uint16_t)(b_half & 0xffffu);
    return (int32_t)((uint32_t)acc + (uint32_t)p); /* wraps like the hardware; never overflows here */
}
#define SP_SMLABB(a, b, acc) sp_emu_smlabx((uint32_t)(a), (uint32_t)(b), (acc))
#define SP_SMLABT(a, b, acc) sp_emu_smlabx((uint32_t)(a), (uint32_t)(b) >> 16, (acc))
#else
#define SP_HAVE_SIMD 0
#endif

/* Aligned-or-not 32-bit load without aliasing trouble (compiles to one LDR). */
static inline uint32_t sp_ld32(const void *p)
{
    uint32_t v;
    memcpy(&v, p, sizeof v);
    return v;
}

#endif /* SP_SIMD_H */
