/* The device side of the protocol: one object that takes the bytes arriving on the link, answers
 * every message (docs/protocol.md section 3) and calls sp_infer. Shared by every port and link:
 * serial (COBS frames), CAN over SLCAN with ISO-TP, and an automatic mode that serves both.
 * No allocation: the caller provides the sp_device (allocate it statically). */
#ifndef SP_PROTOCOL_DEVICE_H
#define SP_PROTOCOL_DEVICE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "sp_calib_device.h"
#include "sp_history.h"
#include "sp_infer.h"
#include "sp_isotp.h"
#include "sp_protocol.h"
#include "sp_slcan.h"
#include "sp_smooth.h"

#define SP_FIRMWARE_VERSION  "0.1.0"
#define SP_CAN_DEFAULT_RX_ID 0x6A0u /* host -> device */
#define SP_CAN_DEFAULT_TX_ID 0x6A8u /* device -> host */
#define SP_CAN_RAW_IN_BASE   0x100u
#define SP_CAN_RAW_OUT_BASE  0x120u
#define SP_CAN_RAW_STATUS_ID 0x140u
#define SP_CAN_RAW_ERROR_ID  0x141u
/* 0x141's code when a set was incomplete (the last sensor's frame came before the others) */
#define SP_CAN_RAW_INCOMPLETE (-100)

enum sp_link_mode { SP_LINK_AUTO = 0, SP_LINK_SERIAL = 1, SP_LINK_CAN = 2 };
enum sp_cycle_unit { SP_CYCLES_CPU = 0, SP_CYCLES_US = 1, SP_CYCLES_INSTRUCTIONS = 2 };

/* Link counters reported by STATS (order = docs/protocol.md 3.8). */
enum sp_link_counter {
    SP_CNT_FRAMES_OK,
    SP_CNT_CRC_ERRORS,
    SP_CNT_BAD_FRAMES,
    SP_CNT_BAD_LENGTH,
    SP_CNT_UNKNOWN_TYPE,
    SP_CNT_OVERRUNS,
    SP_CNT_WRONG_VERSION,
    SP_CNT_BAD_INPUT,
    SP_CNT_INFERENCES,
    SP_CNT_RESETS,
    SP_CNT_ISOTP_ERRORS,
    SP_CNT_SLCAN_ERRORS,
    SP_CNT_COUNT
};

typedef void (*sp_link_write_fn)(void *ctx, const uint8_t *data, size_t n);
typedef uint32_t (*sp_cycles_fn)(void);

typedef struct {
    const char *build_target; /* "host", "mps2-an386" */
    uint8_t cycle_unit;       /* enum sp_cycle_unit of sp_port_cycles */
    uint32_t cpu_hz;          /* clock of the cycle counter when cycle_unit == SP_CYCLES_CPU */
    uint8_t link;             /* enum sp_link_mode */
    uint16_t can_rx_id;       /* ISO-TP id the device receives on */
    uint16_t can_tx_id;       /* ISO-TP id the device sends on */
} sp_device_config;

typedef struct {
    bool running;
    bool raw_can;
    bool have_index;
    uint16_t rate_hz;
    uint32_t last_index;
    uint32_t received, answered, dropped, out_of_order, bad_input;
    uint32_t raw_mask;
    uint32_t raw_sets;
    bool motion;           /* the model has motion features: frames read and feed sp_device.hist */
    bool smooth;           /* STREAM_START flag bit 1: answers pass through sp_device.smooth */
    uint8_t smooth_stages; /* 2 with flag bit 2 (a second filter in series), else 1 */
} sp_stream_state;

typedef struct sp_device {
    sp_device_config cfg;
    uint8_t active;        /* the link in use: SP_LINK_AUTO until the first valid message */
    bool auto_dirty;       /* automatic link: a binary line since the last 0x00 / valid line */
    bool auto_line_binary; /* automatic link: the current line has a non-printable byte */
    bool auto_cobs_seen;   /* automatic link in SLCAN use: a 0x00 since the last valid line */
    sp_link_write_fn write;
    void *write_ctx;
    sp_cycles_fn cycles;
    uint32_t now_ms;
    sp_frame_rx rx;
    sp_slcan slcan;
    sp_isotp isotp;
    sp_stream_state stream;
    uint32_t counters[SP_CNT_COUNT];
    uint32_t resets;
    uint8_t payload[SP_PROTO_MAX_PAYLOAD];
    uint8_t tx_raw[SP_PROTO_MAX_RAW];
    uint8_t tx_enc[SP_PROTO_MAX_ENCODED + 1];
    int16_t sensors[SP_PROTO_MAX_SENSORS][4];
    int16_t pose[SP_NUM_SEGMENTS][4];
    sp_workspace ws;
    sp_calib calib;   /* N-pose mounting offsets (sp_calib_device.h) */
    sp_history hist;  /* the stream's last frames, for a model with motion features (stream.motion) */
    sp_smooth smooth; /* the stream's output smoother (stream.smooth) */
} sp_device;

void sp_device_init(sp_device *dev, const sp_device_config *cfg, sp_link_write_fn write, void *write_ctx,
                    sp_cycles_fn cycles);
/* Bytes that arrived on the link, in order; any content, any split. */
void sp_device_feed(sp_device *dev, const uint8_t *data, size_t n);
/* A new peer on the link (a reconnect): drop partial input; the automatic link decides anew. */
void sp_device_link_new(sp_device *dev);
/* Advance time (milliseconds, wrapping) for ISO-TP timeouts and pending consecutive frames. */
void sp_device_poll(sp_device *dev, uint32_t now_ms);
/* Milliseconds until the device's next timer as of its last poll (at most max_ms): how long the
 * loop may wait for input (sp_port_wait_input). */
uint32_t sp_device_idle_ms(const sp_device *dev, uint32_t max_ms);
/* The raw-frame handler (used by feed for both links; exposed for tests and the fuzz harness).
 * can != 0 answers over ISO-TP, else as a COBS frame. */
void sp_device_handle_raw(sp_device *dev, const uint8_t *raw, size_t n, int can);

#endif
