/* libFuzzer harness for the device side with a real generated model linked in: the message
 * dispatcher (sp_device_feed / sp_device_handle_raw), sp_infer on adversarial inputs, and the serial
 * and CAN links (SLCAN lines, ISO-TP both ways, raw CAN streaming). Built through the firmware
 * Makefile (APP=fuzz/device, HOST_CC=clang, SANITIZE=1) for a codegen'd model by
 * bench/fuzz_protocol.sh.
 *
 * Input: byte 0 picks the mode, the rest drives it.
 *   0, 1, 2  raw bytes to a device on the serial / CAN (SLCAN) / automatic link
 *   3        structured serial session: records become valid frames (see next_record)
 *   4        structured CAN session: records become ISO-TP messages (segmented by a host-side sp_isotp
 *            channel, which also reassembles the device's replies and sends flow control) or raw
 *            CAN frames, all as SLCAN lines
 *   5        model update session over serial (update_session): records become MODEL_BEGIN / DATA /
 *            COMMIT / CONFIRM / SLOTS requests with the input's payloads, INFER requests, reboots
 *            (the store kept, the engine booted again) and clock steps (trial timeouts)
 * Every input starts on an erased flash store (fuzz_flash.c, RAM) with the update engine booted
 * afresh, so it replays alone.
 * Invariants (trap on violation; the link checks are the host peer's, host_peer.c):
 *   - serial link: every byte the device writes belongs to a well-formed frame (COBS, good CRC,
 *     version 1, a device->host type, that type's payload size);
 *   - CAN link: every line the device writes is a valid SLCAN reply or frame; its ISO-TP messages
 *     reassemble into well-formed frames;
 *   - structured modes: every request gets exactly one reply, with the request's seq, of the
 *     request's reply type or ERROR; an unknown type gets ERROR UNKNOWN_TYPE; a POSE/STREAM_POSE
 *     carries exactly the pose sp_infer computes for the same inputs, and every ERROR BAD_INPUT
 *     carries sp_infer's own code; raw CAN streaming answers each complete set with the 23 segment
 *     frames + status of that same inference (or the 0x141 rejection);
 *   - update session: every MODEL_* request gets exactly one reply with its seq, of its reply type
 *     (READY, ACK, SLOT_TABLE) or ERROR naming the request; every SLOT_TABLE names a valid active
 *     model whose hash is that of the model sp_infer runs, and (confirmed) its own fallback; the
 *     flash store's NOR rules hold for every write (fuzz_flash.c).
 */
#include <stdint.h>
#include <string.h>

#include "fuzz_flash.h"
#include "host_peer.h"
#include "sp_fixed.h"
#include "sp_protocol_device.h"
#include "sp_update.h"

static sp_device dev;
static sp_workspace ref_ws;
static uint32_t now_ms;
static uint32_t cycle_counter;

static uint32_t fake_cycles(void) { return cycle_counter += 3u; }

/* ------------------------------------------------------------------------- input cursor */
typedef struct {
    const uint8_t *p;
    size_t n;
} cursor;

static uint8_t take(cursor *c)
{
    if (c->n == 0) {
        return 0;
    }
    c->n--;
    return *c->p++;
}

static int16_t take16(cursor *c)
{
    uint16_t lo = take(c);
    uint16_t hi = take(c);
    return (int16_t)(uint16_t)(lo | (uint16_t)(hi << 8));
}

/* ------------------------------------------------------------------------- the harness's mirror */
static int16_t raw_in[SP_PROTO_MAX_SENSORS][4]; /* raw CAN streaming: the sensors sent so far */
static uint32_t raw_in_mask;
static int raw_streaming;

/* ------------------------------------------------------------------------- the device */
static void device_write(void *ctx, const uint8_t *data, size_t n)
{
    (void)ctx;
    CHECK(n > 0 && n <= SP_PROTO_MAX_ENCODED + 1);
    peer_device_wrote(dev.cfg.link, data, n, now_ms);
}

static void device_reset(uint8_t link)
{
    sp_device_config cfg = {"fuzz", SP_CYCLES_CPU, 1000000u, link, SP_CAN_DEFAULT_RX_ID, SP_CAN_DEFAULT_TX_ID};
    sp_device_init(&dev, &cfg, device_write, NULL, fake_cycles);
    peer_reset();
    now_ms = 0;
}

/* Put the queued host frames on the line and let both ISO-TP channels run until the link is idle. */
static void pump(void)
{
    for (int it = 0; it < 3000; it++) {
        size_t n = peer.n_pending;
        sp_can_frame local[PEER_PENDING_MAX];
        memcpy(local, peer.pending, n * sizeof local[0]);
        peer.n_pending = 0;
        for (size_t i = 0; i < n; i++) {
            char text[SP_SLCAN_FRAME_TEXT_MAX];
            size_t len = sp_slcan_encode(&local[i], text, sizeof text);
            CHECK(len > 0);
            sp_device_feed(&dev, (const uint8_t *)text, len);
        }
        sp_isotp_poll(&peer.tp, now_ms);
        sp_device_poll(&dev, now_ms);
        if (n == 0 && peer.n_pending == 0 && !sp_isotp_tx_busy(&peer.tp) && !sp_isotp_tx_busy(&dev.isotp) &&
            !peer.tp.rx_active) {
            return;
        }
        now_ms++;
    }
}

/* ------------------------------------------------------------------------- structured input */
static const uint8_t type_table[16] = {
    SP_MSG_HELLO,        SP_MSG_PING,         SP_MSG_INFER,        SP_MSG_INFER, SP_MSG_INFER, SP_MSG_STREAM_START,
    SP_MSG_STREAM_FRAME, SP_MSG_STREAM_FRAME, SP_MSG_STREAM_STOP,  SP_MSG_RESET, SP_MSG_STATS, 0x42,
    SP_MSG_POSE,         SP_MSG_INFER,        SP_MSG_STREAM_FRAME, SP_MSG_PING};

/* One sensor quaternion from the input; with `unit`, scaled to |q| = 1 in Q14 and then nudged by a
 * signed step on one component (to probe the tolerance of sp_check_quaternion). */
static void make_quat(cursor *c, int unit, uint8_t *out)
{
    int32_t v[4];
    for (int i = 0; i < 4; i++) {
        v[i] = take16(c);
    }
    if (unit) {
        uint64_t s = 0;
        for (int i = 0; i < 4; i++) {
            s += (uint64_t)((int64_t)v[i] * v[i]);
        }
        uint32_t r = sp_isqrt64(s);
        if (r == 0) {
            v[0] = SP_Q_ONE;
            r = SP_Q_ONE;
            v[1] = v[2] = v[3] = 0;
        }
        for (int i = 0; i < 4; i++) {
            int64_t num = (int64_t)v[i] * SP_Q_ONE;
            v[i] = (int32_t)((num >= 0 ? num + r / 2 : num - r / 2) / (int64_t)r);
        }
        uint8_t nudge = take(c);
        v[nudge & 3] += (int8_t)nudge >> 2;
        for (int i = 0; i < 4; i++) {
            v[i] = v[i] > INT16_MAX ? INT16_MAX : (v[i] < INT16_MIN ? INT16_MIN : v[i]);
        }
    }
    for (int i = 0; i < 4; i++) {
        sp_put_i16(out + 2 * i, (int16_t)v[i]);
    }
}

typedef struct {
    uint8_t type;
    uint16_t seq;
    size_t len;
    int exact; /* the payload has the right size for the type */
    uint8_t payload[SP_PROTO_MAX_PAYLOAD];
} request;

static void build_request(cursor *c, uint8_t op, uint16_t seq, request *rq)
{
    uint8_t ns = sp_model_signature_get()->n_sensors;
    int unit = (op & 0x80u) != 0;
    uint8_t lb = take(c);
    rq->type = type_table[(op >> 3) & 15u];
    rq->seq = seq;
    rq->exact = lb < 0xF0u;
    memset(rq->payload, 0, sizeof rq->payload);
    if (!rq->exact) {
        rq->len = take(c);
        for (size_t i = 0; i < rq->len; i++) {
            rq->payload[i] = take(c);
        }
        return;
    }
    switch (rq->type) {
    case SP_MSG_PING: rq->len = lb % 64u; break;
    case SP_MSG_INFER: rq->len = 8u * ns; break;
    case SP_MSG_STREAM_START: rq->len = 4; break;
    case SP_MSG_STREAM_FRAME: rq->len = 4u + 8u * ns; break;
    case 0x42: rq->len = lb % 16u; break;
    default: rq->len = 0; break;
    }
    uint8_t *p = rq->payload;
    if (rq->type == SP_MSG_INFER || rq->type == SP_MSG_STREAM_FRAME) {
        if (rq->type == SP_MSG_STREAM_FRAME) {
            sp_put_u32(p, (uint32_t)take(c) | ((uint32_t)take(c) << 8));
            p += 4;
        }
        for (uint8_t s = 0; s < ns; s++) {
            make_quat(c, unit, p + 8 * s);
        }
    } else if (rq->type == SP_MSG_STREAM_START && unit) {
        sp_put_u16(p, (uint16_t)(1u + (uint16_t)take16(c) % 1000u));
        p[2] = take(c) & 1u;
    } else {
        for (size_t i = 0; i < rq->len; i++) {
            p[i] = take(c);
        }
    }
}

static void load_sensors(const uint8_t *p, int16_t s[SP_PROTO_MAX_SENSORS][4])
{
    uint8_t ns = sp_model_signature_get()->n_sensors;
    for (uint8_t i = 0; i < ns; i++) {
        for (int c = 0; c < 4; c++) {
            s[i][c] = sp_get_i16(p + 8 * i + 2 * c);
        }
    }
}

static int reference_infer(const int16_t s[SP_PROTO_MAX_SENSORS][4], int16_t pose[SP_NUM_SEGMENTS][4])
{
    return sp_infer((const int16_t(*)[4])s, pose, &ref_ws);
}

static void check_pose_bytes(const uint8_t *bytes, const int16_t pose[SP_NUM_SEGMENTS][4])
{
    for (int s = 0; s < SP_NUM_SEGMENTS; s++) {
        for (int c = 0; c < 4; c++) {
            CHECK(sp_get_i16(bytes + 8 * s + 2 * c) == pose[s][c]);
        }
    }
}

/* The reply to one request must be exactly one frame with its seq, of its reply type or ERROR, and
 * carry what sp_infer computes. */
static void check_reply(const request *rq)
{
    CHECK(peer.n_replies == 1);
    CHECK(peer.reply.seq == rq->seq);
    int known = rq->type >= SP_MSG_HELLO && rq->type <= SP_MSG_STATS;
    if (!known) {
        CHECK(peer.reply.type == SP_MSG_ERROR && peer.reply_payload[0] == SP_PERR_UNKNOWN_TYPE);
        return;
    }
    CHECK(peer.reply.type == (rq->type | 0x80u) || peer.reply.type == SP_MSG_ERROR);
    if (peer.reply.type == SP_MSG_ERROR) {
        CHECK(peer.reply_payload[1] == rq->type);
        if (!rq->exact) {
            return;
        }
        CHECK(peer.reply_payload[0] != SP_PERR_BAD_LENGTH);
        if (peer.reply_payload[0] == SP_PERR_BAD_INPUT &&
            (rq->type == SP_MSG_INFER || rq->type == SP_MSG_STREAM_FRAME)) {
            int16_t s[SP_PROTO_MAX_SENSORS][4], pose[SP_NUM_SEGMENTS][4];
            load_sensors(rq->payload + (rq->type == SP_MSG_STREAM_FRAME ? 4 : 0), s);
            int rc = reference_infer(s, pose);
            CHECK(rc != SP_OK && sp_get_i16(peer.reply_payload + 2) == rc);
        }
        if (rq->type == SP_MSG_INFER) {
            CHECK(peer.reply_payload[0] == SP_PERR_BAD_INPUT || peer.reply_payload[0] == SP_PERR_BUSY);
        }
        return;
    }
    if (rq->type == SP_MSG_INFER || rq->type == SP_MSG_STREAM_FRAME) {
        int16_t s[SP_PROTO_MAX_SENSORS][4], pose[SP_NUM_SEGMENTS][4];
        int frame = rq->type == SP_MSG_STREAM_FRAME;
        load_sensors(rq->payload + (frame ? 4 : 0), s);
        CHECK(reference_infer(s, pose) == SP_OK);
        check_pose_bytes(peer.reply_payload + (frame ? 8 : 4), pose);
        if (frame) {
            CHECK(sp_get_u32(peer.reply_payload) == sp_get_u32(rq->payload));
        }
    } else if (rq->type == SP_MSG_PING) {
        CHECK(peer.reply.length == rq->len && memcmp(peer.reply_payload, rq->payload, rq->len) == 0);
    } else if (rq->type == SP_MSG_STREAM_START) {
        CHECK(memcmp(peer.reply_payload, rq->payload, 4) == 0);
    }
}

static void send_serial_request(const request *rq)
{
    uint8_t raw[SP_PROTO_MAX_RAW];
    uint8_t enc[SP_PROTO_MAX_ENCODED + 2];
    size_t n = sp_frame_build(raw, sizeof raw, rq->type, rq->seq, rq->payload, rq->len);
    CHECK(n > 0);
    enc[0] = 0; /* the host's leading delimiter */
    size_t e = sp_frame_encode_serial(raw, n, enc + 1, sizeof enc - 1);
    CHECK(e > 0);
    peer.n_replies = 0;
    sp_device_feed(&dev, enc, e + 1);
    check_reply(rq);
}

static void structured_serial(cursor *c)
{
    device_reset(SP_LINK_SERIAL);
    uint16_t seq = 1;
    for (int guard = 0; c->n > 0 && guard < 64; guard++) {
        uint8_t op = take(c);
        if ((op & 7u) <= 4u) {
            request rq;
            build_request(c, op, seq++, &rq);
            send_serial_request(&rq);
        } else {
            /* garbage, then a delimiter: at most one ERROR (seq 0xFFFF); the next request is clean */
            uint8_t junk[64];
            size_t n = take(c) % sizeof junk;
            for (size_t i = 0; i < n; i++) {
                junk[i] = take(c);
            }
            peer.n_replies = 0;
            sp_device_feed(&dev, junk, n);
            sp_device_feed(&dev, (const uint8_t *)"", 1);
            CHECK(peer.n_replies <= 1 + n);
        }
    }
}

static void raw_can_frame(cursor *c, uint8_t op)
{
    uint8_t ns = sp_model_signature_get()->n_sensors;
    sp_can_frame f;
    f.id = (uint16_t)(SP_CAN_RAW_IN_BASE + take(c) % (ns + 2u));
    f.dlc = (op & 0x80u) ? 8 : (uint8_t)(take(c) % 9u);
    if (op & 0x80u) {
        make_quat(c, 1, f.data);
    } else {
        for (int i = 0; i < 8; i++) {
            f.data[i] = take(c);
        }
    }
    unsigned i = f.id - SP_CAN_RAW_IN_BASE;
    int completes = 0;
    if (raw_streaming && i < ns && f.dlc == 8) {
        for (int k = 0; k < 4; k++) {
            raw_in[i][k] = sp_get_i16(f.data + 2 * k);
        }
        raw_in_mask |= 1u << i;
        completes = i + 1u == ns;
    }
    peer.raw_out_mask = 0;
    peer.raw_status = peer.raw_rejects = 0;
    peer.n_replies = 0;
    peer_can_send(NULL, &f);
    pump();
    CHECK(peer.n_replies == 0);
    if (!completes) {
        CHECK(peer.raw_status == 0 && peer.raw_rejects == 0 && peer.raw_out_mask == 0);
        return;
    }
    uint32_t all = (1u << ns) - 1u;
    int complete = (raw_in_mask & all) == all;
    raw_in_mask = 0;
    int16_t pose[SP_NUM_SEGMENTS][4];
    int rc = complete ? reference_infer(raw_in, pose) : -100;
    if (rc != SP_OK) {
        CHECK(peer.raw_rejects == 1 && peer.raw_status == 0 && peer.raw_reject_code == rc);
        return;
    }
    CHECK(peer.raw_status == 1 && peer.raw_rejects == 0 && peer.raw_out_mask == (1u << SP_NUM_SEGMENTS) - 1u);
    for (int s = 0; s < SP_NUM_SEGMENTS; s++) {
        for (int k = 0; k < 4; k++) {
            CHECK(peer.raw_out[s][k] == pose[s][k]);
        }
    }
}

static void structured_can(cursor *c)
{
    device_reset(SP_LINK_CAN);
    raw_streaming = 0;
    raw_in_mask = 0;
    sp_device_feed(&dev, (const uint8_t *)"S8\rO\r", 5);
    uint16_t seq = 1;
    for (int guard = 0; c->n > 0 && guard < 48; guard++) {
        uint8_t op = take(c);
        uint8_t kind = op & 7u;
        if (kind <= 4u) {
            request rq;
            build_request(c, op, seq++, &rq);
            if (rq.type == SP_MSG_STREAM_START && rq.exact && (rq.payload[2] & 1u) == 0u) {
                rq.payload[2] |= (uint8_t)(op >> 6 & 1u); /* reach the raw mode often */
            }
            uint8_t raw[SP_PROTO_MAX_RAW];
            size_t n = sp_frame_build(raw, sizeof raw, rq.type, rq.seq, rq.payload, rq.len);
            CHECK(n > 0);
            peer.n_replies = 0;
            int was_raw = raw_streaming;
            CHECK(sp_isotp_send(&peer.tp, raw, n, now_ms) == 0);
            pump();
            check_reply(&rq);
            if (peer.reply.type == SP_MSG_STREAM_STARTED) {
                raw_streaming = (rq.payload[2] & 1u) != 0;
                raw_in_mask = 0;
            } else if (peer.reply.type == SP_MSG_STREAM_STATS || peer.reply.type == SP_MSG_RESET_ACK) {
                raw_streaming = 0;
            }
            if (was_raw && rq.exact && (rq.type == SP_MSG_INFER || rq.type == SP_MSG_STREAM_FRAME)) {
                CHECK(peer.reply.type == SP_MSG_ERROR && peer.reply_payload[0] == SP_PERR_BUSY);
            }
        } else if (kind == 5u) {
            raw_can_frame(c, op);
        } else if (kind == 6u) {
            now_ms += (uint32_t)take(c) * 10u; /* let ISO-TP timeouts fire */
            pump();
        } else {
            /* an arbitrary SLCAN line (may be a command, a frame, or junk); afterwards the line is
             * closed and reopened and any reception in progress abandoned */
            char junk[40];
            size_t n = take(c) % sizeof junk;
            for (size_t i = 0; i < n; i++) {
                junk[i] = (char)take(c);
            }
            sp_device_feed(&dev, (const uint8_t *)junk, n);
            sp_device_feed(&dev, (const uint8_t *)"\rC\rS8\rO\r", 8);
            now_ms += SP_ISOTP_TIMEOUT_MS + 10u;
            pump();
            sp_isotp_init(&peer.tp, SP_CAN_DEFAULT_TX_ID, SP_CAN_DEFAULT_RX_ID, peer_can_send, NULL);
            peer.n_pending = 0;
            /* the junk may have been a valid STREAM_START/STOP or raw sensor frames: read (never
             * write) the device's stream state to resynchronise the mirror */
            raw_streaming = dev.stream.running && dev.stream.raw_can;
            raw_in_mask = dev.stream.raw_mask;
            memcpy(raw_in, dev.sensors, sizeof raw_in);
        }
    }
}

/* ------------------------------------------------------------------------- update session */
static void check_slot_table(const uint8_t *t)
{
    CHECK(t[0] <= 2u && t[1] <= 1u && t[2] <= 2u);
    const uint8_t *active = t + 12u + 40u * t[0];
    CHECK(active[0] == 1u);                                             /* a valid model is active */
    CHECK(memcmp(active + 8, sp_model_signature_get()->hash, 32) == 0); /* and it is the one that answers */
    CHECK(t[12] == 1u);                                                 /* the factory entry is always valid */
    if (t[1] == 0u) {
        CHECK(t[2] == t[0]);
    }
}

static void send_model_request(uint8_t type, uint16_t seq, const uint8_t *payload, size_t len)
{
    static const uint8_t reply_of[5] = {SP_MSG_MODEL_READY, SP_MSG_MODEL_ACK, SP_MSG_SLOT_TABLE, SP_MSG_SLOT_TABLE,
                                        SP_MSG_SLOT_TABLE};
    uint8_t raw[SP_PROTO_MAX_RAW];
    uint8_t enc[SP_PROTO_MAX_ENCODED + 2];
    size_t n = sp_frame_build(raw, sizeof raw, type, seq, payload, len);
    CHECK(n > 0);
    enc[0] = 0;
    size_t e = sp_frame_encode_serial(raw, n, enc + 1, sizeof enc - 1);
    CHECK(e > 0);
    peer.n_replies = 0;
    sp_device_feed(&dev, enc, e + 1);
    CHECK(peer.n_replies == 1 && peer.reply.seq == seq);
    if (peer.reply.type == SP_MSG_ERROR) {
        CHECK(peer.reply_payload[1] == type);
        return;
    }
    CHECK(peer.reply.type == reply_of[type - SP_MSG_MODEL_BEGIN]);
    if (peer.reply.type == SP_MSG_SLOT_TABLE) {
        check_slot_table(peer.reply_payload);
    }
}

/* Records: op, then by op % 8
 *   0..4  MODEL_BEGIN + op: u16 length (mod 513), that many payload bytes
 *   5     INFER: n_sensors unit quaternions (make_quat), the reply checked as in the other sessions
 *   6     reboot: the engine's RAM state is forgotten and it boots from the store (a trial falls back)
 *   7     u16 steps of 100 ms of the device clock, then a poll (a trial's confirm timeout) */
static void update_session(cursor *c)
{
    device_reset(SP_LINK_SERIAL);
    uint8_t ns = sp_model_signature_get()->n_sensors;
    uint16_t seq = 1;
    for (int guard = 0; c->n > 0 && guard < 256; guard++) {
        uint8_t op = take(c);
        uint8_t kind = op % 8u;
        if (kind <= 4u) {
            uint8_t payload[SP_PROTO_MAX_PAYLOAD];
            size_t len = (uint16_t)take16(c) % (SP_PROTO_MAX_PAYLOAD + 1u);
            for (size_t i = 0; i < len; i++) {
                payload[i] = take(c);
            }
            send_model_request((uint8_t)(SP_MSG_MODEL_BEGIN + kind), seq++, payload, len);
        } else if (kind == 5u) {
            request rq;
            rq.type = SP_MSG_INFER;
            rq.seq = seq++;
            rq.exact = 1;
            rq.len = 8u * ns;
            memset(rq.payload, 0, sizeof rq.payload);
            for (uint8_t s = 0; s < ns; s++) {
                make_quat(c, 1, rq.payload + 8 * s);
            }
            send_serial_request(&rq);
        } else if (kind == 6u) {
            sp_update_reboot();
            sp_update_boot();
            device_reset(SP_LINK_SERIAL);
        } else {
            now_ms += (uint32_t)(uint16_t)take16(c) * 100u;
            sp_device_poll(&dev, now_ms);
        }
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (size == 0) {
        return 0;
    }
    fuzz_flash_erase_all();
    sp_update_reboot();
    sp_update_boot();
    cursor c = {data + 1, size - 1};
    switch (data[0] % 6u) {
    case 0:
    case 1:
    case 2: {
        static const uint8_t links[3] = {SP_LINK_SERIAL, SP_LINK_CAN, SP_LINK_AUTO};
        device_reset(links[data[0] % 6u]);
        /* arbitrary splits and time steps between chunks */
        while (c.n > 0) {
            size_t chunk = 1u + take(&c) % 64u;
            chunk = chunk > c.n ? c.n : chunk;
            sp_device_feed(&dev, c.p, chunk);
            peer.n_pending = 0; /* flow control the peer would send: this "host" is the fuzzer */
            c.p += chunk;
            c.n -= chunk;
            now_ms += 7u;
            sp_device_poll(&dev, now_ms);
        }
        break;
    }
    case 3: structured_serial(&c); break;
    case 4: structured_can(&c); break;
    default: update_session(&c); break;
    }
    return 0;
}
