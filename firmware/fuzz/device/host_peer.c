/* The host end of the link in the device fuzzer (fuzz_device.c): decodes everything the device
 * writes, as a host would, and traps on anything malformed. Serial: every byte must belong to a
 * well-formed frame (COBS, good CRC, version 1, a device->host type, that type's payload size).
 * CAN: every line must be a valid SLCAN reply or frame; ISO-TP messages are reassembled by a
 * host-side sp_isotp channel (which also sends flow control and segments the harness's requests);
 * raw CAN streaming output frames are collected for the harness to compare. */
#include <stdint.h>
#include <string.h>

#include "host_peer.h"
#include "sp_calib_msg.h"

host_peer peer;

static int is_reply_type(uint8_t t, size_t len)
{
    switch (t) {
    case SP_MSG_INFO: return len == SP_PROTO_INFO_SIZE;
    case SP_MSG_PONG: return len <= SP_PROTO_MAX_PAYLOAD;
    case SP_MSG_POSE: return len == SP_PROTO_POSE_SIZE;
    case SP_MSG_STREAM_STARTED: return len == 4;
    case SP_MSG_STREAM_POSE: return len == SP_PROTO_STREAM_POSE_SIZE;
    case SP_MSG_STREAM_STATS: return len == SP_PROTO_STREAM_STATS_SIZE;
    case SP_MSG_RESET_ACK: return len == 4;
    case SP_MSG_LINK_STATS: return len == SP_PROTO_LINK_STATS_SIZE;
    case SP_MSG_ERROR: return len == SP_PROTO_ERROR_SIZE;
    case SP_MSG_CALIBRATED: return len == SP_CALIB_REPLY_HEADER + 8u * sp_model_signature_get()->n_sensors;
    case SP_MSG_MODEL_READY: return len == 8;
    case SP_MSG_MODEL_ACK: return len == 8;
    case SP_MSG_SLOT_TABLE: return len == FUZZ_SLOT_TABLE_SIZE;
    default: return 0;
    }
}

static void on_device_frame(const uint8_t *raw, size_t n)
{
    sp_frame f;
    CHECK(sp_frame_parse(raw, n, &f) == SP_PERR_NONE);
    CHECK(f.version == SP_PROTO_VERSION);
    CHECK(is_reply_type(f.type, f.length));
    peer.n_replies++;
    peer.reply = f;
    memcpy(peer.reply_payload, f.payload, f.length);
    peer.reply.payload = peer.reply_payload;
}

/* ------------------------------------------------------------------------- serial host side */

static void host_serial_bytes(const uint8_t *data, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        size_t raw_len = 0;
        int err = 0;
        int r = sp_frame_rx_byte(&peer.rx, data[i], &raw_len, &err);
        CHECK(r != SP_RX_ERROR);
        if (r == SP_RX_FRAME) {
            on_device_frame(peer.rx.buf, raw_len);
        }
    }
}

/* ------------------------------------------------------------------------- CAN host side */
static char line[64];
static size_t line_len;
static uint32_t peer_now_ms;

void peer_can_send(void *ctx, const sp_can_frame *f)
{
    (void)ctx;
    CHECK(peer.n_pending < PEER_PENDING_MAX);
    peer.pending[peer.n_pending++] = *f;
}

static int hexval(char ch)
{
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1; /* the device writes upper-case hex only */
}

static void on_device_can_frame(const sp_can_frame *f)
{
    if (f->id == SP_CAN_DEFAULT_TX_ID) {
        if (f->dlc > 0 && (f->data[0] >> 4) == 3u && peer.tp.tx_state != 1u) {
            return; /* flow control answering a first frame the fuzzer wrote, not by peer.tp */
        }
        int r = sp_isotp_on_frame(&peer.tp, f, peer_now_ms);
        CHECK(r != SP_ISOTP_OVERSIZE && r != SP_ISOTP_ERROR);
        if (r == SP_ISOTP_MESSAGE) {
            on_device_frame(peer.tp.rx_buf, peer.tp.rx_len);
        }
    } else if (f->id >= SP_CAN_RAW_OUT_BASE && f->id < SP_CAN_RAW_OUT_BASE + SP_NUM_SEGMENTS) {
        CHECK(f->dlc == 8);
        unsigned s = f->id - SP_CAN_RAW_OUT_BASE;
        for (int c = 0; c < 4; c++) {
            peer.raw_out[s][c] = sp_get_i16(f->data + 2 * c);
        }
        peer.raw_out_mask |= 1u << s;
    } else if (f->id == SP_CAN_RAW_STATUS_ID) {
        CHECK(f->dlc == 8);
        peer.raw_status++;
    } else if (f->id == SP_CAN_RAW_ERROR_ID) {
        CHECK(f->dlc == 4);
        peer.raw_rejects++;
        peer.raw_reject_code = sp_get_i16(f->data);
    } else {
        CHECK(0); /* the device sends on no other identifier */
    }
}

static void on_device_line(void)
{
    if (line_len == 0 || (line_len == 1 && (line[0] == 'z' || line[0] == 'Z'))) {
        return; /* command acknowledged */
    }
    if (line[0] == 't') {
        CHECK(line_len >= 5);
        int id = 0;
        for (int i = 1; i <= 3; i++) {
            CHECK(hexval(line[i]) >= 0);
            id = id * 16 + hexval(line[i]);
        }
        sp_can_frame f;
        f.id = (uint16_t)id;
        CHECK(line[4] >= '0' && line[4] <= '8');
        f.dlc = (uint8_t)(line[4] - '0');
        CHECK(line_len == 5u + 2u * f.dlc);
        for (int i = 0; i < f.dlc; i++) {
            int hi = hexval(line[5 + 2 * i]), lo = hexval(line[6 + 2 * i]);
            CHECK(hi >= 0 && lo >= 0);
            f.data[i] = (uint8_t)(hi * 16 + lo);
        }
        on_device_can_frame(&f);
        return;
    }
    line[line_len] = '\0';
    CHECK(strcmp(line, "V0101") == 0 || strcmp(line, "v0101") == 0 || strcmp(line, "NSP01") == 0 ||
          strcmp(line, "F00") == 0);
}

static void host_can_bytes(const uint8_t *data, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        char ch = (char)data[i];
        if (ch == '\a') { /* BEL: an error reply, a token of its own */
            CHECK(line_len == 0);
            continue;
        }
        if (ch == '\r') {
            on_device_line();
            line_len = 0;
            continue;
        }
        CHECK(line_len + 1 < sizeof line);
        line[line_len++] = ch;
    }
}

void peer_reset(void)
{
    sp_frame_rx_init(&peer.rx);
    sp_isotp_init(&peer.tp, SP_CAN_DEFAULT_TX_ID, SP_CAN_DEFAULT_RX_ID, peer_can_send, NULL);
    peer.n_pending = 0;
    line_len = 0;
    peer.n_replies = 0;
    peer.raw_out_mask = 0;
    peer.raw_status = peer.raw_rejects = 0;
}

void peer_device_wrote(uint8_t link, const uint8_t *data, size_t n, uint32_t now_ms)
{
    peer_now_ms = now_ms;
    if (link == SP_LINK_SERIAL) {
        host_serial_bytes(data, n);
    } else if (link == SP_LINK_CAN) {
        host_can_bytes(data, n);
    }
    /* automatic link: a mix of both; only memory safety and the sizes are checked (by the caller) */
}
