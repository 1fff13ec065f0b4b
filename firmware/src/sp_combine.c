/* The combination rule (sp_combine.h), step for step as codegen/golden_combine.py. */
#include "sp_combine.h"

#include "sp_fixed.h"

void sp_combine(const int16_t qm[4], const int16_t qn[4], uint16_t alpha_q14, int16_t out[4])
{
    int16_t um[4], un[4];
    sp_normalize(qm, um);
    sp_normalize(qn, un);
    const int32_t a = alpha_q14 > SP_Q_ONE ? SP_Q_ONE : (int32_t)alpha_q14;
    if (a == SP_Q_ONE || a == 0) {
        const int16_t *u = a == 0 ? un : um;
        for (int c = 0; c < 4; c++) out[c] = u[c];
        return;
    }
    int32_t dot = 0; /* |u| <= 2^14 per component: |dot| <= 2^30 */
    for (int c = 0; c < 4; c++) dot += (int32_t)um[c] * un[c];
    const int32_t b = dot < 0 ? a - SP_Q_ONE : SP_Q_ONE - a; /* the flip folded into the weight */
    int16_t t[4];
    for (int c = 0; c < 4; c++) {
        const int32_t s = a * um[c] + b * un[c];                               /* |s| <= 2^14 * 2^14 */
        t[c] = (int16_t)((s + (1 << (SP_Q_FRAC_BITS - 1))) >> SP_Q_FRAC_BITS); /* round half up, |t| <= 2^14 */
    }
    sp_normalize(t, out);
}
