/* CALIBRATE: payload checks, the window's frames, the CALIBRATED reply (sp_calib_msg.h). */
#include "sp_calib_msg.h"

#include "sp_infer.h"
#include "sp_protocol.h"

size_t sp_calib_reply(const sp_calib *c, uint8_t *out)
{
    out[0] = c->collecting ? 2u : (c->calibrated ? 1u : 0u);
    out[1] = (uint8_t)((c->persistent ? 1u : 0u) | (sp_calstore_available() ? 2u : 0u) |
                       (c->collecting && c->raw_can ? 4u : 0u));
    out[2] = c->n_sensors;
    out[3] = 0u;
    sp_put_u16(out + 4, c->got);
    sp_put_u16(out + 6, c->collecting ? c->want : c->frames);
    sp_put_u16(out + 8, c->collecting ? c->window_motion_q14 : c->motion_q14);
    sp_put_u16(out + 10, c->max_motion_q14);
    sp_put_u32(out + 12, c->seq);
    for (uint8_t s = 0; s < c->n_sensors; s++) {
        for (int k = 0; k < 4; k++) {
            sp_put_i16(out + SP_CALIB_REPLY_HEADER + 8u * s + 2u * (unsigned)k, c->mounts[s][k]);
        }
    }
    return SP_CALIB_REPLY_HEADER + 8u * c->n_sensors;
}

uint8_t sp_calib_error_code(int rc)
{
    switch (rc) {
    case SP_CALIB_E_MISSING: return SP_PERR_SENSOR_MISSING;
    case SP_CALIB_E_INPUT: return SP_PERR_BAD_INPUT;
    case SP_CALIB_E_NOT_STILL: return SP_PERR_NOT_STILL;
    case SP_CALIB_E_STORE: return SP_PERR_STORE_FAILED;
    default: return SP_PERR_NOT_CALIBRATING;
    }
}

static void get_quats(const uint8_t *src, uint8_t n, int16_t (*dst)[4])
{
    for (uint8_t s = 0; s < n; s++) {
        for (int k = 0; k < 4; k++) {
            dst[s][k] = sp_get_i16(src + 8u * s + 2u * (unsigned)k);
        }
    }
}

static int bad_input(int16_t *detail, int16_t d)
{
    *detail = d;
    return SP_PERR_BAD_INPUT;
}

static int bad_length(int16_t *detail, size_t want)
{
    *detail = (int16_t)want;
    return SP_PERR_BAD_LENGTH;
}

static int begin(sp_calib *c, const uint8_t *req, size_t len, bool stream, bool raw_stream, uint16_t seq,
                 int16_t *detail)
{
    const uint8_t flags = req[1];
    const uint16_t frames = sp_get_u16(req + 2);
    const size_t want = SP_CALIB_BEGIN_SIZE + ((flags & SP_CALIB_FLAG_REFERENCE) ? 8u * c->n_sensors : 0u);
    if (len != want) {
        return bad_length(detail, want);
    }
    if ((flags & ~(SP_CALIB_FLAG_RAW_CAN | SP_CALIB_FLAG_REFERENCE)) != 0u || sp_get_u16(req + 6) != 0u) {
        return bad_input(detail, SP_DETAIL_CALIB_RESERVED);
    }
    if (frames == 0u || frames > SP_CALIB_MAX_WINDOW) {
        return bad_input(detail, SP_DETAIL_CALIB_FRAMES);
    }
    const bool raw = (flags & SP_CALIB_FLAG_RAW_CAN) != 0u;
    if (raw && !raw_stream) {
        return bad_input(detail, SP_DETAIL_CALIB_RAW_LINK);
    }
    if (!raw && stream) {
        return SP_PERR_BUSY; /* frames of a running stream are inferences, not a window */
    }
    int16_t ref[SP_PROTO_MAX_SENSORS][4];
    if (flags & SP_CALIB_FLAG_REFERENCE) {
        get_quats(req + SP_CALIB_BEGIN_SIZE, c->n_sensors, ref);
        for (uint8_t s = 0; s < c->n_sensors; s++) {
            const int rc = sp_check_quaternion(ref[s]);
            if (rc != SP_OK) {
                return bad_input(detail, (int16_t)rc);
            }
        }
    }
    sp_calib_begin(c, frames, sp_get_u16(req + 4), (flags & SP_CALIB_FLAG_REFERENCE) ? (const int16_t(*)[4])ref : NULL);
    c->raw_can = raw;
    c->req_seq = seq;
    return 0;
}

static int samples(sp_calib *c, const uint8_t *req, size_t len, int16_t *detail)
{
    const uint8_t count = req[1];
    const size_t frame = 8u * c->n_sensors;
    if (len != SP_CALIB_SAMPLES_HEADER + count * frame) {
        return bad_length(detail, SP_CALIB_SAMPLES_HEADER + count * frame);
    }
    if (sp_get_u16(req + 2) != 0u) {
        return bad_input(detail, SP_DETAIL_CALIB_RESERVED);
    }
    if (!c->collecting || c->raw_can) {
        *detail = 0;
        return SP_PERR_NOT_CALIBRATING;
    }
    if (count == 0u || count > (unsigned)(c->want - c->got)) {
        return bad_input(detail, SP_DETAIL_CALIB_FRAMES);
    }
    for (uint8_t i = 0; i < count; i++) {
        int16_t q[SP_PROTO_MAX_SENSORS][4];
        get_quats(req + SP_CALIB_SAMPLES_HEADER + i * frame, c->n_sensors, q);
        const int rc = sp_calib_add(c, (const int16_t(*)[4])q, detail);
        if (rc < 0) {
            return sp_calib_error_code(rc);
        }
    }
    return 0;
}

int sp_calib_request(sp_calib *c, const uint8_t *req, size_t len, bool stream, bool raw_stream, uint16_t seq,
                     uint8_t *out, size_t *out_len, int16_t *detail)
{
    *detail = 0;
    if (len < SP_CALIB_SMALL_SIZE) {
        return bad_length(detail, SP_CALIB_SMALL_SIZE);
    }
    int rc = 0;
    switch (req[0]) {
    case SP_CALIB_OP_QUERY:
    case SP_CALIB_OP_CLEAR:
        if (len != SP_CALIB_SMALL_SIZE) {
            return bad_length(detail, SP_CALIB_SMALL_SIZE);
        }
        if (req[1] != 0u || sp_get_u16(req + 2) != 0u) {
            return bad_input(detail, SP_DETAIL_CALIB_RESERVED);
        }
        if (req[0] == SP_CALIB_OP_CLEAR) {
            rc = sp_calib_clear(c, detail);
            rc = rc < 0 ? sp_calib_error_code(rc) : 0;
        }
        break;
    case SP_CALIB_OP_BEGIN: rc = begin(c, req, len, stream, raw_stream, seq, detail); break;
    case SP_CALIB_OP_SAMPLES: rc = samples(c, req, len, detail); break;
    default: return bad_input(detail, SP_DETAIL_CALIB_OP);
    }
    if (rc != 0) {
        return rc;
    }
    *out_len = sp_calib_reply(c, out);
    return 0;
}
