#include "sp_history.h"

#include "sp_fixed.h"

int sp_history_init(sp_history *h, unsigned depth, unsigned n_sensors)
{
    int ok = depth >= 1u && depth <= SP_HISTORY_MAX_DEPTH && n_sensors >= 1u && n_sensors <= SP_HISTORY_MAX_SENSORS;
    h->depth = (uint8_t)(ok ? depth : 1u);
    h->n_sensors = (uint8_t)(ok ? n_sensors : 1u);
    sp_history_reset(h);
    return ok ? 0 : -1;
}

void sp_history_reset(sp_history *h)
{
    h->seen = 0u;
    h->head = 0u;
}

void sp_history_push(sp_history *h, const int16_t q[][4])
{
    unsigned s, c;
    for (s = 0u; s < h->n_sensors; s++) {
        for (c = 0u; c < 4u; c++) h->ring[h->head][s][c] = q[s][c];
    }
    h->head = (uint8_t)((h->head + 1u) % h->depth);
    if (h->seen < h->depth) h->seen++;
}

const int16_t *sp_history_past(const sp_history *h, unsigned d, unsigned sensor, const int16_t now[4])
{
    unsigned back, slot;
    if (h->seen == 0u || d < 1u || d > h->depth || sensor >= h->n_sensors) return now;
    back = d < h->seen ? d : h->seen;
    slot = (h->head + h->depth - back) % h->depth;
    return h->ring[slot][sensor];
}

void sp_history_motion(const sp_history *h, unsigned d, const int16_t now[][4], int16_t m[][4])
{
    unsigned s;
    for (s = 0u; s < h->n_sensors; s++) {
        sp_qmul_conj(sp_history_past(h, d, s, now[s]), now[s], m[s]);
        sp_canonical(m[s]);
    }
}

void sp_motion_inputs(const int16_t m[4], unsigned gain_shift, int16_t out[3])
{
    unsigned c;
    for (c = 0u; c < 3u; c++) out[c] = sp_sat16((int64_t)m[c + 1u] * ((int64_t)1 << (gain_shift & 15u)));
}

unsigned sp_motion_depth(uint32_t delta_us, uint16_t rate_hz)
{
    const uint64_t n = ((uint64_t)delta_us * rate_hz + 500000u) / 1000000u;
    return n < 1u ? 1u : (n > 65535u ? 65535u : (unsigned)n);
}
