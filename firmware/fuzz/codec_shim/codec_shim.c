/* A small C entry-point layer over the protocol codec for the Python tests (ctypes): the same
 * receiver, CRC, COBS, SLCAN and ISO-TP code the firmware runs, driven with arbitrary inputs.
 * Output records: u8 kind, u8 code, u16 length (LE), then length bytes. */
#include <string.h>

#include "sp_cobs.h"
#include "sp_crc16.h"
#include "sp_isotp.h"
#include "sp_protocol.h"
#include "sp_slcan.h"

typedef struct {
    uint8_t *out;
    size_t cap;
    size_t len;
    int overflow;
} sink;

static void emit(sink *s, uint8_t kind, uint8_t code, const void *data, size_t n)
{
    if (s->len + 4 + n > s->cap) {
        s->overflow = 1;
        return;
    }
    s->out[s->len++] = kind;
    s->out[s->len++] = code;
    s->out[s->len++] = (uint8_t)n;
    s->out[s->len++] = (uint8_t)(n >> 8);
    if (n > 0) {
        memcpy(s->out + s->len, data, n);
    }
    s->len += n;
}

uint16_t shim_crc16(const uint8_t *data, size_t n) { return sp_crc16(data, n); }

size_t shim_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap)
{
    return sp_cobs_encode(src, n, dst, cap);
}

long shim_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap)
{
    return sp_cobs_decode(src, n, dst, cap);
}

size_t shim_frame_build(uint8_t type, uint16_t seq, const uint8_t *payload, size_t len, uint8_t *out, size_t cap)
{
    return sp_frame_build(out, cap, type, seq, payload, len);
}

/* Receiver over a byte stream: kind 1 = good frame (code 0; bytes = raw frame), kind 2 = error
 * (code = error code, no bytes). A raw frame failing sp_frame_parse is reported as kind 2 too. */
long shim_rx_stream(const uint8_t *data, size_t n, uint8_t *out, size_t cap)
{
    static sp_frame_rx rx;
    sink s = {out, cap, 0, 0};
    sp_frame_rx_init(&rx);
    for (size_t i = 0; i < n; i++) {
        size_t raw_len = 0;
        int err = 0;
        int r = sp_frame_rx_byte(&rx, data[i], &raw_len, &err);
        if (r == SP_RX_FRAME) {
            sp_frame f;
            int e = sp_frame_parse(rx.buf, raw_len, &f);
            if (e == SP_PERR_NONE) {
                emit(&s, 1, 0, rx.buf, raw_len);
            } else {
                emit(&s, 2, (uint8_t)e, NULL, 0);
            }
        } else if (r == SP_RX_ERROR) {
            emit(&s, 2, (uint8_t)err, NULL, 0);
        }
    }
    return s.overflow ? -1 : (long)s.len;
}

/* SLCAN: kind 1 = received CAN frame (bytes: id u16 LE, dlc, data[dlc]), kind 3 = reply text. */
long shim_slcan_stream(const uint8_t *data, size_t n, uint8_t *out, size_t cap)
{
    static sp_slcan sl;
    sink s = {out, cap, 0, 0};
    sp_slcan_init(&sl);
    for (size_t i = 0; i < n; i++) {
        sp_can_frame f;
        char reply[SP_SLCAN_REPLY_MAX];
        size_t rl = 0;
        unsigned r = sp_slcan_byte(&sl, data[i], &f, reply, &rl);
        if (r & SP_SLCAN_FRAME) {
            uint8_t b[11] = {(uint8_t)f.id, (uint8_t)(f.id >> 8), f.dlc};
            memcpy(b + 3, f.data, f.dlc);
            emit(&s, 1, 0, b, 3u + f.dlc);
        }
        if (r & SP_SLCAN_REPLY) {
            emit(&s, 3, (uint8_t)((r & SP_SLCAN_ERROR) ? 1 : 0), reply, rl);
        }
    }
    return s.overflow ? -1 : (long)s.len;
}

size_t shim_slcan_encode(uint16_t id, uint8_t dlc, const uint8_t *data, char *out, size_t cap)
{
    sp_can_frame f;
    f.id = id;
    f.dlc = dlc;
    memset(f.data, 0, sizeof f.data);
    memcpy(f.data, data, dlc > 8 ? 8 : dlc);
    return sp_slcan_encode(&f, out, cap);
}

/* ISO-TP: frames in (records of 11 bytes: id u16, dlc, data[8], then u32 time ms = 15 bytes),
 * kind 1 = complete message (bytes), kind 4 = frame sent (id, dlc, data), kind 2 = oversize/error. */
static sink *isotp_sink;
static void isotp_send_cb(void *ctx, const sp_can_frame *f)
{
    (void)ctx;
    uint8_t b[11] = {(uint8_t)f->id, (uint8_t)(f->id >> 8), f->dlc};
    memcpy(b + 3, f->data, f->dlc);
    emit(isotp_sink, 4, 0, b, 3u + f->dlc);
}

long shim_isotp_session(const uint8_t *frames, size_t n_frames, const uint8_t *tx_msg, size_t tx_len, uint8_t *out,
                        size_t cap)
{
    static sp_isotp tp;
    sink s = {out, cap, 0, 0};
    isotp_sink = &s;
    sp_isotp_init(&tp, 0x6A0, 0x6A8, isotp_send_cb, NULL);
    if (tx_len > 0 && sp_isotp_send(&tp, tx_msg, tx_len, 0) != 0) {
        emit(&s, 2, 9, NULL, 0);
    }
    for (size_t i = 0; i < n_frames; i++) {
        const uint8_t *r = frames + 15 * i;
        sp_can_frame f;
        f.id = (uint16_t)(r[0] | (r[1] << 8));
        f.dlc = r[2];
        memcpy(f.data, r + 3, 8);
        uint32_t now = (uint32_t)r[11] | ((uint32_t)r[12] << 8) | ((uint32_t)r[13] << 16) | ((uint32_t)r[14] << 24);
        sp_isotp_poll(&tp, now);
        if (f.id != tp.rx_id) {
            continue;
        }
        int res = sp_isotp_on_frame(&tp, &f, now);
        if (res == SP_ISOTP_MESSAGE) {
            emit(&s, 1, 0, tp.rx_buf, tp.rx_len);
        } else if (res == SP_ISOTP_OVERSIZE || res == SP_ISOTP_ERROR) {
            emit(&s, 2, (uint8_t)res, NULL, 0);
        }
    }
    isotp_sink = NULL;
    return s.overflow ? -1 : (long)s.len;
}
