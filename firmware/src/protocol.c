/* Raw frames and the COBS byte-stream receiver (docs/protocol.md sections 1-2). */
#include "sp_protocol.h"

#include <string.h>

#include "sp_crc16.h"

int sp_frame_parse(const uint8_t *raw, size_t n, sp_frame *out)
{
    if (n < SP_PROTO_HEADER_SIZE + SP_PROTO_CRC_SIZE) {
        return SP_PERR_BAD_LENGTH;
    }
    if (n > SP_PROTO_MAX_RAW) {
        return SP_PERR_OVERRUN;
    }
    uint16_t crc = sp_get_u16(raw + n - SP_PROTO_CRC_SIZE);
    if (sp_crc16(raw, n - SP_PROTO_CRC_SIZE) != crc) {
        return SP_PERR_BAD_CRC;
    }
    out->version = raw[0];
    out->type = raw[1];
    out->seq = sp_get_u16(raw + 2);
    out->length = sp_get_u16(raw + 4);
    out->payload = raw + SP_PROTO_HEADER_SIZE;
    if ((size_t)out->length != n - SP_PROTO_HEADER_SIZE - SP_PROTO_CRC_SIZE) {
        return SP_PERR_BAD_LENGTH;
    }
    return SP_PERR_NONE;
}

size_t sp_frame_build(uint8_t *out, size_t cap, uint8_t type, uint16_t seq, const uint8_t *payload, size_t len)
{
    size_t total = SP_PROTO_HEADER_SIZE + len + SP_PROTO_CRC_SIZE;
    if (len > SP_PROTO_MAX_PAYLOAD || total > cap || (len > 0 && payload == NULL)) {
        return 0;
    }
    out[0] = (uint8_t)SP_PROTO_VERSION;
    out[1] = type;
    sp_put_u16(out + 2, seq);
    sp_put_u16(out + 4, (uint16_t)len);
    if (len > 0 && payload != out + SP_PROTO_HEADER_SIZE) {
        memmove(out + SP_PROTO_HEADER_SIZE, payload, len);
    }
    sp_put_u16(out + SP_PROTO_HEADER_SIZE + len, sp_crc16(out, SP_PROTO_HEADER_SIZE + len));
    return total;
}

size_t sp_frame_encode_serial(const uint8_t *raw, size_t n, uint8_t *out, size_t cap)
{
    if (cap < 1) {
        return 0;
    }
    size_t m = sp_cobs_encode(raw, n, out, cap - 1);
    if (m == 0) {
        return 0;
    }
    out[m] = 0;
    return m + 1;
}

void sp_frame_rx_init(sp_frame_rx *rx)
{
    rx->len = 0;
    rx->overrun = false;
}

int sp_frame_rx_byte(sp_frame_rx *rx, uint8_t b, size_t *raw_len, int *err)
{
    if (b != 0) {
        if (rx->len < sizeof rx->buf) {
            rx->buf[rx->len++] = b;
        } else {
            rx->overrun = true;
        }
        return SP_RX_NONE;
    }
    /* Delimiter: the buffered bytes are one frame. */
    size_t len = rx->len;
    bool overrun = rx->overrun;
    rx->len = 0;
    rx->overrun = false;
    if (overrun) {
        *err = SP_PERR_OVERRUN;
        return SP_RX_ERROR;
    }
    if (len == 0) {
        return SP_RX_NONE;
    }
    long dec = sp_cobs_decode(rx->buf, len, rx->buf, sizeof rx->buf);
    if (dec < 0) {
        *err = SP_PERR_BAD_FRAME;
        return SP_RX_ERROR;
    }
    *raw_len = (size_t)dec;
    return SP_RX_FRAME;
}
