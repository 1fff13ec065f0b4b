/* The stream output smoother (sp_smooth.h), step for step as codegen/golden_smooth.py. */
#include "sp_smooth.h"

#include <string.h>

#include "sp_combine.h"
#include "sp_fixed.h"

uint16_t sp_smooth_cutoff_alpha(uint32_t cutoff_mhz, uint16_t rate_hz)
{
    const uint64_t w = ((uint64_t)cutoff_mhz * SP_TWO_PI_Q16) >> 16;
    const uint64_t den = w + 1000u * (uint64_t)rate_hz;
    return (uint16_t)((w * SP_Q_ONE + den / 2u) / den); /* <= 2^14: w / den <= 1 */
}

void sp_smooth_reset(sp_smooth *s)
{
    s->started = 0;
    for (unsigned i = 0; i < SP_SMOOTH_MAX_STAGES; i++) memset(s->stage[i].speed, 0, sizeof s->stage[i].speed);
}

void sp_smooth_init(sp_smooth *s, uint16_t rate_hz, uint32_t segments, uint8_t stages)
{
    memset(s, 0, sizeof *s);
    s->segments = segments;
    s->rate_hz = rate_hz;
    s->speed_alpha = sp_smooth_cutoff_alpha(SP_SMOOTH_SPEED_CUTOFF_MHZ, rate_hz);
    s->stages = stages < 1 ? 1 : stages > SP_SMOOTH_MAX_STAGES ? SP_SMOOTH_MAX_STAGES : stages;
}

/* (v + 2^13) >> 14 on a signed 64-bit value: round half up, arithmetic shift (as golden round_shift). */
static int64_t round_q14(int64_t v) { return (v + SP_Q_ROUND) >> SP_Q_FRAC_BITS; }

static void step_segment(const sp_smooth *s, sp_smooth_stage *st, int seg, int16_t x[4])
{
    int32_t dot = 0; /* unit Q14 components: |dot| <= 2^28 + a few LSB */
    for (int c = 0; c < 4; c++) dot += (int32_t)x[c] * st->prev[seg][c];
    uint32_t chord2 = 0; /* near hemisphere: <= 2 * (2^14 + 1)^2 */
    for (int c = 0; c < 4; c++) {
        const int32_t d = (int32_t)x[c] - (dot < 0 ? -(int32_t)st->prev[seg][c] : (int32_t)st->prev[seg][c]);
        chord2 += (uint32_t)(d * d);
    }
    const int64_t v = 2 * (int64_t)sp_isqrt32(chord2) * s->rate_hz; /* rad/s, Q14 */
    const int64_t speed = st->speed[seg] + round_q14((int64_t)s->speed_alpha * (v - st->speed[seg]));
    st->speed[seg] = (int32_t)speed; /* 0 <= speed <= max v < 2^26 */
    const uint32_t cutoff = SP_SMOOTH_MIN_CUTOFF_MHZ + (uint32_t)round_q14((int64_t)SP_SMOOTH_BETA_MHZ * speed);
    uint16_t alpha = sp_smooth_cutoff_alpha(cutoff, s->rate_hz);
    if (alpha < SP_SMOOTH_ALPHA_MIN_Q14) alpha = SP_SMOOTH_ALPHA_MIN_Q14;
    for (int c = 0; c < 4; c++) st->prev[seg][c] = x[c];
    sp_combine(x, st->y[seg], alpha, st->y[seg]);
    sp_canonical(st->y[seg]);
    for (int c = 0; c < 4; c++) x[c] = st->y[seg][c];
}

void sp_smooth_step(sp_smooth *s, int16_t pose[SP_NUM_SEGMENTS][4])
{
    for (int seg = 0; seg < SP_NUM_SEGMENTS; seg++) {
        if ((s->segments >> seg & 1u) == 0u) continue;
        for (int i = 0; i < s->stages; i++) {
            sp_smooth_stage *st = &s->stage[i];
            if (!s->started) {
                for (int c = 0; c < 4; c++) st->y[seg][c] = st->prev[seg][c] = pose[seg][c];
            } else {
                step_segment(s, st, seg, pose[seg]); /* pose[seg] becomes this stage's answer */
            }
        }
    }
    s->started = 1;
}
