/* The sparsepose device protocol, version 1: raw frames, message types, error codes, the
 * byte-stream receiver and little-endian helpers. docs/protocol.md is the specification. */
#ifndef SP_PROTOCOL_H
#define SP_PROTOCOL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "sp_cobs.h"

#define SP_PROTO_VERSION         1u
#define SP_PROTO_HEADER_SIZE     6u
#define SP_PROTO_CRC_SIZE        2u
#define SP_PROTO_MAX_PAYLOAD     512u
#define SP_PROTO_MAX_RAW         (SP_PROTO_HEADER_SIZE + SP_PROTO_MAX_PAYLOAD + SP_PROTO_CRC_SIZE) /* 520 */
#define SP_PROTO_MAX_ENCODED     (SP_PROTO_MAX_RAW + (SP_PROTO_MAX_RAW + 253u) / 254u)             /* 523 */
#define SP_PROTO_SEQ_UNSOLICITED 0xFFFFu
#define SP_PROTO_MAX_SENSORS     23u
#define SP_PROTO_POSE_SEGMENTS   23u

enum sp_msg_type {
    SP_MSG_HELLO = 0x01,
    SP_MSG_PING = 0x02,
    SP_MSG_INFER = 0x03,
    SP_MSG_STREAM_START = 0x04,
    SP_MSG_STREAM_FRAME = 0x05,
    SP_MSG_STREAM_STOP = 0x06,
    SP_MSG_RESET = 0x07,
    SP_MSG_STATS = 0x08,
    SP_MSG_CALIBRATE = 0x09,   /* docs/protocol.md 3.11 */
    SP_MSG_MODEL_BEGIN = 0x0A, /* model update, docs/protocol.md 3.12 */
    SP_MSG_MODEL_DATA = 0x0B,
    SP_MSG_MODEL_COMMIT = 0x0C,
    SP_MSG_MODEL_CONFIRM = 0x0D,
    SP_MSG_MODEL_SLOTS = 0x0E,
    SP_MSG_INFO = 0x81,
    SP_MSG_PONG = 0x82,
    SP_MSG_POSE = 0x83,
    SP_MSG_STREAM_STARTED = 0x84,
    SP_MSG_STREAM_POSE = 0x85,
    SP_MSG_STREAM_STATS = 0x86,
    SP_MSG_RESET_ACK = 0x87,
    SP_MSG_LINK_STATS = 0x88,
    SP_MSG_CALIBRATED = 0x89,
    SP_MSG_MODEL_READY = 0x8A,
    SP_MSG_MODEL_ACK = 0x8B,
    SP_MSG_SLOT_TABLE = 0x8E, /* the reply of MODEL_COMMIT, MODEL_CONFIRM and MODEL_SLOTS */
    SP_MSG_ERROR = 0xFF
};

enum sp_proto_error {
    SP_PERR_NONE = 0,
    SP_PERR_BAD_CRC = 1,
    SP_PERR_BAD_LENGTH = 2,
    SP_PERR_UNKNOWN_TYPE = 3,
    SP_PERR_BAD_INPUT = 4,
    SP_PERR_BUSY = 5,
    SP_PERR_WRONG_VERSION = 6,
    SP_PERR_BAD_FRAME = 7,
    SP_PERR_OVERRUN = 8,
    SP_PERR_NOT_STREAMING = 9,
    SP_PERR_INTERNAL = 10,
    SP_PERR_NOT_STILL = 16,       /* CALIBRATE: the window moved (detail: its max sin(theta/2), Q14) */
    SP_PERR_SENSOR_MISSING = 17,  /* CALIBRATE: a NaN-like reading (detail: the sensor) */
    SP_PERR_NOT_CALIBRATING = 18, /* CALIBRATE SAMPLES without an open window */
    SP_PERR_STORE_FAILED = 19,    /* CALIBRATE: the flash store failed (detail: the sp_flash code) */
    /* model update (docs/protocol.md 3.12; details there) */
    SP_PERR_NO_STORE = 24,         /* the board has no flash store */
    SP_PERR_IMAGE_HEADER = 25,     /* magic 1, header size 2, flags/reserved 3, no sections/self-test 4 */
    SP_PERR_IMAGE_VERSION = 26,    /* image format version (detail: the supported one) */
    SP_PERR_IMAGE_KIND = 27,       /* no kernels for this kind (detail: the image's kind) */
    SP_PERR_IMAGE_ABI = 28,        /* firmware ABI differs (detail: the device's ABI version) */
    SP_PERR_IMAGE_TARGET = 29,     /* core 1 or board 2 is not this device's */
    SP_PERR_IMAGE_TOO_BIG = 30,    /* does not fit a slot 1, or the workspace 2 */
    SP_PERR_NOT_UPDATING = 31,     /* DATA or COMMIT without an open upload */
    SP_PERR_UPDATE_OFFSET = 32,    /* DATA at an unexpected offset or past payload_length */
    SP_PERR_IMAGE_INCOMPLETE = 33, /* COMMIT before payload_length bytes (the bytes missing) */
    SP_PERR_IMAGE_HASH = 34,       /* the payload's SHA-512 differs from the header's */
    SP_PERR_IMAGE_UNSIGNED = 35,   /* signed flag clear (BEGIN), or an all-zero signature (COMMIT) */
    SP_PERR_IMAGE_SIGNATURE = 36,  /* does not verify 1, no key built in 2 */
    SP_PERR_IMAGE_SECTIONS = 37,   /* a section missing, malformed or inconsistent (its index) */
    SP_PERR_IMAGE_SELFTEST = 38,   /* a self-test vector gave another pose (its index) */
    SP_PERR_UPDATE_STATE = 39      /* trial/confirm/rollback/stream state (details 1..5) */
};

/* ERROR details that are neither a size nor an sp_infer code (docs/protocol.md 3.9). */
#define SP_DETAIL_STREAM_RATE     1 /* STREAM_START rate_hz 0 or > 1000, or a motion delta above the history */
#define SP_DETAIL_STREAM_FLAGS    2 /* STREAM_START flag bits 3-7, bit 2 without bit 1, or the reserved byte not 0 */
#define SP_DETAIL_STREAM_RAW_LINK 3 /* STREAM_START raw-CAN mode on the serial link */

/* SP_PROTO_INFO_SIZE and the INFO field offsets are in the generated sp_scheme.h (host/protocol.py). */
#define SP_PROTO_POSE_SIZE         (4u + SP_PROTO_POSE_SEGMENTS * 8u) /* 188 */
#define SP_PROTO_STREAM_POSE_SIZE  (4u + SP_PROTO_POSE_SIZE)          /* 192 */
#define SP_PROTO_STREAM_STATS_SIZE 24u
#define SP_PROTO_LINK_STATS_SIZE   48u
#define SP_PROTO_ERROR_SIZE        4u

/* A decoded frame; payload points into the receiver's (or caller's) buffer. */
typedef struct {
    uint8_t version;
    uint8_t type;
    uint16_t seq;
    uint16_t length;
    const uint8_t *payload;
} sp_frame;

/* Check a raw frame (header + payload + CRC): size, CRC, length field. Returns SP_PERR_NONE and
 * fills *out, or SP_PERR_BAD_LENGTH / SP_PERR_BAD_CRC / SP_PERR_OVERRUN. The version and type are
 * not judged here (the dispatcher answers those with the frame's seq). */
int sp_frame_parse(const uint8_t *raw, size_t n, sp_frame *out);

/* Build a raw frame into out (capacity cap). Returns its size, or 0 if it does not fit or the
 * payload exceeds SP_PROTO_MAX_PAYLOAD. payload may be NULL when len == 0. */
size_t sp_frame_build(uint8_t *out, size_t cap, uint8_t type, uint16_t seq, const uint8_t *payload, size_t len);

/* Serial form: COBS(raw) + 0x00 into out. Returns the size (incl. the delimiter) or 0. */
size_t sp_frame_encode_serial(const uint8_t *raw, size_t n, uint8_t *out, size_t cap);

/* Byte-stream receiver (docs/protocol.md 2.1): one byte at a time, O(1) per byte, fixed buffer. */
typedef struct {
    uint8_t buf[SP_PROTO_MAX_ENCODED];
    size_t len;
    bool overrun;
} sp_frame_rx;

enum sp_rx_result {
    SP_RX_NONE = 0,  /* byte consumed, no complete frame yet (or an empty frame was skipped) */
    SP_RX_FRAME = 1, /* *raw / *raw_len hold one complete, decoded raw frame (valid until next call) */
    SP_RX_ERROR = 2  /* a complete frame was bad: *err holds BAD_FRAME or OVERRUN */
};

void sp_frame_rx_init(sp_frame_rx *rx);
/* Feed one byte. On SP_RX_FRAME the decoded raw frame is in rx->buf[0..*raw_len) (decoded in place);
 * call sp_frame_parse on it. */
int sp_frame_rx_byte(sp_frame_rx *rx, uint8_t b, size_t *raw_len, int *err);

/* Little-endian helpers (no alignment assumptions). */
static inline void sp_put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static inline void sp_put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}
static inline uint16_t sp_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }
static inline uint32_t sp_get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
static inline int16_t sp_get_i16(const uint8_t *p) { return (int16_t)sp_get_u16(p); }
static inline void sp_put_i16(uint8_t *p, int16_t v) { sp_put_u16(p, (uint16_t)v); }

#endif
