/* Message dispatcher: decodes requests, answers them, runs sp_infer (docs/protocol.md 3-5). */
#include "sp_protocol_device.h"

#include <string.h>

#include "sp_calib_msg.h"
#include "sp_crc16.h"
#include "sp_types.h"
#include "sp_update.h"

#define VIA_SERIAL 0
#define VIA_CAN    1

/* ---------------------------------------------------------------------------------- output */

static void link_write(sp_device *dev, const uint8_t *data, size_t n)
{
    if (n > 0) {
        dev->write(dev->write_ctx, data, n);
    }
}

static void can_send(void *ctx, const sp_can_frame *frame)
{
    sp_device *dev = (sp_device *)ctx;
    char text[SP_SLCAN_FRAME_TEXT_MAX];
    if (!dev->slcan.open) {
        return; /* a closed adapter delivers nothing */
    }
    size_t n = sp_slcan_encode(frame, text, sizeof text);
    link_write(dev, (const uint8_t *)text, n);
}

static void send_message(sp_device *dev, int via, uint8_t type, uint16_t seq, size_t len)
{
    size_t raw = sp_frame_build(dev->tx_raw, sizeof dev->tx_raw, type, seq, dev->payload, len);
    if (raw == 0) {
        return;
    }
    if (via == VIA_CAN) {
        (void)sp_isotp_send(&dev->isotp, dev->tx_raw, raw, dev->now_ms);
        return;
    }
    size_t enc = sp_frame_encode_serial(dev->tx_raw, raw, dev->tx_enc, sizeof dev->tx_enc);
    link_write(dev, dev->tx_enc, enc);
}

static void send_error(sp_device *dev, int via, uint16_t seq, uint8_t code, uint8_t req, int16_t detail)
{
    dev->payload[0] = code;
    dev->payload[1] = req;
    sp_put_i16(dev->payload + 2, detail);
    send_message(dev, via, SP_MSG_ERROR, seq, SP_PROTO_ERROR_SIZE);
}

static void count_error(sp_device *dev, int code)
{
    switch (code) {
    case SP_PERR_BAD_CRC: dev->counters[SP_CNT_CRC_ERRORS]++; break;
    case SP_PERR_BAD_FRAME: dev->counters[SP_CNT_BAD_FRAMES]++; break;
    case SP_PERR_BAD_LENGTH: dev->counters[SP_CNT_BAD_LENGTH]++; break;
    case SP_PERR_UNKNOWN_TYPE: dev->counters[SP_CNT_UNKNOWN_TYPE]++; break;
    case SP_PERR_OVERRUN: dev->counters[SP_CNT_OVERRUNS]++; break;
    case SP_PERR_WRONG_VERSION: dev->counters[SP_CNT_WRONG_VERSION]++; break;
    case SP_PERR_BAD_INPUT: dev->counters[SP_CNT_BAD_INPUT]++; break;
    default: break;
    }
}

/* ---------------------------------------------------------------------------------- INFO */

/* The INFO payload (docs/protocol.md 3.1). Every offset and size is SP_INFO_OFF_* / SP_INFO_LEN_*
 * of the generated sp_scheme.h, derived from host/protocol.py's INFO_FIELDS table. */

static void put_str(uint8_t *dst, size_t cap, const char *s)
{
    memset(dst, 0, cap);
    if (s == NULL) {
        return;
    }
    for (size_t i = 0; i + 1 < cap && s[i] != '\0'; i++) {
        dst[i] = (uint8_t)s[i];
    }
}

static void put_half(uint8_t *q, const sp_half_signature *h)
{
    const uint8_t nd = h->n_dims > SP_INFO_MAX_DIMS ? (uint8_t)SP_INFO_MAX_DIMS : h->n_dims;
    q[SP_INFO_HALF_OFF_N_FEATURES] = (uint8_t)h->n_features;
    q[SP_INFO_HALF_OFF_N_OUTPUTS] = (uint8_t)h->n_outputs;
    q[SP_INFO_HALF_OFF_N_DIMS] = nd;
    q[SP_INFO_HALF_OFF_K] = (uint8_t)h->k;
    sp_put_u16(q + SP_INFO_HALF_OFF_N_PROTOTYPES, h->n_prototypes);
    for (uint8_t i = 0; i < nd; i++) {
        sp_put_u16(q + SP_INFO_HALF_OFF_DIMS + 2 * i, h->dims[i]);
    }
}

static size_t build_info(sp_device *dev)
{
    const sp_model_signature *sig = sp_model_signature_get();
    uint8_t *p = dev->payload;
    memset(p, 0, SP_PROTO_INFO_SIZE);
    p[SP_INFO_OFF_PROTOCOL_VERSION] = (uint8_t)SP_PROTO_VERSION;
    p[SP_INFO_OFF_FLAGS] = sp_update_info_flags(); /* bit 0: model updates (docs/protocol.md 3.12) */
    sp_put_u16(p + SP_INFO_OFF_MAX_PAYLOAD, (uint16_t)SP_PROTO_MAX_PAYLOAD);
    sp_put_u32(p + SP_INFO_OFF_CPU_HZ, dev->cfg.cycle_unit == SP_CYCLES_CPU ? dev->cfg.cpu_hz : 0u);
    put_str(p + SP_INFO_OFF_FIRMWARE_VERSION, SP_INFO_LEN_FIRMWARE_VERSION, SP_FIRMWARE_VERSION);
    put_str(p + SP_INFO_OFF_BUILD_TARGET, SP_INFO_LEN_BUILD_TARGET, dev->cfg.build_target);
    memcpy(p + SP_INFO_OFF_MODEL_HASH, sig->hash, SP_INFO_LEN_MODEL_HASH);
    p[SP_INFO_OFF_KIND] = sig->kind_id;
    p[SP_INFO_OFF_Q_FRAC_BITS] = sig->q_frac_bits;
    uint8_t ns = sig->n_sensors > SP_PROTO_MAX_SENSORS ? SP_PROTO_MAX_SENSORS : sig->n_sensors;
    p[SP_INFO_OFF_N_SENSORS] = ns;
    p[SP_INFO_OFF_PELVIS_INCLINATION] = sig->pelvis_inclination;
    p[SP_INFO_OFF_CYCLE_UNIT] = dev->cfg.cycle_unit;
    memset(p + SP_INFO_OFF_SENSOR_SEGMENTS, 0xFF, SP_INFO_LEN_SENSOR_SEGMENTS);
    for (uint8_t i = 0; i < ns; i++) {
        p[SP_INFO_OFF_SENSOR_SEGMENTS + i] = sig->sensor_segments[i];
    }
    if (sig->config != NULL && strlen(sig->config) < SP_INFO_LEN_CONFIG_NAME) {
        put_str(p + SP_INFO_OFF_CONFIG_NAME, SP_INFO_LEN_CONFIG_NAME, sig->config);
    } else {
        put_str(p + SP_INFO_OFF_CONFIG_NAME, SP_INFO_LEN_CONFIG_NAME, "custom");
    }
    put_half(p + SP_INFO_OFF_UPPER, &sig->halves[0]);
    put_half(p + SP_INFO_OFF_LOWER, &sig->halves[1]);
    return SP_PROTO_INFO_SIZE;
}

/* ---------------------------------------------------------------------------------- inference */

static uint8_t n_sensors(void) { return sp_model_signature_get()->n_sensors; }

static void load_sensors(sp_device *dev, const uint8_t *src, uint8_t n)
{
    for (uint8_t i = 0; i < n && i < SP_PROTO_MAX_SENSORS; i++) {
        for (int c = 0; c < 4; c++) {
            dev->sensors[i][c] = sp_get_i16(src + 8 * i + 2 * c);
        }
    }
}

/* The stream's history when the model has motion features (a stream frame or raw-CAN set), else
 * NULL: INFER and every frame of a model without motion are stateless (docs/protocol.md 3.4). */
static sp_history *stream_history(sp_device *dev)
{
    return dev->stream.running && dev->stream.motion ? &dev->hist : NULL;
}

/* The stream's output smoother when STREAM_START asked for it (flag bit 1), else NULL. */
static sp_smooth *stream_smoother(sp_device *dev)
{
    return dev->stream.running && dev->stream.smooth ? &dev->smooth : NULL;
}

/* A (re)started stream, or a new model during one: an empty history of the model's delta in frames
 * at the stream's rate (stream_start_check refused a rate whose delta does not fit), and a fresh
 * smoother over the model's estimated segments. */
static void start_stream_state(sp_device *dev)
{
    const sp_model_desc *m = sp_model_desc_get();
    dev->stream.motion =
        m->motion_delta_us != 0u &&
        sp_history_init(&dev->hist, sp_motion_depth(m->motion_delta_us, dev->stream.rate_hz), m->n_sensors) == 0;
    sp_smooth_init(&dev->smooth, dev->stream.rate_hz, sp_infer_output_segments(), dev->stream.smooth_stages);
}

/* Runs sp_infer on dev->sensors (with the motion of hist, NULL: none), then the stream smoother
 * (NULL: none); writes cycles + pose at out (188 bytes); an answered frame is then pushed into hist.
 * Returns the sp_infer code. */
static int run_inference(sp_device *dev, uint8_t *out, sp_history *hist, sp_smooth *smooth)
{
    uint32_t t0 = dev->cycles();
    int rc = sp_calib_apply(&dev->calib, dev->sensors, n_sensors()); /* raw readings -> segments */
    if (rc == SP_OK) {
        rc = sp_infer_stream((const int16_t(*)[4])dev->sensors, hist, dev->pose, &dev->ws);
    }
    if (rc == SP_OK && smooth != NULL) {
        sp_smooth_step(smooth, dev->pose); /* counted in the cycles: it is part of the answer */
    }
    uint32_t t1 = dev->cycles();
    if (rc != SP_OK) {
        dev->counters[SP_CNT_BAD_INPUT]++;
        return rc;
    }
    if (hist != NULL) {
        sp_history_push(hist, (const int16_t(*)[4])dev->sensors); /* calibrated, after its features */
    }
    dev->counters[SP_CNT_INFERENCES]++;
    sp_put_u32(out, t1 - t0);
    for (int s = 0; s < SP_NUM_SEGMENTS; s++) {
        for (int c = 0; c < 4; c++) {
            sp_put_i16(out + 4 + 8 * s + 2 * c, dev->pose[s][c]);
        }
    }
    return SP_OK;
}

/* ---------------------------------------------------------------------------------- messages */

static void reset_state(sp_device *dev)
{
    memset(&dev->stream, 0, sizeof dev->stream);
    sp_history_reset(&dev->hist);
    sp_smooth_reset(&dev->smooth);
    memset(dev->counters, 0, sizeof dev->counters);
    sp_frame_rx_init(&dev->rx);
    dev->isotp.rx_active = false;
    dev->isotp.errors = 0;
    dev->isotp.timeouts = 0;
    dev->slcan.errors = 0;
}

/* Index order is serial-number arithmetic (RFC 1982) on u32: `index` follows `last` when
 * (int32_t)(index - last) > 0, so a stream may run past 0xFFFFFFFF -> 0 without a false
 * out-of-order; the gap index - last - 1 (mod 2^32) is counted as dropped. */
static void on_stream_frame(sp_device *dev, int via, const sp_frame *f, uint8_t ns)
{
    sp_stream_state *st = &dev->stream;
    if (!st->running) {
        send_error(dev, via, f->seq, SP_PERR_NOT_STREAMING, f->type, 0);
        return;
    }
    if (st->raw_can) {
        send_error(dev, via, f->seq, SP_PERR_BUSY, f->type, 0); /* the raw stream takes raw frames */
        return;
    }
    uint32_t index = sp_get_u32(f->payload);
    int32_t ahead = (int32_t)(index - st->last_index);
    st->received++;
    if (!st->have_index || ahead > 0) {
        if (st->have_index && ahead > 1) {
            st->dropped += (uint32_t)ahead - 1u;
        }
        st->last_index = index;
        st->have_index = true;
    } else {
        st->out_of_order++;
    }
    load_sensors(dev, f->payload + 4, ns);
    int rc = run_inference(dev, dev->payload + 4, stream_history(dev), stream_smoother(dev));
    if (rc != SP_OK) {
        st->bad_input++;
        send_error(dev, via, f->seq, SP_PERR_BAD_INPUT, f->type, (int16_t)rc);
        return;
    }
    sp_put_u32(dev->payload, index);
    st->answered++;
    send_message(dev, via, SP_MSG_STREAM_POSE, f->seq, SP_PROTO_STREAM_POSE_SIZE);
}

/* The payload size a request type must have (docs/protocol.md section 3): 0 and *want set for a
 * fixed size, 1 for PING (any 0..512), 2 for MODEL_DATA (5..4 + max_chunk), -1 for a type that is
 * not a request. */
static int request_size(uint8_t type, uint8_t ns, size_t *want)
{
    switch (type) {
    case SP_MSG_HELLO:
    case SP_MSG_STREAM_STOP:
    case SP_MSG_RESET:
    case SP_MSG_STATS: *want = 0; return 0;
    case SP_MSG_PING:
    case SP_MSG_CALIBRATE: return 1; /* CALIBRATE checks its own op-dependent size (sp_calib_msg.c) */
    case SP_MSG_INFER: *want = 8u * ns; return 0;
    case SP_MSG_STREAM_START: *want = 4; return 0;
    case SP_MSG_STREAM_FRAME: *want = 4u + 8u * ns; return 0;
    case SP_MSG_MODEL_BEGIN: *want = SP_UPDATE_BEGIN_SIZE; return 0;
    case SP_MSG_MODEL_COMMIT: *want = 0; return 0;
    case SP_MSG_MODEL_CONFIRM: *want = SP_UPDATE_CONFIRM_SIZE; return 0;
    case SP_MSG_MODEL_SLOTS: *want = SP_UPDATE_SLOTS_SIZE; return 0;
    case SP_MSG_MODEL_DATA: return 2;
    default: return -1;
    }
}

/* STREAM_START's checks, in this order (docs/protocol.md 3.4): rate (1..1000, and for a model with
 * motion features a rate whose delta in frames fits the history), flag bits 3-7 and the reserved
 * byte (must be 0, so later versions can give them a meaning) and bit 2 only with bit 1, raw mode off
 * the CAN link. Returns 0 or the BAD_INPUT detail. */
static int16_t stream_start_check(const sp_frame *f, int via)
{
    uint16_t rate = sp_get_u16(f->payload);
    uint8_t flags = f->payload[2];
    const uint32_t delta_us = sp_model_desc_get()->motion_delta_us;
    if (rate == 0 || rate > 1000 || (delta_us != 0u && sp_motion_depth(delta_us, rate) > SP_HISTORY_MAX_DEPTH)) {
        return SP_DETAIL_STREAM_RATE;
    }
    /* bit 2 (the second smoother stage) only with bit 1 (the smoother) */
    if ((flags & ~7u) != 0 || f->payload[3] != 0 || (flags & 6u) == 4u) {
        return SP_DETAIL_STREAM_FLAGS;
    }
    if ((flags & 1u) != 0 && via != VIA_CAN) {
        return SP_DETAIL_STREAM_RAW_LINK;
    }
    return 0;
}

/* The active model changed (a trial committed, confirmed away, timed out, rolled back): a model
 * with another sensor count takes the stored calibration for that count, or none. */
static void model_changed(sp_device *dev)
{
    if (dev->calib.n_sensors != n_sensors()) {
        sp_calib_init(&dev->calib, n_sensors());
    }
    if (dev->stream.running) {
        start_stream_state(dev); /* the new model's delta (a too long one: zero motion) and outputs */
    }
}

/* MODEL_BEGIN / DATA / COMMIT / CONFIRM / SLOTS (docs/protocol.md 3.12): the update engine
 * (sp_update.c, or sp_update_none.c on a board without a store) after the size check. */
static void on_model(sp_device *dev, int via, const sp_frame *f)
{
    if (sp_update_poll(dev->now_ms)) {
        model_changed(dev); /* the trial's deadline passed: the request sees the fallback */
    }
    const sp_update_req q = {f->type, f->payload, f->length, dev->stream.running, dev->now_ms, &dev->ws};
    size_t len = 0;
    uint8_t reply = 0;
    int16_t detail = 0;
    int code = sp_update_request(&q, dev->payload, &len, &reply, &detail);
    model_changed(dev);
    if (code != 0) {
        count_error(dev, code);
        send_error(dev, via, f->seq, (uint8_t)code, f->type, detail);
        return;
    }
    send_message(dev, via, reply, f->seq, len);
}

/* The receiver checks of a frame with a good header (docs/protocol.md 2.1, in that order): known
 * request type, its payload size; then the message's own checks (section 3). */
static void dispatch(sp_device *dev, int via, const sp_frame *f)
{
    uint8_t ns = n_sensors();
    size_t want = 0;
    int kind = request_size(f->type, ns, &want);
    if (kind < 0) {
        dev->counters[SP_CNT_UNKNOWN_TYPE]++;
        send_error(dev, via, f->seq, SP_PERR_UNKNOWN_TYPE, f->type, 0);
        return;
    }
    if (kind == 2 && (f->length <= SP_UPDATE_DATA_HEADER || f->length > SP_UPDATE_DATA_HEADER + SP_UPDATE_MAX_CHUNK)) {
        kind = 0; /* detail: the nearest size it takes */
        want = f->length <= SP_UPDATE_DATA_HEADER ? SP_UPDATE_DATA_HEADER + 1u
                                                  : SP_UPDATE_DATA_HEADER + SP_UPDATE_MAX_CHUNK;
    }
    if (kind == 0 && f->length != want) {
        dev->counters[SP_CNT_BAD_LENGTH]++;
        send_error(dev, via, f->seq, SP_PERR_BAD_LENGTH, f->type, (int16_t)want);
        return;
    }
    switch (f->type) {
    case SP_MSG_HELLO: send_message(dev, via, SP_MSG_INFO, f->seq, build_info(dev)); return;
    case SP_MSG_PING:
        if (f->length > 0) {
            memmove(dev->payload, f->payload, f->length);
        }
        send_message(dev, via, SP_MSG_PONG, f->seq, f->length);
        return;
    case SP_MSG_INFER: {
        if (dev->stream.running) {
            send_error(dev, via, f->seq, SP_PERR_BUSY, f->type, 0);
            return;
        }
        load_sensors(dev, f->payload, ns);
        int rc = run_inference(dev, dev->payload, NULL, NULL); /* stateless: zero motion, unsmoothed */
        if (rc != SP_OK) {
            send_error(dev, via, f->seq, SP_PERR_BAD_INPUT, f->type, (int16_t)rc);
            return;
        }
        send_message(dev, via, SP_MSG_POSE, f->seq, SP_PROTO_POSE_SIZE);
        return;
    }
    case SP_MSG_STREAM_START: {
        int16_t detail = stream_start_check(f, via);
        if (detail != 0) {
            dev->counters[SP_CNT_BAD_INPUT]++;
            send_error(dev, via, f->seq, SP_PERR_BAD_INPUT, f->type, detail);
            return;
        }
        memset(&dev->stream, 0, sizeof dev->stream); /* a running stream (either mode) restarts */
        dev->stream.running = true;
        dev->stream.raw_can = (f->payload[2] & 1u) != 0;
        dev->stream.smooth = (f->payload[2] & 2u) != 0;
        dev->stream.smooth_stages = (f->payload[2] & 4u) != 0 ? 2u : 1u;
        dev->stream.rate_hz = sp_get_u16(f->payload);
        start_stream_state(dev);
        memmove(dev->payload, f->payload, 4);
        send_message(dev, via, SP_MSG_STREAM_STARTED, f->seq, 4);
        return;
    }
    case SP_MSG_STREAM_FRAME: on_stream_frame(dev, via, f, ns); return;
    case SP_MSG_MODEL_BEGIN:
    case SP_MSG_MODEL_DATA:
    case SP_MSG_MODEL_COMMIT:
    case SP_MSG_MODEL_CONFIRM:
    case SP_MSG_MODEL_SLOTS: on_model(dev, via, f); return;
    case SP_MSG_CALIBRATE: {
        size_t len = 0;
        int16_t detail = 0;
        int code = sp_calib_request(&dev->calib, f->payload, f->length, dev->stream.running,
                                    dev->stream.running && dev->stream.raw_can, f->seq, dev->payload, &len, &detail);
        if (code != 0) {
            send_error(dev, via, f->seq, (uint8_t)code, f->type, detail);
        } else {
            send_message(dev, via, SP_MSG_CALIBRATED, f->seq, len);
        }
        return;
    }
    case SP_MSG_STREAM_STOP: {
        sp_stream_state *st = &dev->stream;
        if (!st->running) {
            send_error(dev, via, f->seq, SP_PERR_NOT_STREAMING, f->type, 0);
            return;
        }
        st->running = false;
        const uint32_t v[6] = {st->received,     st->answered,  st->dropped,
                               st->out_of_order, st->bad_input, st->last_index};
        for (int i = 0; i < 6; i++) {
            sp_put_u32(dev->payload + 4 * i, v[i]);
        }
        send_message(dev, via, SP_MSG_STREAM_STATS, f->seq, SP_PROTO_STREAM_STATS_SIZE);
        return;
    }
    case SP_MSG_RESET:
        reset_state(dev);
        sp_update_abandon(); /* an open model upload does not survive a reset (docs/protocol.md 3.12) */
        dev->resets++;
        dev->counters[SP_CNT_RESETS] = dev->resets; /* the one counter that is a total since power-on */
        sp_put_u32(dev->payload, dev->resets);
        send_message(dev, via, SP_MSG_RESET_ACK, f->seq, 4);
        return;
    default: /* SP_MSG_STATS */
        dev->counters[SP_CNT_ISOTP_ERRORS] = dev->isotp.errors + dev->isotp.timeouts;
        dev->counters[SP_CNT_SLCAN_ERRORS] = dev->slcan.errors;
        for (int i = 0; i < SP_CNT_COUNT; i++) {
            sp_put_u32(dev->payload + 4 * i, dev->counters[i]);
        }
        send_message(dev, via, SP_MSG_LINK_STATS, f->seq, SP_PROTO_LINK_STATS_SIZE);
        return;
    }
}

/* One decoded raw frame from either link (docs/protocol.md 2.1, checks in the spec's order). A frame
 * the device cannot trust (too short, too long, bad CRC) is answered with seq 0xFFFF; one with a
 * good CRC with its own seq, and on the automatic link it selects the link it came on. */
void sp_device_handle_raw(sp_device *dev, const uint8_t *raw, size_t n, int can)
{
    int via = can ? VIA_CAN : VIA_SERIAL;
    sp_frame f;
    f.seq = SP_PROTO_SEQ_UNSOLICITED;
    int e = sp_frame_parse(raw, n, &f);
    bool trusted = e == SP_PERR_NONE || (e == SP_PERR_BAD_LENGTH && n >= SP_PROTO_HEADER_SIZE + SP_PROTO_CRC_SIZE);
    if (!trusted) {
        if (!can && dev->active == SP_LINK_CAN) {
            return; /* automatic link in SLCAN use: undecodable bytes are not a COBS peer's */
        }
        count_error(dev, e);
        send_error(dev, via, SP_PROTO_SEQ_UNSOLICITED, (uint8_t)e, 0,
                   (int16_t)(e == SP_PERR_BAD_LENGTH ? n : 0)); /* detail: the short frame's size */
        return;
    }
    if (dev->cfg.link == SP_LINK_AUTO && dev->active != (can ? SP_LINK_CAN : SP_LINK_SERIAL)) {
        dev->active = can ? SP_LINK_CAN : SP_LINK_SERIAL;
        dev->auto_cobs_seen = false;
    }
    if (e == SP_PERR_BAD_LENGTH) {
        /* CRC good, length field wrong: the header is trusted; detail = the payload that came */
        count_error(dev, e);
        send_error(dev, via, f.seq, SP_PERR_BAD_LENGTH, f.type,
                   (int16_t)(n - SP_PROTO_HEADER_SIZE - SP_PROTO_CRC_SIZE));
        return;
    }
    if (f.version != SP_PROTO_VERSION) {
        count_error(dev, SP_PERR_WRONG_VERSION);
        send_error(dev, via, f.seq, SP_PERR_WRONG_VERSION, f.type, (int16_t)SP_PROTO_VERSION);
        return;
    }
    dev->counters[SP_CNT_FRAMES_OK]++;
    dispatch(dev, via, &f);
}

/* ---------------------------------------------------------------------------------- CAN */

/* One complete raw set into the open raw-CAN window: no answer until the window ends, then
 * CALIBRATED (or the ERROR) over ISO-TP with the seq of the CALIBRATE that opened it. */
static void calib_raw_set(sp_device *dev)
{
    int16_t detail = 0;
    int rc = sp_calib_add(&dev->calib, (const int16_t(*)[4])dev->sensors, &detail);
    if (rc == SP_CALIB_MORE) {
        return;
    }
    if (rc < 0) {
        send_error(dev, VIA_CAN, dev->calib.req_seq, sp_calib_error_code(rc), SP_MSG_CALIBRATE, detail);
        return;
    }
    send_message(dev, VIA_CAN, SP_MSG_CALIBRATED, dev->calib.req_seq, sp_calib_reply(&dev->calib, dev->payload));
}

static void raw_can_frame(sp_device *dev, const sp_can_frame *cf)
{
    sp_stream_state *st = &dev->stream;
    uint8_t ns = n_sensors();
    uint32_t i = (uint32_t)cf->id - SP_CAN_RAW_IN_BASE;
    sp_can_frame out;
    if (cf->dlc != 8) {
        dev->counters[SP_CNT_BAD_LENGTH]++;
        return;
    }
    for (int c = 0; c < 4; c++) {
        dev->sensors[i][c] = sp_get_i16(cf->data + 2 * c);
    }
    st->raw_mask |= 1u << i;
    if (i + 1u != ns) {
        return;
    }
    uint32_t all = (ns >= 32u) ? 0xFFFFFFFFu : ((1u << ns) - 1u);
    bool complete = (st->raw_mask & all) == all;
    st->raw_mask = 0;
    st->received++;
    st->raw_sets++;
    if (complete && dev->calib.collecting && dev->calib.raw_can) {
        calib_raw_set(dev); /* a raw-CAN calibration window takes the set (docs/protocol.md 3.11) */
        return;
    }
    int rc =
        complete ? run_inference(dev, dev->payload, stream_history(dev), stream_smoother(dev)) : SP_ERR_INPUT_NAN_LIKE;
    if (!complete) {
        st->dropped++;
    } else if (rc != SP_OK) {
        st->bad_input++;
    }
    if (!complete || rc != SP_OK) {
        out.id = SP_CAN_RAW_ERROR_ID;
        out.dlc = 4;
        memset(out.data, 0, sizeof out.data);
        sp_put_i16(out.data, (int16_t)(complete ? rc : SP_CAN_RAW_INCOMPLETE));
        can_send(dev, &out);
        return;
    }
    st->answered++;
    st->last_index = st->raw_sets;
    out.dlc = 8;
    for (uint16_t s = 0; s < SP_NUM_SEGMENTS; s++) {
        out.id = (uint16_t)(SP_CAN_RAW_OUT_BASE + s);
        memcpy(out.data, dev->payload + 4 + 8 * s, 8);
        can_send(dev, &out);
    }
    out.id = SP_CAN_RAW_STATUS_ID;
    sp_put_u32(out.data, st->raw_sets);
    memcpy(out.data + 4, dev->payload, 4);
    can_send(dev, &out);
}

static void on_can_frame(sp_device *dev, const sp_can_frame *cf)
{
    if (cf->id == dev->isotp.rx_id) {
        int r = sp_isotp_on_frame(&dev->isotp, cf, dev->now_ms);
        if (r == SP_ISOTP_MESSAGE) {
            sp_device_handle_raw(dev, dev->isotp.rx_buf, dev->isotp.rx_len, 1);
        } else if (r == SP_ISOTP_OVERSIZE) {
            dev->counters[SP_CNT_OVERRUNS]++;
            send_error(dev, VIA_CAN, SP_PROTO_SEQ_UNSOLICITED, SP_PERR_OVERRUN, 0, 0);
        }
        return;
    }
    if (dev->stream.running && dev->stream.raw_can && cf->id >= SP_CAN_RAW_IN_BASE &&
        cf->id < SP_CAN_RAW_IN_BASE + n_sensors()) {
        raw_can_frame(dev, cf);
    }
    /* other identifiers are other nodes' traffic: ignored */
}

/* ---------------------------------------------------------------------------------- input */

void sp_device_init(sp_device *dev, const sp_device_config *cfg, sp_link_write_fn write, void *write_ctx,
                    sp_cycles_fn cycles)
{
    memset(dev, 0, sizeof *dev);
    dev->cfg = *cfg;
    if (dev->cfg.can_rx_id == 0 && dev->cfg.can_tx_id == 0) {
        dev->cfg.can_rx_id = SP_CAN_DEFAULT_RX_ID;
        dev->cfg.can_tx_id = SP_CAN_DEFAULT_TX_ID;
    }
    dev->active = cfg->link;
    dev->write = write;
    dev->write_ctx = write_ctx;
    dev->cycles = cycles;
    sp_frame_rx_init(&dev->rx);
    sp_slcan_init(&dev->slcan);
    sp_calib_init(&dev->calib, n_sensors()); /* the stored calibration, when there is one */
    sp_isotp_init(&dev->isotp, (uint16_t)(dev->cfg.can_rx_id & 0x7FFu), (uint16_t)(dev->cfg.can_tx_id & 0x7FFu),
                  can_send, dev);
}

static void feed_serial(sp_device *dev, uint8_t b)
{
    size_t raw_len = 0;
    int err = 0;
    int r = sp_frame_rx_byte(&dev->rx, b, &raw_len, &err);
    if (r == SP_RX_FRAME) {
        sp_device_handle_raw(dev, dev->rx.buf, raw_len, 0);
    } else if (r == SP_RX_ERROR && dev->active != SP_LINK_CAN) {
        count_error(dev, err); /* (in SLCAN use the COBS receiver only waits for a good frame) */
        send_error(dev, VIA_SERIAL, SP_PROTO_SEQ_UNSOLICITED, (uint8_t)err, 0, 0);
    }
}

/* The automatic link (docs/protocol.md 5.2) feeds both receivers and answers on the one in use: a
 * frame with a good CRC selects COBS, a valid SLCAN command line selects SLCAN unless the line
 * before it held a byte outside printable ASCII (auto_dirty; cleared by a 0x00 or a valid line):
 * such a line is ignored. Every COBS frame's first line holds the version byte 0x01, so the lines
 * inside a frame are never taken for SLCAN, while an SLCAN host's first command is. An invalid line is answered (BEL) only
 * in SLCAN use, when it is printable and no 0x00 came since the last valid line (a 0x00 announces
 * a COBS peer whose frame is on its way: auto_cobs_seen). */
static void feed_slcan(sp_device *dev, uint8_t b)
{
    sp_can_frame cf;
    char reply[SP_SLCAN_REPLY_MAX];
    size_t rl = 0;
    uint32_t errors = dev->slcan.errors;
    unsigned r = sp_slcan_byte(&dev->slcan, b, &cf, reply, &rl);
    if (dev->cfg.link == SP_LINK_AUTO) {
        bool binary = dev->auto_line_binary;
        if (b == 0) {
            dev->auto_dirty = false;
            dev->auto_line_binary = false;
            dev->auto_cobs_seen = dev->active == SP_LINK_CAN;
        } else if (b == '\r') {
            dev->auto_line_binary = false;
        } else if (b != '\n' && (b < 0x20u || b > 0x7Eu)) {
            dev->auto_line_binary = true;
        }
        if (r & SP_SLCAN_VALID) {
            bool ours = !dev->auto_dirty;
            dev->auto_dirty = false;
            dev->auto_cobs_seen = false;
            if (!ours) {
                return; /* after a binary line: inside a COBS frame, not answered */
            }
            if (dev->active != SP_LINK_CAN) {
                sp_frame_rx_init(&dev->rx); /* the COBS receiver held this line */
            }
            dev->active = SP_LINK_CAN;
        } else if ((r & SP_SLCAN_ERROR) && binary) {
            dev->auto_dirty = true;
        }
        if ((r & SP_SLCAN_ERROR) && (dev->active != SP_LINK_CAN || dev->auto_cobs_seen || binary)) {
            dev->slcan.errors = errors; /* not an SLCAN host's line: not answered, not counted */
            return;
        }
    }
    if ((r & SP_SLCAN_REPLY) && dev->active == SP_LINK_CAN) {
        link_write(dev, (const uint8_t *)reply, rl);
    }
    if ((r & SP_SLCAN_FRAME) && dev->active == SP_LINK_CAN) {
        on_can_frame(dev, &cf);
    }
}

void sp_device_feed(sp_device *dev, const uint8_t *data, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        if (dev->cfg.link != SP_LINK_CAN) {
            feed_serial(dev, data[i]);
        }
        if (dev->cfg.link != SP_LINK_SERIAL) {
            feed_slcan(dev, data[i]);
        }
    }
}

void sp_device_link_new(sp_device *dev)
{
    sp_frame_rx_init(&dev->rx);
    sp_slcan_discard_line(&dev->slcan);
    dev->isotp.rx_active = false;
    dev->auto_dirty = false;
    dev->auto_cobs_seen = false;
    dev->auto_line_binary = false;
    if (dev->cfg.link == SP_LINK_AUTO) {
        dev->active = SP_LINK_AUTO;
    }
}

uint32_t sp_device_idle_ms(const sp_device *dev, uint32_t max_ms)
{
    return sp_isotp_idle_ms(&dev->isotp, dev->now_ms, max_ms);
}

void sp_device_poll(sp_device *dev, uint32_t now_ms)
{
    dev->now_ms = now_ms;
    sp_isotp_poll(&dev->isotp, now_ms);
    if (sp_update_poll(now_ms)) {
        model_changed(dev); /* an unconfirmed trial fell back by itself */
    }
}
