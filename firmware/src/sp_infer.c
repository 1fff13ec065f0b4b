/* Pose assembly: input checks, per-half features, MLP or NNS or both (mlp+nns, combined by
 * sp_combine.c), output transform, the 23-segment pose. */
#include "sp_infer.h"

#include <stddef.h>

#include "sp_combine.h"
#include "sp_fixed.h"
#include "sp_history.h"
#include "sp_kernels.h"
#include "sp_types.h"

#if SP_MODEL_KIND_ID != 0
typedef char sp_hist_size_check[(SP_WS_HIST_LEN == SP_NNS_HIST_BINS) ? 1 : -1];
#endif

int sp_check_quaternion(const int16_t q[4])
{
    int zero = 1;
    for (int i = 0; i < 4; i++) {
        if (q[i] == SP_INPUT_SENTINEL) return SP_ERR_INPUT_NAN_LIKE;
        if (q[i] != 0) zero = 0;
    }
    if (zero) return SP_ERR_INPUT_NAN_LIKE;
    int32_t n2 = 0;
    for (int i = 0; i < 4; i++) {
        const int32_t c = q[i];
        if (c > SP_RANGE_MAX_Q14 || c < -SP_RANGE_MAX_Q14) return SP_ERR_INPUT_RANGE;
        n2 += c * c; /* |c| <= SP_RANGE_MAX_Q14: 4 c^2 fits */
    }
    const int32_t dev = n2 - (int32_t)SP_PRODUCT_ONE;
    if (dev > SP_UNIT_TOL_Q28 || dev < -SP_UNIT_TOL_Q28) return SP_ERR_INPUT_NOT_UNIT;
    return SP_OK;
}

static void run_half(const sp_model_desc *m, const sp_half_desc *h, const int16_t sensors[][4], const sp_history *hist,
                     int16_t pose[SP_NUM_SEGMENTS][4], sp_workspace *ws)
{
    const int16_t *pelvis = sensors[h->input_sensors[0]];
    int16_t *feat = ws->feat.v;
    int nf = 0;
    for (int j = 1; j < h->n_inputs; j++) {
        int16_t *rel = ws->rel[j - 1];
        sp_qmul_conj_bounded(pelvis, sensors[h->input_sensors[j]], rel);
        int16_t *dst = pose[h->input_segments[j]];
        for (int c = 0; c < 4; c++) dst[c] = rel[c];
        sp_canonical(dst);
        sp_qmul_conj_bounded(h->input_ref[nf], rel, feat + 4 * nf);
        sp_canonical(feat + 4 * nf);
        nf++;
    }
    if (h->inclination) {
        int16_t inc[4];
        sp_inclination(pelvis, inc);
        sp_qmul_conj_bounded(h->input_ref[nf], inc, feat + 4 * nf);
        sp_canonical(feat + 4 * nf);
        nf++;
    }
    /* motion: canonical(past* (x) now) per input sensor, past = the frame hist->depth back (now
     * itself without a history or before the stream's first frame: zero motion) */
    for (int j = 0; j < h->n_motion; j++) {
        const unsigned s = h->input_sensors[j];
        const int16_t *past = hist != NULL ? sp_history_past(hist, hist->depth, s, sensors[s]) : sensors[s];
        sp_qmul_conj(past, sensors[s], feat + 4 * nf);
        sp_canonical(feat + 4 * nf);
        nf++;
    }
    if (h->n_outputs == 0) return;
    const int16_t *y = NULL;
    const int16_t *yn = NULL; /* mlp+nns: the NNS member's output (y is the MLP's) */
    if (m->kind != SP_KIND_NNS) {
        /* in_pad = 4 * n_features: the MLP (member) reads the orientation features only, so the
         * motion features after them (an NNS member's) are neither read nor cleared here */
        const int in_pad = h->layers[0].in_pad;
        for (int i = 4 * nf; i < in_pad; i++) feat[i] = 0;
        const int16_t *x = feat;
        for (int l = 0; l < h->n_layers; l++) {
            int16_t *out = ws->act[l & 1].v;
            sp_dense(&h->layers[l], x, out, ws->acc32);
            x = out;
        }
        y = x;
    }
    if (m->kind != SP_KIND_MLP) {
        /* into the activation buffer the MLP's last layer did not write (act[0] for an NNS) */
        int16_t *out = ws->act[h->n_layers & 1].v;
        int32_t dmax;
        uint16_t nearest;
        const int k = sp_nns_select(feat, (uint8_t)nf, h->proto_in, h->n_protos, h->k, m->angle_table, ws->dist,
                                    ws->hist, ws->sel, &dmax, &nearest);
        sp_nns_weights(ws->dist, ws->sel, (uint16_t)k, dmax, ws->w);
        sp_nns_blend(h->proto_out, h->n_outputs, ws->sel, ws->w, (uint16_t)k, nearest, ws->acc, out);
        if (y == NULL)
            y = out;
        else
            yn = out;
    }
    const uint16_t alpha = yn != NULL ? sp_model_alpha_get() : 0u;
    for (int o = 0; o < h->n_outputs; o++) {
        int16_t u[4];
        int16_t *dst = pose[h->output_segments[o]];
        if (yn != NULL)
            sp_combine(y + 4 * o, yn + 4 * o, alpha, u); /* already unit */
        else
            sp_normalize(y + 4 * o, u);
        sp_qmul_bounded(h->output_ref[o], u, dst);
        sp_canonical(dst);
    }
}

int sp_infer(const int16_t sensors_q14[][4], int16_t pose_q14[SP_NUM_SEGMENTS][4], sp_workspace *ws)
{
    return sp_infer_stream(sensors_q14, NULL, pose_q14, ws);
}

int sp_infer_stream(const int16_t sensors_q14[][4], const sp_history *hist, int16_t pose_q14[SP_NUM_SEGMENTS][4],
                    sp_workspace *ws)
{
    if (sensors_q14 == NULL || pose_q14 == NULL || ws == NULL) return SP_ERR_NULL;
    const sp_model_desc *m = sp_model_desc_get();
    for (int s = 0; s < m->n_sensors; s++) {
        const int rc = sp_check_quaternion(sensors_q14[s]);
        if (rc != SP_OK) return rc;
    }
    pose_q14[0][0] = SP_Q_ONE;
    pose_q14[0][1] = pose_q14[0][2] = pose_q14[0][3] = 0;
    run_half(m, m->halves[0], sensors_q14, hist, pose_q14, ws);
    run_half(m, m->halves[1], sensors_q14, hist, pose_q14, ws);
    return SP_OK;
}

int sp_infer_half(int half, const int16_t sensors_q14[][4], int16_t pose_q14[SP_NUM_SEGMENTS][4], sp_workspace *ws)
{
    if (sensors_q14 == NULL || pose_q14 == NULL || ws == NULL || half < 0 || half > 1) return SP_ERR_NULL;
    const sp_model_desc *m = sp_model_desc_get();
    run_half(m, m->halves[half], sensors_q14, NULL, pose_q14, ws);
    return SP_OK;
}

uint32_t sp_infer_output_segments(void)
{
    const sp_model_desc *m = sp_model_desc_get();
    uint32_t mask = 0;
    for (int h = 0; h < 2; h++) {
        for (int o = 0; o < m->halves[h]->n_outputs; o++) mask |= 1ul << m->halves[h]->output_segments[o];
    }
    return mask;
}
