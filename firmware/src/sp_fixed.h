/* Fixed-point quaternion maths (Q14 int16), integer square roots and the eq. 1 angle table.
 * Mirrors codegen/golden.py operation for operation. */
#ifndef SP_FIXED_H
#define SP_FIXED_H

#include <stdint.h>

#include "sp_scheme.h" /* SP_Q_*, SP_PRODUCT_*, SP_INCL_*, SP_ANGLE_* (generated) */

int16_t sp_sat16(int64_t v);
/* out = a (x) b: exact Q28 sums, round half up to Q14, int16 saturation. out may alias a or b. */
void sp_qmul(const int16_t a[4], const int16_t b[4], int16_t out[4]);
/* The same in 32-bit arithmetic, for operands whose components are all within +-17408 (1.0625);
 * every product in sp_infer is (validated inputs <= 1.01, references and normalised values <= 1,
 * pelvis-relative values <= 1.01^2), so both give identical results there. */
void sp_qmul_bounded(const int16_t a[4], const int16_t b[4], int16_t out[4]);
void sp_qmul_conj_bounded(const int16_t a[4], const int16_t b[4], int16_t out[4]);
/* out = conj(a) (x) b */
void sp_qmul_conj(const int16_t a[4], const int16_t b[4], int16_t out[4]);
void sp_canonical(int16_t q[4]);
uint32_t sp_isqrt32(uint32_t n);
uint32_t sp_isqrt64(uint64_t n);
/* Unit length in Q14: round_half_away(y * 2^14 / isqrt(sum y^2)); zero -> identity. */
void sp_normalize(const int16_t y[4], int16_t out[4]);
/* Pelvis inclination q_z(-yaw) (x) p, yaw from the forward axis (see golden.inclination). */
void sp_inclination(const int16_t p[4], int16_t out[4]);
/* 2*arccos(|dot|) in Q13 radians from |dot| in Q28 (values above 2^28 clamp). */
int32_t sp_angle_q13(uint32_t abs_dot_q28, const uint16_t *table);

#endif /* SP_FIXED_H */
