/* The MLP and NNS kernels (caller-owned buffers, no allocation). */
#ifndef SP_KERNELS_H
#define SP_KERNELS_H

#include <stdint.h>

#include "sp_scheme.h" /* SP_ACT_*, SP_NNS_* (generated) */
#include "sp_simd.h"
#include "sp_types.h"

/* requantise one accumulator: (acc * M + 2^(n-1)) >> n, then clamp */
int16_t sp_requant(int32_t acc, int32_t mult, uint8_t shift, uint8_t hidden);

/* One dense layer: x has in_pad int16 (4-byte aligned, padding zero), y gets out_pad int16 (4-byte
 * aligned);
 * acc: out_pad int32 scratch. */
void sp_dense(const sp_dense_layer *layer, const int16_t *x, int16_t *y, int32_t *acc);
void sp_dense_portable(const sp_dense_layer *layer, const int16_t *x, int16_t *y, int32_t *acc);
#if SP_HAVE_SIMD
void sp_dense_simd(const sp_dense_layer *layer, const int16_t *x, int16_t *y, int32_t *acc);
#endif
/* 1 if sp_dense uses the SIMD (SXTB16/SMLAD) path in this build */
int sp_dense_is_simd(void);

/* Eq. 1 distances (sum over features of 2*arccos(|dot|), Q13) of x to every prototype and the set of
 * the k nearest: the same set as a stable sort's first k (ties: lower index). dist: n_protos scratch,
 * hist: SP_NNS_HIST_BINS scratch, sel: k indices (ascending index order). Writes the k-th smallest
 * distance to *dmax and the nearest prototype (lowest index among equals) to *nearest.
 * Distances must stay below 2^18 (codegen allows at most 10 feature quaternions). Returns k used. */
int sp_nns_select(const int16_t *x, uint8_t n_features, const int16_t *protos, uint16_t n_protos, uint16_t k,
                  const uint16_t *angle_table, int32_t *dist, uint16_t *hist, uint16_t *sel, int32_t *dmax,
                  uint16_t *nearest);
/* Eq. 3 weights in Q15 for the selected: u = dmax - d, w = (u * 2^15 + U/2) / U (uniform if U = 0). */
void sp_nns_weights(const int32_t *dist, const uint16_t *sel, uint16_t k, int32_t dmax, uint16_t *w);
/* Eq. 2: weighted sum of the selected outputs, each sign-aligned to the nearest's, rounded to Q14
 * (unnormalised). acc: n_outputs * 4 scratch; y: n_outputs * 4. */
void sp_nns_blend(const int16_t *proto_out, uint8_t n_outputs, const uint16_t *sel, const uint16_t *w, uint16_t k,
                  uint16_t nearest, int32_t *acc, int16_t *y);

#endif /* SP_KERNELS_H */
