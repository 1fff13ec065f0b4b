/* Message dispatcher: decodes requests, answers them, runs sp_infer (docs/protocol.md 3-5). */
#include "sp_protocol_device.h"

#include <string.h>

#include "sp_crc16.h"

#define VIA_SERIAL 0
#define VIA_CAN 1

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
    p[SP_INFO_OFF_FLAGS] = 0;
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

/* Runs sp_infer on dev->sensors; writes cycles + pose at out (188 bytes). Returns the sp_infer code. */
static int run_inference(sp_device *dev, uint8_t *out)
{
    uint32_t t0 = dev->cycles();
    int rc = sp_infer((const int16_t(*)[4])dev->sensors, dev->pose, &dev->ws);
    uint32_t t1 = dev->cycles();
    if (rc != SP_OK) {
        dev->counters[SP_CNT_BAD_INPUT]++;
        return rc;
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
    memset(dev->counters, 0, sizeof dev->counters);
    sp_frame_rx_init(&dev->rx);
    dev->isotp.rx_active = false;
    dev->isotp.errors = 0;
    dev->isotp.timeouts = 0;
    dev->slcan.errors = 0;
}

static bool expect_len(sp_device *dev, int via, const sp_frame *f, size_t want)
{
    if (f->length == want) {
        return true;
    }
    dev->counters[SP_CNT_BAD_LENGTH]++;
    send_error(dev, via, f->seq, SP_PERR_BAD_LENGTH, f->type, (int16_t)want);
    return false;
}

static void on_stream_frame(sp_device *dev, int via, const sp_frame *f, uint8_t ns)
{
    sp_stream_state *st = &dev->stream;
    if (!st->running || st->raw_can) {
        send_error(dev, via, f->seq, SP_PERR_NOT_STREAMING, f->type, 0);
        return;
    }
    if (!expect_len(dev, via, f, 4u + 8u * ns)) {
        return;
    }
    uint32_t index = sp_get_u32(f->payload);
    st->received++;
    if (!st->have_index || index > st->last_index) {
        if (st->have_index && index - st->last_index > 1u) {
            st->dropped += index - st->last_index - 1u;
        }
        st->last_index = index;
        st->have_index = true;
    } else {
        st->out_of_order++;
    }
    load_sensors(dev, f->payload + 4, ns);
    int rc = run_inference(dev, dev->payload + 4);
    if (rc != SP_OK) {
        st->bad_input++;
        send_error(dev, via, f->seq, SP_PERR_BAD_INPUT, f->type, (int16_t)rc);
        return;
    }
    sp_put_u32(dev->payload, index);
    st->answered++;
    send_message(dev, via, SP_MSG_STREAM_POSE, f->seq, SP_PROTO_STREAM_POSE_SIZE);
}

static void dispatch(sp_device *dev, int via, const sp_frame *f)
{
    uint8_t ns = n_sensors();
    switch (f->type) {
    case SP_MSG_HELLO:
        if (expect_len(dev, via, f, 0)) {
            send_message(dev, via, SP_MSG_INFO, f->seq, build_info(dev));
        }
        return;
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
        if (!expect_len(dev, via, f, 8u * ns)) {
            return;
        }
        load_sensors(dev, f->payload, ns);
        int rc = run_inference(dev, dev->payload);
        if (rc != SP_OK) {
            send_error(dev, via, f->seq, SP_PERR_BAD_INPUT, f->type, (int16_t)rc);
            return;
        }
        send_message(dev, via, SP_MSG_POSE, f->seq, SP_PROTO_POSE_SIZE);
        return;
    }
    case SP_MSG_STREAM_START: {
        if (!expect_len(dev, via, f, 4)) {
            return;
        }
        uint16_t rate = sp_get_u16(f->payload);
        uint8_t flags = f->payload[2];
        bool raw = (flags & 1u) != 0;
        if (rate == 0 || rate > 1000 || (flags & ~1u) != 0 || (raw && via != VIA_CAN)) {
            send_error(dev, via, f->seq, SP_PERR_BAD_INPUT, f->type, 0);
            return;
        }
        memset(&dev->stream, 0, sizeof dev->stream);
        dev->stream.running = true;
        dev->stream.raw_can = raw;
        dev->stream.rate_hz = rate;
        memmove(dev->payload, f->payload, 4);
        send_message(dev, via, SP_MSG_STREAM_STARTED, f->seq, 4);
        return;
    }
    case SP_MSG_STREAM_FRAME:
        on_stream_frame(dev, via, f, ns);
        return;
    case SP_MSG_STREAM_STOP: {
        if (!expect_len(dev, via, f, 0)) {
            return;
        }
        sp_stream_state *st = &dev->stream;
        if (!st->running) {
            send_error(dev, via, f->seq, SP_PERR_NOT_STREAMING, f->type, 0);
            return;
        }
        st->running = false;
        const uint32_t v[6] = {st->received, st->answered, st->dropped, st->out_of_order, st->bad_input,
                               st->last_index};
        for (int i = 0; i < 6; i++) {
            sp_put_u32(dev->payload + 4 * i, v[i]);
        }
        send_message(dev, via, SP_MSG_STREAM_STATS, f->seq, SP_PROTO_STREAM_STATS_SIZE);
        return;
    }
    case SP_MSG_RESET:
        if (!expect_len(dev, via, f, 0)) {
            return;
        }
        reset_state(dev);
        dev->resets++;
        dev->counters[SP_CNT_RESETS] = dev->resets;
        sp_put_u32(dev->payload, dev->resets);
        send_message(dev, via, SP_MSG_RESET_ACK, f->seq, 4);
        return;
    case SP_MSG_STATS:
        if (!expect_len(dev, via, f, 0)) {
            return;
        }
        dev->counters[SP_CNT_ISOTP_ERRORS] = dev->isotp.errors + dev->isotp.timeouts;
        dev->counters[SP_CNT_SLCAN_ERRORS] = dev->slcan.errors;
        for (int i = 0; i < SP_CNT_COUNT; i++) {
            sp_put_u32(dev->payload + 4 * i, dev->counters[i]);
        }
        send_message(dev, via, SP_MSG_LINK_STATS, f->seq, SP_PROTO_LINK_STATS_SIZE);
        return;
    default:
        dev->counters[SP_CNT_UNKNOWN_TYPE]++;
        send_error(dev, via, f->seq, SP_PERR_UNKNOWN_TYPE, f->type, 0);
        return;
    }
}

void sp_device_handle_raw(sp_device *dev, const uint8_t *raw, size_t n, int can)
{
    int via = can ? VIA_CAN : VIA_SERIAL;
    sp_frame f;
    f.seq = SP_PROTO_SEQ_UNSOLICITED;
    int e = sp_frame_parse(raw, n, &f);
    if (e == SP_PERR_BAD_LENGTH && n >= SP_PROTO_HEADER_SIZE + SP_PROTO_CRC_SIZE) {
        /* CRC good, length field wrong: the header is trusted, answer with its seq. */
        count_error(dev, e);
        send_error(dev, via, f.seq, (uint8_t)e, f.type, 0);
        return;
    }
    if (e != SP_PERR_NONE) {
        count_error(dev, e);
        send_error(dev, via, SP_PROTO_SEQ_UNSOLICITED, (uint8_t)e, 0, 0);
        return;
    }
    if (dev->active == SP_LINK_AUTO) {
        dev->active = can ? SP_LINK_CAN : SP_LINK_SERIAL;
    }
    if (f.version != SP_PROTO_VERSION) {
        count_error(dev, SP_PERR_WRONG_VERSION);
        send_error(dev, via, f.seq, SP_PERR_WRONG_VERSION, f.type, (int16_t)SP_PROTO_VERSION);
        return;
    }
    dev->counters[SP_CNT_FRAMES_OK]++;
    if (dev->stream.running && dev->stream.raw_can && f.type != SP_MSG_STREAM_STOP &&
        f.type != SP_MSG_PING && f.type != SP_MSG_HELLO && f.type != SP_MSG_STATS &&
        f.type != SP_MSG_RESET) {
        send_error(dev, via, f.seq, SP_PERR_BUSY, f.type, 0);
        return;
    }
    dispatch(dev, via, &f);
}

/* ---------------------------------------------------------------------------------- CAN */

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
    int rc = complete ? run_inference(dev, dev->payload) : SP_ERR_INPUT_NAN_LIKE;
    if (!complete) {
        st->dropped++;
    } else if (rc != SP_OK) {
        st->bad_input++;
    }
    if (!complete || rc != SP_OK) {
        out.id = SP_CAN_RAW_ERROR_ID;
        out.dlc = 4;
        memset(out.data, 0, sizeof out.data);
        sp_put_i16(out.data, (int16_t)(complete ? rc : -100));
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
    } else if (r == SP_RX_ERROR) {
        count_error(dev, err);
        send_error(dev, VIA_SERIAL, SP_PROTO_SEQ_UNSOLICITED, (uint8_t)err, 0, 0);
    }
}

static void feed_slcan(sp_device *dev, uint8_t b)
{
    sp_can_frame cf;
    char reply[SP_SLCAN_REPLY_MAX];
    size_t rl = 0;
    unsigned r = sp_slcan_byte(&dev->slcan, b, &cf, reply, &rl);
    if ((r & SP_SLCAN_VALID) && dev->active == SP_LINK_AUTO) {
        dev->active = SP_LINK_CAN;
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
        uint8_t active = dev->active;
        if (active == SP_LINK_SERIAL || active == SP_LINK_AUTO) {
            feed_serial(dev, data[i]);
        }
        if (active == SP_LINK_CAN || active == SP_LINK_AUTO) {
            feed_slcan(dev, data[i]);
        }
    }
}

void sp_device_poll(sp_device *dev, uint32_t now_ms)
{
    dev->now_ms = now_ms;
    sp_isotp_poll(&dev->isotp, now_ms);
}
