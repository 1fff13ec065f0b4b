/* The combination rule of an mlp+nns model (SP_KIND_MLP_NNS): the sign-aligned weighted average of the
 * MLP's and the NNS's Q14 raw output quaternion, normalised (codegen/golden_combine.py, the golden twin;
 * the rule and why: sparsepose/core/combine.py, docs/learners.md). */
#ifndef SP_COMBINE_H
#define SP_COMBINE_H

#include <stdint.h>

/* out = normalize(round((a * u_m + (2^14 - a) * u_n) / 2^14)) with u_m = normalize(qm), u_n =
 * normalize(qn) flipped when <u_m, u_n> < 0; a = alpha_q14 in 0..2^14 (a = 2^14: u_m, a = 0: u_n;
 * values above 2^14 count as 2^14). out is a unit Q14 quaternion; it may alias qm or qn. */
void sp_combine(const int16_t qm[4], const int16_t qn[4], uint16_t alpha_q14, int16_t out[4]);

#endif /* SP_COMBINE_H */
