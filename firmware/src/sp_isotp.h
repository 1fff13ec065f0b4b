/* ISO-TP (ISO 15765-2) normal addressing, 11-bit IDs, classic CAN (docs/protocol.md 5.1).
 * One receive and one transmit channel, fixed buffers, bounded work per call.
 *
 * One transmit buffer: a reply still on its way (waiting for the host's flow control, or paced by
 * STmin) would be cut short by the next one. So a first frame that arrives while the channel is
 * sending gets its flow control only once the transmission has ended (rx_fc_pending): the request
 * cannot complete before its predecessor's reply is out, and a host with several requests in
 * flight (stream --window N) gets every reply, in order. The host waits for that flow control
 * under its own N_Bs; ours ends a transmission within N_Bs too, so the wait is bounded. */
#ifndef SP_ISOTP_H
#define SP_ISOTP_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "sp_protocol.h"

#define SP_ISOTP_MAX_MESSAGE SP_PROTO_MAX_RAW /* 520: larger first frames get FC overflow */
#define SP_ISOTP_TIMEOUT_MS  1000u            /* N_Cr (receive) and N_Bs (wait for flow control) */

typedef struct {
    uint16_t id;
    uint8_t dlc;
    uint8_t data[8];
} sp_can_frame;

typedef void (*sp_can_send_fn)(void *ctx, const sp_can_frame *frame);

enum sp_isotp_rx_result {
    SP_ISOTP_NONE = 0,     /* frame consumed (or ignored) */
    SP_ISOTP_MESSAGE = 1,  /* a complete message is in rx_buf[0..rx_len) */
    SP_ISOTP_OVERSIZE = 2, /* a first frame announced more than SP_ISOTP_MAX_MESSAGE: FC overflow sent */
    SP_ISOTP_ERROR = 3     /* protocol violation (bad PCI, wrong sequence number): reception aborted */
};

typedef struct {
    uint16_t rx_id; /* frames we receive (host -> device) */
    uint16_t tx_id; /* frames we send (device -> host) */
    sp_can_send_fn send;
    void *send_ctx;
    /* receive */
    uint8_t rx_buf[SP_ISOTP_MAX_MESSAGE];
    size_t rx_len;
    size_t rx_expected;
    uint8_t rx_sn;
    bool rx_active;
    bool rx_fc_pending; /* the first frame came while sending: its flow control waits for TX_IDLE */
    uint32_t rx_deadline;
    /* transmit */
    uint8_t tx_buf[SP_ISOTP_MAX_MESSAGE];
    size_t tx_len;
    size_t tx_off;
    uint8_t tx_sn;
    uint8_t tx_state; /* 0 idle, 1 waiting for flow control, 2 sending consecutive frames */
    uint8_t tx_bs;
    uint8_t tx_block_count;
    uint32_t tx_stmin_ms;
    uint32_t tx_next_ms;
    uint32_t tx_deadline;
    /* counters */
    uint32_t errors;
    uint32_t timeouts;
} sp_isotp;

void sp_isotp_init(sp_isotp *tp, uint16_t rx_id, uint16_t tx_id, sp_can_send_fn send, void *ctx);
/* Give the channel a received CAN frame whose id == rx_id. */
int sp_isotp_on_frame(sp_isotp *tp, const sp_can_frame *frame, uint32_t now_ms);
/* Start sending a message (aborts one in progress). Returns 0, or -1 when it is too long. */
int sp_isotp_send(sp_isotp *tp, const uint8_t *msg, size_t len, uint32_t now_ms);
/* Timeouts and pending consecutive frames (sends at most one block per call). */
void sp_isotp_poll(sp_isotp *tp, uint32_t now_ms);
bool sp_isotp_tx_busy(const sp_isotp *tp);
/* Milliseconds from now until the channel's next timer (STmin of the next consecutive frame, N_Bs,
 * N_Cr), at most max_ms; 0 when one is due. */
uint32_t sp_isotp_idle_ms(const sp_isotp *tp, uint32_t now_ms, uint32_t max_ms);

#endif
