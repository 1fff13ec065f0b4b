/* The model loader (sp_image.h): header checks, section parsing and cross-checks, self-test.
 *
 * Sections are parsed in one pass, in the order codegen/image.py writes them: MODEL first, a half's
 * HALF before that half's other sections, a LAYER before its WEIGHT/BIAS/MULT/SHIFT, layers in
 * order. Every length is checked against the counts before anything is read, and every value the
 * kernels index with or accumulate is checked against the bound that keeps them in range:
 *   - segment / sensor indices < SP_NUM_SEGMENTS / n_sensors (pose and input rows);
 *   - reference quaternions and prototypes within +-SP_IMAGE_Q14_BOUND, the operand bound of
 *     sp_qmul_bounded and of the 32-bit dot products (4 * 17408^2 < 2^31);
 *   - requantisation M in [2^30, 2^31), n in [SP_SHIFT_MIN, SP_SHIFT_MAX], min_shift == min(n) (the
 *     kernels' high-word path relies on it);
 *   - per output row sum|w| * x_max + |b| <= INT32_MAX with x_max = INT16_MAX for the first layer,
 *     then the previous layer's clamp: the int32 accumulator never overflows (the bound of
 *     sparsepose/core/quantisation.py check_accumulator, over the padded rows and columns);
 *   - every half's input segments are its input sensors' segments (SENSOR_SEGMENTS), pelvis first;
 *   - a combination (SP_KIND_MLP_NNS): every half has both members (layers and prototypes), the
 *     COMBINE section is there exactly for that kind, its alpha in 0..2^14, its reserved bytes 0;
 *   - motion features (NNS and mlp+nns only): a half's n_motion is 0 or its n_inputs, n_features + n_motion <=
 *     SP_MAX_NNS_FEATURES, the MOTION section is there exactly when a half has motion, its delta in
 *     1..10^6 us, and the sensors fit the stream history (SP_HISTORY_MAX_SENSORS, else TOO_BIG 2);
 *   - weights of padded rows and columns and biases of padded rows zero (accumulator_fits);
 *   - the angle table entries the lookup reaches for T <= 2^28 (indices 0..SP_IMAGE_ANGLE_LAST: the
 *     knot of T = 2^28; the entry after it gets weight 0 there) <= 2^SP_NNS_DIST_BITS /
 *     SP_MAX_NNS_FEATURES, so that an eq. 1 distance of at most SP_MAX_NNS_FEATURES features stays
 *     below 2^SP_NNS_DIST_BITS (the radix-select histogram);
 *   - the workspace the model needs (recomputed as codegen's workspace_sizes does) equals the
 *     WORKSPACE section and fits this firmware's (IMAGE_TOO_BIG 2 otherwise). */
#include "sp_image.h"

#include <stddef.h>
#include <string.h>

#include "sp_history.h"
#include "sp_kernels.h"

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "model images are little-endian and are read in place"
#endif
#ifndef SP_BOARD_CORE
#error "sp_image.c needs -DSP_BOARD_CORE (firmware/Makefile, from BOARD_CORE of the board's board.mk)"
#endif

#define SP_IMAGE_Q14_BOUND  17408 /* the operand bound of sp_qmul_bounded (1.0625 in Q14) */
#define SP_IMAGE_ANGLE_MAX  ((1u << SP_NNS_DIST_BITS) / SP_MAX_NNS_FEATURES)
#define SP_IMAGE_ANGLE_LAST (SP_ANGLE_DIRECT + (SP_ANGLE_MAX_EXP - SP_ANGLE_MIN_EXP) * SP_ANGLE_KNOTS)
typedef char sp_image_angle_check[(SP_IMAGE_ANGLE_LAST + 1 < SP_ANGLE_TABLE_LEN) ? 1 : -1];
#define ANY_HALF 0xFFFFu

enum {
    T_MODEL = 1,
    T_SENSOR_SEGMENTS = 2,
    T_WORKSPACE = 3,
    T_HALF = 4,
    T_INPUT_SENSORS = 5,
    T_INPUT_SEGMENTS = 6,
    T_OUTPUT_SEGMENTS = 7,
    T_INPUT_REF = 8,
    T_OUTPUT_REF = 9,
    T_LAYER = 10,
    T_WEIGHT = 11,
    T_BIAS = 12,
    T_MULT = 13,
    T_SHIFT = 14,
    T_PROTO_IN = 15,
    T_PROTO_OUT = 16,
    T_ANGLE_TABLE = 17,
    T_SELFTEST_IN = 18,
    T_SELFTEST_OUT = 19,
    T_MOTION = 20,  /* u32 delta_us, u8 frame (0: sensor), 3 reserved bytes (0) */
    T_COMBINE = 21, /* u16 alpha_q14 (0..2^14), 6 reserved bytes (0): mlp+nns only */
    T_COUNT = 22
};

static uint16_t rd16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static uint32_t rd32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
static uint32_t pad4(uint32_t n) { return (n + 3u) & ~3u; }
static int aligned(const void *p, uintptr_t a) { return ((uintptr_t)p & (a - 1u)) == 0; }

static int fail(int code, int d, int16_t *detail)
{
    if (detail != NULL) *detail = (int16_t)(d > 32767 ? 32767 : d);
    return code;
}

/* a 16-byte NUL-padded name (at most 15 bytes) copied to out[17]; 0 if malformed */
static int name16(const uint8_t *p, char out[17])
{
    int end = 0;
    while (end < 16 && p[end] != 0) end++;
    if (end == 16) return 0;
    for (int i = end; i < 16; i++)
        if (p[i] != 0) return 0;
    memcpy(out, p, (size_t)end);
    out[end] = '\0';
    return 1;
}

static int all_zero(const uint8_t *p, uint32_t n)
{
    for (uint32_t i = 0; i < n; i++)
        if (p[i] != 0) return 0;
    return 1;
}

int sp_image_check_header(const uint8_t hdr[256], uint32_t slot_size, sp_image_header *out, int16_t *detail)
{
    sp_image_header h;
    if (hdr == NULL) return fail(SP_PERR_IMAGE_HEADER, 1, detail);
    if (memcmp(hdr, "SPMI", 4) != 0) return fail(SP_PERR_IMAGE_HEADER, 1, detail);
    h.format_version = rd16(hdr + 4);
    h.header_size = rd16(hdr + 6);
    h.kind = hdr[8];
    h.abi = hdr[9];
    const uint16_t flags = rd16(hdr + 10);
    h.flags = (uint8_t)flags;
    h.payload_len = rd32(hdr + 44);
    h.n_sections = rd16(hdr + 48);
    h.n_selftest = rd16(hdr + 50);
    memcpy(h.hash, hdr + 56, 32);
    h.payload_sha512 = hdr + 88;
    h.signature = hdr + 152;
    if (h.header_size != SP_IMAGE_HEADER_SIZE) return fail(SP_PERR_IMAGE_HEADER, 2, detail);
    if ((flags & ~SP_IMAGE_FLAG_SIGNED) != 0 || !all_zero(hdr + 52, 4) || !all_zero(hdr + 216, 40) ||
        !name16(hdr + 12, h.core) || !name16(hdr + 28, h.board))
        return fail(SP_PERR_IMAGE_HEADER, 3, detail);
    if (h.n_sections == 0 || h.n_selftest == 0) return fail(SP_PERR_IMAGE_HEADER, 4, detail);
    if (h.format_version != SP_IMAGE_FORMAT_VERSION)
        return fail(SP_PERR_IMAGE_VERSION, SP_IMAGE_FORMAT_VERSION, detail);
    if (h.kind > 7 || ((SP_IMAGE_KINDS >> h.kind) & 1u) == 0) return fail(SP_PERR_IMAGE_KIND, h.kind, detail);
    if (h.abi != SP_IMAGE_ABI_VERSION) return fail(SP_PERR_IMAGE_ABI, SP_IMAGE_ABI_VERSION, detail);
    if (strcmp(h.core, "any") != 0 && strcmp(h.core, SP_BOARD_CORE) != 0) return fail(SP_PERR_IMAGE_TARGET, 1, detail);
    if (h.board[0] != '\0' && strcmp(h.board, SP_BOARD_NAME) != 0) return fail(SP_PERR_IMAGE_TARGET, 2, detail);
    if (slot_size < SP_IMAGE_HEADER_SIZE || h.payload_len > slot_size - SP_IMAGE_HEADER_SIZE)
        return fail(SP_PERR_IMAGE_TOO_BIG, 1, detail);
    if (out != NULL) *out = h;
    if (detail != NULL) *detail = 0;
    return 0;
}

/* ------------------------------------------------------------------------------- section checks */

/* n int16 values all within +-bound (p 2-byte aligned: every caller checked 4) */
static int bounded16(const uint8_t *p, uint32_t n, int32_t bound)
{
    const int16_t *v = (const int16_t *)(const void *)p;
    uint32_t out = 0;
    for (uint32_t i = 0; i < n; i++) out |= (uint32_t)((int32_t)v[i] + bound) > (uint32_t)(2 * bound);
    return out == 0;
}

/* n bytes all below limit */
static int below8(const uint8_t *p, uint32_t n, uint32_t limit)
{
    for (uint32_t i = 0; i < n; i++)
        if (p[i] >= limit) return 0;
    return 1;
}

/* What the parse collects beyond the descriptors: section indices for later details. */
typedef struct {
    int16_t model, sensor_segments, workspace, angle, st_in, st_out, motion, combine;
    int16_t half[2];
    int16_t half_tag[2][T_COUNT]; /* HALF-level sections seen (index), -1 absent */
    int16_t layer[2][SP_IMAGE_MAX_LAYERS];
    uint8_t layer_parts[2][SP_IMAGE_MAX_LAYERS]; /* bit t - T_WEIGHT: WEIGHT/BIAS/MULT/SHIFT seen */
    uint8_t n_layers_seen[2];
    uint8_t n_sensors, pelvis_inclination;
    uint16_t k_max;
    uint32_t ws[6]; /* act_len, max_inputs, max_outputs, k_max, max_protos, hist_len */
} parse_state;

static const uint32_t ws_compiled[6] = {SP_WS_ACT_LEN, SP_MAX_INPUTS, SP_MAX_OUTPUTS,
                                        SP_K_MAX,      SP_MAX_PROTOS, SP_WS_HIST_LEN};

static int section_model(parse_state *st, const uint8_t *d, uint32_t len, sp_loaded_model *m)
{
    if (len < 5 || d[len - 1] != 0) return 0; /* the config name ends inside the section */
    if (d[0] < 1 || d[0] > SP_NUM_SEGMENTS || d[1] > 1) return 0;
    st->n_sensors = d[0];
    st->pelvis_inclination = d[1];
    st->k_max = rd16(d + 2);
    for (uint32_t i = 4; i + 1 < len; i++)
        if (d[i] == 0) return 0; /* one NUL, at the end */
    m->sig.config = (const char *)(d + 4);
    return 1;
}

static int section_half(const uint8_t *d, uint32_t len, uint8_t kind, sp_half_desc *h, int *too_big)
{
    if (len != 10) return 0;
    h->n_motion = d[5];
    h->n_inputs = d[0];
    h->n_features = d[1];
    h->inclination = d[2];
    h->n_outputs = d[3];
    h->n_layers = d[4];
    h->n_protos = rd16(d + 6);
    h->k = rd16(d + 8);
    if (h->n_inputs < 1 || h->inclination > 1 || h->n_outputs > SP_NUM_SEGMENTS) return 0;
    if (h->n_features != h->n_inputs - 1 + h->inclination) return 0;
    if (h->n_motion != 0 && (kind == SP_KIND_MLP || h->n_motion != h->n_inputs || h->n_outputs == 0)) return 0;
    if (kind == SP_KIND_MLP) {
        if (h->n_protos != 0 || h->k != 0 || (h->n_outputs > 0 && h->n_layers == 0)) return 0;
        if (h->n_layers > SP_IMAGE_MAX_LAYERS) *too_big = 1;
    } else if (kind == SP_KIND_MLP_NNS) { /* both members */
        if (h->n_layers == 0 || h->n_protos == 0 || h->k == 0 || h->n_features + h->n_motion > SP_MAX_NNS_FEATURES)
            return 0;
        if (h->n_layers > SP_IMAGE_MAX_LAYERS) *too_big = 1;
    } else {
        if (h->n_layers != 0 || h->n_protos == 0 || h->k == 0 || h->n_features + h->n_motion > SP_MAX_NNS_FEATURES)
            return 0;
    }
    return 1;
}

static int section_layer(const uint8_t *d, uint32_t len, const sp_half_desc *h, int l, sp_dense_layer *L)
{
    if (len != 12 || d[10] != 0 || d[11] != 0) return 0;
    L->n_in = rd16(d);
    L->n_out = rd16(d + 2);
    L->in_pad = rd16(d + 4);
    L->out_pad = rd16(d + 6);
    L->hidden = d[8];
    L->min_shift = d[9];
    if (L->n_in == 0 || L->n_out == 0 || L->in_pad != pad4(L->n_in) || L->out_pad != pad4(L->n_out)) return 0;
    if (L->hidden > 1 || L->min_shift < SP_SHIFT_MIN || L->min_shift > SP_SHIFT_MAX) return 0;
    const uint32_t want_in = l == 0 ? 4u * h->n_features : L[-1].n_out;
    if (L->n_in != want_in) return 0;
    if (l == h->n_layers - 1 && L->n_out != 4u * h->n_outputs) return 0;
    return 1;
}

static int section_layer_array(int tag, const uint8_t *d, uint32_t len, sp_dense_layer *L)
{
    const uint32_t op = L->out_pad;
    switch (tag) {
    case T_WEIGHT:
        if (len != op * L->in_pad || !aligned(d, 4)) return 0;
        L->weight = (const int8_t *)d;
        return 1;
    case T_BIAS:
        if (len != 4u * op || !aligned(d, 4)) return 0;
        L->bias = (const int32_t *)d;
        return 1;
    case T_MULT:
        if (len != 4u * op || !aligned(d, 4)) return 0;
        for (uint32_t i = 0; i < op; i++) {
            const uint32_t v = rd32(d + 4u * i);
            if (v < (1u << 30) || v >= (1u << 31)) return 0;
        }
        L->mult = (const int32_t *)d;
        return 1;
    default: { /* T_SHIFT */
        if (len != op) return 0;
        uint8_t lo = 255;
        for (uint32_t i = 0; i < op; i++) {
            if (d[i] < SP_SHIFT_MIN || d[i] > SP_SHIFT_MAX) return 0;
            if (d[i] < lo) lo = d[i];
        }
        if (lo != L->min_shift) return 0;
        L->shift = d;
        return 1;
    }
    }
}

/* |acc| <= sum|w| * x_max + |b| <= INT32_MAX for every (padded) output row, and the padding
 * canonical: weights of padded rows and columns 0, biases of padded rows 0 (so a padded output is 0
 * whatever its requantisation, and nothing in the image is without effect but M and n of padded rows) */
static int accumulator_fits(const sp_dense_layer *L, int64_t x_max)
{
    static const uint8_t col[4] = {0, 2, 1, 3}; /* input column of byte j of a row: (w0, w2, w1, w3) */
    const uint32_t n_chunks = L->in_pad / 4u, full = L->n_in / 4u; /* chunks [0, full) have 4 real columns */
    const int8_t *w = L->weight;
    const uint8_t *b = (const uint8_t *)L->bias;
    for (uint32_t g = 0; g < L->out_pad / 4u; g++) {
        for (uint32_t r = 0; r < 4; r++) {
            const uint32_t row = 4u * g + r;
            const int8_t *p = w + 16u * g * n_chunks + 4u * r; /* row r's 4 bytes of chunk 0, then every 16 */
            int32_t sum = 0;                                   /* <= 128 * in_pad <= 128 * 65532 < 2^31 */
            int32_t pad = 0;                                   /* OR of the padding weights */
            if (row < L->n_out) {
                for (uint32_t c = 0; c < full; c++, p += 16) {
                    const int32_t v0 = p[0], v1 = p[1], v2 = p[2], v3 = p[3];
                    sum += (v0 < 0 ? -v0 : v0) + (v1 < 0 ? -v1 : v1) + (v2 < 0 ? -v2 : v2) + (v3 < 0 ? -v3 : v3);
                }
                for (uint32_t c = full; c < n_chunks; c++, p += 16) {
                    for (uint32_t j = 0; j < 4; j++) {
                        const int32_t v = p[j];
                        if (4u * c + col[j] >= L->n_in) pad |= v;
                        sum += v < 0 ? -v : v;
                    }
                }
            } else {
                for (uint32_t c = 0; c < n_chunks; c++, p += 16) pad |= p[0] | p[1] | p[2] | p[3];
            }
            int64_t bias = (int32_t)rd32(b + 4u * row);
            if (pad != 0 || (bias != 0 && row >= L->n_out)) return 0;
            if (bias < 0) bias = -bias;
            if ((int64_t)sum * x_max + bias > INT32_MAX) return 0;
        }
    }
    return 1;
}

/* One HALF-level section (tags 5..9, 15, 16) of half h. */
static int section_half_array(int tag, const uint8_t *d, uint32_t len, uint8_t n_sensors, sp_half_desc *h)
{
    const uint32_t nf = h->n_features, no = h->n_outputs, np = h->n_protos, nq = nf + h->n_motion;
    switch (tag) {
    case T_INPUT_SENSORS:
        if (len != h->n_inputs || !below8(d, len, n_sensors)) return 0;
        h->input_sensors = d;
        return 1;
    case T_INPUT_SEGMENTS:
        if (len != h->n_inputs || !below8(d, len, SP_NUM_SEGMENTS)) return 0;
        h->input_segments = d;
        return 1;
    case T_OUTPUT_SEGMENTS:
        if (len != no || !below8(d, len, SP_NUM_SEGMENTS)) return 0;
        h->output_segments = d;
        return 1;
    case T_INPUT_REF:
        if (len != 8u * nf || !aligned(d, 4) || !bounded16(d, 4u * nf, SP_IMAGE_Q14_BOUND)) return 0;
        h->input_ref = (const int16_t(*)[4])(const void *)d;
        return 1;
    case T_OUTPUT_REF:
        if (len != 8u * no || !aligned(d, 4) || !bounded16(d, 4u * no, SP_IMAGE_Q14_BOUND)) return 0;
        h->output_ref = (const int16_t(*)[4])(const void *)d;
        return 1;
    case T_PROTO_IN:
        if (np == 0 || len != 8u * np * nq || !aligned(d, 4) || !bounded16(d, 4u * np * nq, SP_IMAGE_Q14_BOUND))
            return 0;
        h->proto_in = (const int16_t *)(const void *)d;
        return 1;
    default: /* T_PROTO_OUT */
        if (np == 0 || len != 8u * np * no || !aligned(d, 4) || !bounded16(d, 4u * np * no, SP_IMAGE_Q14_BOUND))
            return 0;
        h->proto_out = (const int16_t *)(const void *)d;
        return 1;
    }
}

static uint32_t umax(uint32_t a, uint32_t b) { return a > b ? a : b; }

/* After the pass: every part present, the layers complete and overflow-free, the workspace right. */
static int finish(const parse_state *st, sp_loaded_model *m, int16_t *detail)
{
    const uint16_t n_sec = m->header.n_sections;
    const uint8_t kind = m->header.kind;
    if (st->model < 0 || st->sensor_segments < 0) return fail(SP_PERR_IMAGE_SECTIONS, n_sec, detail);
    if (st->workspace < 0 || st->st_in < 0 || st->st_out < 0) return fail(SP_PERR_IMAGE_SECTIONS, n_sec, detail);
    if ((kind != SP_KIND_MLP) != (st->angle >= 0))
        return fail(SP_PERR_IMAGE_SECTIONS, st->angle < 0 ? n_sec : st->angle, detail);
    if ((kind == SP_KIND_MLP_NNS) != (st->combine >= 0))
        return fail(SP_PERR_IMAGE_SECTIONS, st->combine < 0 ? n_sec : st->combine, detail);
    uint32_t need[6] = {4, 0, 1, 1, 1, kind != SP_KIND_MLP ? SP_NNS_HIST_BINS : 1u};
    uint32_t macs = 0;
    const int motion = m->halves[0].n_motion != 0 || m->halves[1].n_motion != 0;
    if (motion != (st->motion >= 0)) return fail(SP_PERR_IMAGE_SECTIONS, st->motion < 0 ? n_sec : st->motion, detail);
    if (motion && st->n_sensors > SP_HISTORY_MAX_SENSORS) return fail(SP_PERR_IMAGE_TOO_BIG, 2, detail);
    for (int i = 0; i < 2; i++) {
        if (st->half[i] < 0) return fail(SP_PERR_IMAGE_SECTIONS, n_sec, detail);
        const sp_half_desc *h = &m->halves[i];
        static const uint8_t always[5] = {T_INPUT_SENSORS, T_INPUT_SEGMENTS, T_OUTPUT_SEGMENTS, T_INPUT_REF,
                                          T_OUTPUT_REF};
        for (int t = 0; t < 5; t++)
            if (st->half_tag[i][always[t]] < 0) return fail(SP_PERR_IMAGE_SECTIONS, st->half[i], detail);
        /* each input's segment is its sensor's (INFO's sensor list and the halves agree), the pelvis first */
        for (int j = 0; j < h->n_inputs; j++) {
            if (m->sig.sensor_segments[h->input_sensors[j]] != h->input_segments[j] || h->input_segments[0] != 0)
                return fail(SP_PERR_IMAGE_SECTIONS, st->sensor_segments, detail);
        }
        need[0] = umax(need[0], umax(pad4(4u * (h->n_features + h->n_motion)), pad4(4u * h->n_outputs)));
        need[1] = umax(need[1], h->n_inputs);
        need[2] = umax(need[2], h->n_outputs);
        if (kind != SP_KIND_MLP) {
            if (st->half_tag[i][T_PROTO_IN] < 0 || st->half_tag[i][T_PROTO_OUT] < 0 || h->k > st->k_max)
                return fail(SP_PERR_IMAGE_SECTIONS, st->half[i], detail);
            need[3] = umax(need[3], h->k);
            need[4] = umax(need[4], h->n_protos);
            /* sel[] holds min(k, n_protos) <= k indices */
            macs += 4u * h->n_protos * (uint32_t)(h->n_features + h->n_motion) + 4u * h->k * h->n_outputs;
            m->sig.halves[i].k = h->k;
            m->sig.halves[i].n_prototypes = h->n_protos;
        }
        if (kind != SP_KIND_NNS) {
            if (st->n_layers_seen[i] != h->n_layers) return fail(SP_PERR_IMAGE_SECTIONS, st->half[i], detail);
            int64_t x_max = INT16_MAX;
            for (int l = 0; l < h->n_layers; l++) {
                const sp_dense_layer *L = &m->layers[i][l];
                if (st->layer_parts[i][l] != 0xF || !accumulator_fits(L, x_max))
                    return fail(SP_PERR_IMAGE_SECTIONS, st->layer[i][l], detail);
                x_max = L->hidden ? SP_ACT_MAX : INT16_MAX;
                need[0] = umax(need[0], umax(L->in_pad, L->out_pad));
                macs += (uint32_t)L->n_in * L->n_out;
                m->dims[i][l + 1] = L->n_out;
            }
            if (h->n_layers > 0) {
                m->dims[i][0] = m->layers[i][0].n_in;
                m->sig.halves[i].n_dims = (uint8_t)(h->n_layers + 1);
            }
        }
        m->sig.halves[i].n_features = h->n_features;
        m->sig.halves[i].n_outputs = h->n_outputs;
        m->sig.halves[i].dims = m->dims[i];
    }
    for (int j = 0; j < 6; j++)
        if (need[j] != st->ws[j]) return fail(SP_PERR_IMAGE_SECTIONS, st->workspace, detail);
    m->sig.macs = macs;
    m->sig.k_max = kind != SP_KIND_MLP ? (uint16_t)st->ws[3] : 0;
    return 0;
}

int sp_image_load(const uint8_t *image, uint32_t len, sp_loaded_model *m, int16_t *detail)
{
    if (image == NULL || m == NULL) return fail(SP_PERR_INTERNAL, 0, detail);
    memset(m, 0, sizeof *m);
    if (len < SP_IMAGE_HEADER_SIZE) return fail(SP_PERR_IMAGE_INCOMPLETE, (int)(SP_IMAGE_HEADER_SIZE - len), detail);
    int rc = sp_image_check_header(image, UINT32_MAX, &m->header, detail);
    if (rc != 0) return rc;
    const uint32_t avail = len - SP_IMAGE_HEADER_SIZE;
    if (m->header.payload_len > avail) {
        const uint32_t missing = m->header.payload_len - avail;
        return fail(SP_PERR_IMAGE_INCOMPLETE, missing > 32767u ? 32767 : (int)missing, detail);
    }
    if (!aligned(image, 8)) return fail(SP_PERR_IMAGE_SECTIONS, 0, detail);

    parse_state st;
    memset(&st, 0xFF, sizeof st); /* every index -1 */
    memset(st.layer_parts, 0, sizeof st.layer_parts);
    memset(st.n_layers_seen, 0, sizeof st.n_layers_seen);
    const uint8_t kind = m->header.kind;
    const uint8_t *pos = image + SP_IMAGE_HEADER_SIZE;
    const uint8_t *const end = pos + m->header.payload_len;
    const uint32_t n_sec = m->header.n_sections;
    for (uint32_t s = 0; s < n_sec; s++) {
        const int16_t idx = (int16_t)(s > 32767u ? 32767u : s);
        if ((uint32_t)(end - pos) < 8u) return fail(SP_PERR_IMAGE_SECTIONS, idx, detail);
        const uint16_t tag = rd16(pos), half = rd16(pos + 2);
        const uint32_t slen = rd32(pos + 4);
        const uint8_t *d = pos + 8;
        if (slen > (uint32_t)(end - d)) return fail(SP_PERR_IMAGE_SECTIONS, idx, detail);
        const uint32_t padded = (slen + 7u) & ~7u;
        if (padded > (uint32_t)(end - d) || !all_zero(d + slen, padded - slen))
            return fail(SP_PERR_IMAGE_SECTIONS, idx, detail);
        pos = d + padded;
        const int model_wide = tag == T_MODEL || tag == T_SENSOR_SEGMENTS || tag == T_WORKSPACE ||
                               tag == T_ANGLE_TABLE || tag == T_SELFTEST_IN || tag == T_SELFTEST_OUT ||
                               tag == T_MOTION || tag == T_COMBINE;
        if (tag == 0 || tag >= T_COUNT || (model_wide ? half != ANY_HALF : half > 1))
            return fail(SP_PERR_IMAGE_SECTIONS, idx, detail);
        if (tag != T_MODEL && st.model < 0) return fail(SP_PERR_IMAGE_SECTIONS, idx, detail);
        int ok = 0, too_big = 0;
        switch (tag) {
        case T_MODEL:
            ok = st.model < 0 && section_model(&st, d, slen, m);
            st.model = idx;
            break;
        case T_SENSOR_SEGMENTS:
            ok = st.sensor_segments < 0 && slen == st.n_sensors && below8(d, slen, SP_NUM_SEGMENTS);
            m->sig.sensor_segments = d;
            st.sensor_segments = idx;
            break;
        case T_WORKSPACE:
            ok = st.workspace < 0 && slen == 24;
            for (int j = 0; ok && j < 6; j++) {
                st.ws[j] = rd32(d + 4 * j);
                if (st.ws[j] > ws_compiled[j]) too_big = 1;
            }
            st.workspace = idx;
            break;
        case T_ANGLE_TABLE:
            ok = st.angle < 0 && kind != SP_KIND_MLP && slen == 2u * SP_ANGLE_TABLE_LEN && aligned(d, 4);
            for (uint32_t j = 0; ok && j <= SP_IMAGE_ANGLE_LAST; j++) ok = rd16(d + 2 * j) <= SP_IMAGE_ANGLE_MAX;
            m->desc.angle_table = (const uint16_t *)(const void *)d;
            st.angle = idx;
            break;
        case T_MOTION: {
            const uint32_t us = slen == 8 ? rd32(d) : 0u;
            ok = st.motion < 0 && kind != SP_KIND_MLP && slen == 8 && us >= 1u && us <= 1000000u && all_zero(d + 4, 4);
            m->desc.motion_delta_us = us;
            st.motion = idx;
            break;
        }
        case T_COMBINE: {
            const uint16_t a = slen == 8 ? rd16(d) : 0u;
            ok = st.combine < 0 && kind == SP_KIND_MLP_NNS && slen == 8 && a <= SP_Q_ONE && all_zero(d + 2, 6);
            m->alpha_q14 = a;
            st.combine = idx;
            break;
        }
        case T_SELFTEST_IN:
            ok = st.st_in < 0 && slen == 8u * m->header.n_selftest * st.n_sensors && aligned(d, 4);
            m->selftest_in = (const int16_t *)(const void *)d;
            st.st_in = idx;
            break;
        case T_SELFTEST_OUT:
            ok = st.st_out < 0 && slen == 8u * m->header.n_selftest * SP_NUM_SEGMENTS && aligned(d, 4);
            m->selftest_out = (const int16_t *)(const void *)d;
            st.st_out = idx;
            break;
        case T_HALF:
            ok = st.half[half] < 0 && section_half(d, slen, kind, &m->halves[half], &too_big);
            st.half[half] = idx;
            break;
        case T_LAYER: {
            const int l = st.n_layers_seen[half];
            sp_half_desc *h = &m->halves[half];
            ok = st.half[half] >= 0 && kind != SP_KIND_NNS && l < h->n_layers &&
                 (l == 0 || st.layer_parts[half][l - 1] == 0xF) && section_layer(d, slen, h, l, &m->layers[half][l]);
            if (ok) {
                st.layer[half][l] = idx;
                st.n_layers_seen[half]++;
            }
            break;
        }
        case T_WEIGHT:
        case T_BIAS:
        case T_MULT:
        case T_SHIFT: {
            const int l = st.n_layers_seen[half] - 1;
            const uint8_t bit = (uint8_t)(1u << (tag - T_WEIGHT));
            ok = l >= 0 && (st.layer_parts[half][l] & bit) == 0 &&
                 section_layer_array(tag, d, slen, &m->layers[half][l]);
            if (ok) st.layer_parts[half][l] |= bit;
            break;
        }
        default: /* HALF-level arrays */
            ok = st.half[half] >= 0 && st.half_tag[half][tag] < 0 &&
                 (kind != SP_KIND_MLP || (tag != T_PROTO_IN && tag != T_PROTO_OUT)) &&
                 section_half_array(tag, d, slen, st.n_sensors, &m->halves[half]);
            st.half_tag[half][tag] = idx;
            break;
        }
        if (!ok) return fail(SP_PERR_IMAGE_SECTIONS, idx, detail);
        if (too_big) return fail(SP_PERR_IMAGE_TOO_BIG, 2, detail);
    }
    if (pos != end) return fail(SP_PERR_IMAGE_SECTIONS, (int)(n_sec > 32767u ? 32767u : n_sec), detail);
    rc = finish(&st, m, detail);
    if (rc != 0) return rc;

    for (int i = 0; i < 2; i++) {
        m->halves[i].layers = kind != SP_KIND_NNS ? m->layers[i] : NULL;
        m->desc.halves[i] = &m->halves[i];
    }
    m->desc.kind = kind;
    m->desc.n_sensors = st.n_sensors;
    m->sig.hash = m->header.hash;
    m->sig.kind_id = kind;
    m->sig.kind = kind == SP_KIND_MLP ? "mlp" : kind == SP_KIND_NNS ? "nns" : "mlp+nns";
    m->sig.n_sensors = st.n_sensors;
    m->sig.n_segments = SP_NUM_SEGMENTS;
    m->sig.q_frac_bits = SP_Q_FRAC_BITS;
    m->sig.pelvis_inclination = st.pelvis_inclination;
    m->image = image;
    m->image_len = SP_IMAGE_HEADER_SIZE + m->header.payload_len;
    m->n_selftest = m->header.n_selftest;
    if (detail != NULL) *detail = 0;
    return 0;
}

int sp_image_selftest(const sp_loaded_model *m, sp_workspace *ws, int16_t *detail)
{
    if (m == NULL || ws == NULL || m->image == NULL) return fail(SP_PERR_INTERNAL, 0, detail);
    const sp_loaded_model *prev = sp_model_selected();
    sp_model_select(m);
    int rc = 0;
    for (uint32_t i = 0; i < m->n_selftest; i++) {
        int16_t pose[SP_NUM_SEGMENTS][4];
        const int16_t(*in)[4] = (const int16_t(*)[4])(m->selftest_in + 4u * m->sig.n_sensors * i);
        const int16_t *want = m->selftest_out + 4u * SP_NUM_SEGMENTS * i;
        if (sp_infer(in, pose, ws) != SP_OK || memcmp(pose, want, sizeof pose) != 0) {
            rc = fail(SP_PERR_IMAGE_SELFTEST, (int)i, detail);
            break;
        }
    }
    sp_model_select(prev);
    if (rc == 0 && detail != NULL) *detail = 0;
    return rc;
}
