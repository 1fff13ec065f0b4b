/* The host end of the device fuzzer's link (host_peer.c): what the device wrote, decoded and
 * checked as a host would, for fuzz_device.c to compare with its own reference inference. */
#ifndef SP_FUZZ_HOST_PEER_H
#define SP_FUZZ_HOST_PEER_H

#include <stddef.h>
#include <stdint.h>

#include "sp_protocol_device.h"

/* Trap on a violated invariant (libFuzzer reports the input). */
#define CHECK(c)              \
    do {                      \
        if (!(c)) {           \
            __builtin_trap(); \
        }                     \
    } while (0)

#define PEER_PENDING_MAX     160
#define FUZZ_SLOT_TABLE_SIZE 132u /* SLOT_TABLE: 12-byte header, 3 entries of 40 (docs/protocol.md 3.12) */

typedef struct {
    sp_frame_rx rx;     /* serial: the host's frame receiver */
    unsigned n_replies; /* well-formed frames received since the harness last cleared it */
    sp_frame reply;     /* the last one (payload in reply_payload) */
    uint8_t reply_payload[SP_PROTO_MAX_PAYLOAD];
    sp_isotp tp;                            /* CAN: rx device -> host (0x6A8), tx host -> device (0x6A0) */
    sp_can_frame pending[PEER_PENDING_MAX]; /* host -> device frames not yet on the line */
    size_t n_pending;
    int16_t raw_out[SP_NUM_SEGMENTS][4]; /* raw CAN streaming: the segment frames seen */
    uint32_t raw_out_mask;
    unsigned raw_status, raw_rejects;
    int16_t raw_reject_code;
} host_peer;

extern host_peer peer;

/* Forget everything (a new session). */
void peer_reset(void);
/* The device wrote `data` on a link of kind `link` (enum sp_link_mode) at `now_ms`. */
void peer_device_wrote(uint8_t link, const uint8_t *data, size_t n, uint32_t now_ms);
/* Queue a frame towards the device (peer.tp's send callback; the harness's raw frames too). */
void peer_can_send(void *ctx, const sp_can_frame *f);

#endif /* SP_FUZZ_HOST_PEER_H */
