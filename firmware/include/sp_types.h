/* Model descriptors: what the generated headers (sp_mlp.h / sp_nns.h) fill in, in flash. */
#ifndef SP_TYPES_H
#define SP_TYPES_H

#include <stdint.h>

#include "sp_scheme.h" /* SP_NUM_SEGMENTS, SP_KIND_* (generated) */

/* One dense layer. Weights are int8, interleaved for the kernel: for each group of 4 output rows,
 * for each chunk of 4 inputs, the 4 rows' 4 weights, each as bytes (w0, w2, w1, w3) so that
 * SXTB16 / SXTB16 ROR 8 yield the halfword pairs (w0, w1) and (w2, w3). Rows and inputs are
 * zero-padded to multiples of 4 (out_pad, in_pad). */
typedef struct {
    uint16_t n_in, n_out, in_pad, out_pad;
    const int8_t *weight; /* out_pad * in_pad, interleaved as above */
    const int32_t *bias;  /* out_pad, accumulator scale */
    const int32_t *mult;  /* out_pad, requantisation multiplier M in [2^30, 2^31) */
    const uint8_t *shift; /* out_pad, requantisation shift n */
    uint8_t hidden;       /* 1: hardtanh clamp [SP_ACT_MIN, SP_ACT_MAX]; 0: int16 saturation */
    uint8_t min_shift;    /* smallest shift[] of the layer (>= 33 enables the high-word path) */
} sp_dense_layer;

typedef struct {
    uint8_t n_inputs;              /* sensed segments of this half, pelvis first */
    const uint8_t *input_sensors;  /* index into the sp_infer sensor array */
    const uint8_t *input_segments; /* body segment index */
    uint8_t n_features;            /* n_inputs - 1 (+1 with the pelvis inclination) */
    uint8_t inclination;
    uint8_t n_outputs;
    const uint8_t *output_segments;
    const int16_t (*input_ref)[4];  /* n_features, Q14 */
    const int16_t (*output_ref)[4]; /* n_outputs, Q14 */
    /* MLP (and the MLP member of an mlp+nns half, on the n_features orientation features) */
    uint8_t n_layers;
    const sp_dense_layer *layers;
    /* NNS (and the NNS member of an mlp+nns half) */
    uint16_t n_protos;
    uint16_t k;
    const int16_t *proto_in;  /* n_protos * (n_features + n_motion) * 4, Q14 */
    const int16_t *proto_out; /* n_protos * n_outputs * 4, Q14 */
    /* NNS with motion: after the n_features orientation features, one feature per input sensor,
     * canonical(q(t - delta)* (x) q(t)) from the stream's history (sp_history.h); 0 without motion */
    uint8_t n_motion;
} sp_half_desc;

typedef struct {
    uint8_t kind; /* SP_KIND_MLP / SP_KIND_NNS / SP_KIND_MLP_NNS (both members in every half) */
    uint8_t n_sensors;
    const sp_half_desc *halves[2]; /* upper, lower */
    const uint16_t *angle_table;   /* NNS: 2*arccos table (SP_ANGLE_TABLE_LEN entries), else NULL */
    uint32_t motion_delta_us;      /* motion features' delta in microseconds (1..10^6), 0 without motion */
} sp_model_desc;

const sp_model_desc *sp_model_desc_get(void);
/* SP_KIND_MLP_NNS: the active model's weight of the MLP member in Q14 (0..2^14, src/sp_combine.h);
 * 0 for the other kinds. */
uint16_t sp_model_alpha_get(void);

/* One half only (0 upper, 1 lower), without the input checks: for per-learner measurements. */
struct sp_workspace;
int sp_infer_half(int half, const int16_t sensors_q14[][4], int16_t pose_q14[SP_NUM_SEGMENTS][4],
                  struct sp_workspace *ws);

#endif /* SP_TYPES_H */
