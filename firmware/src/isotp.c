/* ISO-TP single/first/consecutive/flow-control frames, with timeouts and oversize rejection. */
#include "sp_isotp.h"

#include <string.h>

#define PCI_SF      0x0u
#define PCI_FF      0x1u
#define PCI_CF      0x2u
#define PCI_FC      0x3u
#define FC_CTS      0x0u
#define FC_WAIT     0x1u
#define FC_OVERFLOW 0x2u
#define TX_IDLE     0u
#define TX_WAIT_FC  1u
#define TX_SENDING  2u

static bool time_reached(uint32_t now, uint32_t when) { return (int32_t)(now - when) >= 0; }

void sp_isotp_init(sp_isotp *tp, uint16_t rx_id, uint16_t tx_id, sp_can_send_fn send, void *ctx)
{
    memset(tp, 0, sizeof *tp);
    tp->rx_id = rx_id;
    tp->tx_id = tx_id;
    tp->send = send;
    tp->send_ctx = ctx;
}

static void send_frame(sp_isotp *tp, const uint8_t *data, uint8_t dlc)
{
    sp_can_frame f;
    f.id = tp->tx_id;
    f.dlc = dlc;
    memset(f.data, 0, sizeof f.data);
    memcpy(f.data, data, dlc);
    tp->send(tp->send_ctx, &f);
}

static void send_fc(sp_isotp *tp, uint8_t status)
{
    uint8_t d[3] = {(uint8_t)((PCI_FC << 4) | status), 0, 0}; /* BS = 0, STmin = 0 */
    send_frame(tp, d, 3);
}

static uint32_t stmin_to_ms(uint8_t st)
{
    if (st <= 0x7F) {
        return st;
    }
    if (st >= 0xF1 && st <= 0xF9) {
        return 1; /* 100..900 us, rounded up */
    }
    return 127; /* reserved values: the longest */
}

static void handle_fc(sp_isotp *tp, const sp_can_frame *f, uint32_t now)
{
    if (tp->tx_state != TX_WAIT_FC || f->dlc < 3) {
        return; /* unexpected flow control: ignored */
    }
    uint8_t status = f->data[0] & 0x0Fu;
    if (status == FC_CTS) {
        tp->tx_bs = f->data[1];
        tp->tx_block_count = 0;
        tp->tx_stmin_ms = stmin_to_ms(f->data[2]);
        tp->tx_state = TX_SENDING;
        tp->tx_next_ms = now;
        sp_isotp_poll(tp, now);
    } else if (status == FC_WAIT) {
        tp->tx_deadline = now + SP_ISOTP_TIMEOUT_MS;
    } else {
        tp->tx_state = TX_IDLE; /* overflow or invalid: abort */
        tp->errors++;
    }
}

int sp_isotp_on_frame(sp_isotp *tp, const sp_can_frame *f, uint32_t now)
{
    if (f->dlc < 1 || f->dlc > 8) {
        tp->errors++;
        return SP_ISOTP_ERROR;
    }
    uint8_t type = (uint8_t)(f->data[0] >> 4);
    switch (type) {
    case PCI_SF: {
        uint8_t len = f->data[0] & 0x0Fu;
        if (len == 0 || len > 7 || len > f->dlc - 1) {
            tp->errors++;
            return SP_ISOTP_ERROR;
        }
        tp->rx_active = false;
        memcpy(tp->rx_buf, f->data + 1, len);
        tp->rx_len = len;
        return SP_ISOTP_MESSAGE;
    }
    case PCI_FF: {
        if (f->dlc < 8) {
            tp->errors++;
            return SP_ISOTP_ERROR;
        }
        size_t len = ((size_t)(f->data[0] & 0x0Fu) << 8) | f->data[1];
        tp->rx_active = false;
        tp->rx_fc_pending = false;
        if (len < 8) {
            tp->errors++;
            return SP_ISOTP_ERROR;
        }
        if (len > SP_ISOTP_MAX_MESSAGE) {
            send_fc(tp, FC_OVERFLOW);
            tp->errors++;
            return SP_ISOTP_OVERSIZE;
        }
        memcpy(tp->rx_buf, f->data + 2, 6);
        tp->rx_len = 6;
        tp->rx_expected = len;
        tp->rx_sn = 1;
        tp->rx_active = true;
        tp->rx_deadline = now + SP_ISOTP_TIMEOUT_MS;
        tp->rx_fc_pending = tp->tx_state != TX_IDLE; /* a reply is on its way: see sp_isotp.h */
        if (!tp->rx_fc_pending) {
            send_fc(tp, FC_CTS);
        }
        return SP_ISOTP_NONE;
    }
    case PCI_CF: {
        if (!tp->rx_active || tp->rx_fc_pending) {
            return SP_ISOTP_NONE; /* stray (or before our flow control): ignored, as ISO 15765-2 says */
        }
        if ((f->data[0] & 0x0Fu) != tp->rx_sn) {
            tp->rx_active = false;
            tp->errors++;
            return SP_ISOTP_ERROR;
        }
        size_t take = tp->rx_expected - tp->rx_len;
        if (take > 7) {
            take = 7;
        }
        if (take > (size_t)(f->dlc - 1)) {
            tp->rx_active = false;
            tp->errors++;
            return SP_ISOTP_ERROR;
        }
        memcpy(tp->rx_buf + tp->rx_len, f->data + 1, take);
        tp->rx_len += take;
        tp->rx_sn = (uint8_t)((tp->rx_sn + 1u) & 0x0Fu);
        tp->rx_deadline = now + SP_ISOTP_TIMEOUT_MS;
        if (tp->rx_len == tp->rx_expected) {
            tp->rx_active = false;
            return SP_ISOTP_MESSAGE;
        }
        return SP_ISOTP_NONE;
    }
    case PCI_FC: handle_fc(tp, f, now); return SP_ISOTP_NONE;
    default: tp->errors++; return SP_ISOTP_ERROR;
    }
}

int sp_isotp_send(sp_isotp *tp, const uint8_t *msg, size_t len, uint32_t now)
{
    if (len == 0 || len > SP_ISOTP_MAX_MESSAGE) {
        return -1;
    }
    tp->tx_state = TX_IDLE;
    if (len <= 7) {
        uint8_t d[8];
        d[0] = (uint8_t)len;
        memcpy(d + 1, msg, len);
        send_frame(tp, d, (uint8_t)(len + 1));
        return 0;
    }
    memcpy(tp->tx_buf, msg, len);
    tp->tx_len = len;
    uint8_t d[8];
    d[0] = (uint8_t)((PCI_FF << 4) | ((len >> 8) & 0x0Fu));
    d[1] = (uint8_t)len;
    memcpy(d + 2, msg, 6);
    send_frame(tp, d, 8);
    tp->tx_off = 6;
    tp->tx_sn = 1;
    tp->tx_state = TX_WAIT_FC;
    tp->tx_deadline = now + SP_ISOTP_TIMEOUT_MS;
    return 0;
}

/* The flow control of a first frame that came while sending, once the transmission has ended; the
 * reception's N_Cr starts then. */
static void release_fc(sp_isotp *tp, uint32_t now)
{
    if (tp->rx_active && tp->rx_fc_pending && tp->tx_state == TX_IDLE) {
        tp->rx_fc_pending = false;
        tp->rx_deadline = now + SP_ISOTP_TIMEOUT_MS;
        send_fc(tp, FC_CTS);
    }
}

/* The consecutive frames that are due. Bounded: at most one CAN frame when STmin > 0, else up to
 * one block (or the rest). */
static void send_due(sp_isotp *tp, uint32_t now)
{
    for (size_t guard = 0; guard < SP_ISOTP_MAX_MESSAGE / 7u + 1u; guard++) {
        if (tp->tx_state != TX_SENDING || !time_reached(now, tp->tx_next_ms)) {
            return;
        }
        size_t n = tp->tx_len - tp->tx_off;
        if (n > 7) {
            n = 7;
        }
        uint8_t d[8];
        d[0] = (uint8_t)((PCI_CF << 4) | tp->tx_sn);
        memcpy(d + 1, tp->tx_buf + tp->tx_off, n);
        send_frame(tp, d, (uint8_t)(n + 1));
        tp->tx_off += n;
        tp->tx_sn = (uint8_t)((tp->tx_sn + 1u) & 0x0Fu);
        if (tp->tx_off >= tp->tx_len) {
            tp->tx_state = TX_IDLE;
            return;
        }
        if (tp->tx_bs != 0 && ++tp->tx_block_count >= tp->tx_bs) {
            tp->tx_state = TX_WAIT_FC;
            tp->tx_deadline = now + SP_ISOTP_TIMEOUT_MS;
            return;
        }
        if (tp->tx_stmin_ms > 0) {
            tp->tx_next_ms = now + tp->tx_stmin_ms;
            return;
        }
    }
}

void sp_isotp_poll(sp_isotp *tp, uint32_t now)
{
    /* N_Cr runs from our flow control: not while it waits for the transmission (release_fc) */
    if (tp->rx_active && !tp->rx_fc_pending && time_reached(now, tp->rx_deadline)) {
        tp->rx_active = false;
        tp->timeouts++;
    }
    if (tp->tx_state == TX_WAIT_FC && time_reached(now, tp->tx_deadline)) {
        tp->tx_state = TX_IDLE;
        tp->timeouts++;
    }
    send_due(tp, now);
    release_fc(tp, now);
}

bool sp_isotp_tx_busy(const sp_isotp *tp) { return tp->tx_state != TX_IDLE; }

static uint32_t until(uint32_t now, uint32_t when, uint32_t wait)
{
    int32_t left = (int32_t)(when - now);
    if (left <= 0) {
        return 0;
    }
    return (uint32_t)left < wait ? (uint32_t)left : wait;
}

uint32_t sp_isotp_idle_ms(const sp_isotp *tp, uint32_t now, uint32_t max_ms)
{
    uint32_t wait = max_ms;
    if (tp->rx_active && tp->rx_fc_pending && tp->tx_state == TX_IDLE) {
        return 0; /* a held-back flow control can go */
    }
    if (tp->rx_active && !tp->rx_fc_pending) {
        wait = until(now, tp->rx_deadline, wait);
    }
    if (tp->tx_state == TX_WAIT_FC) {
        wait = until(now, tp->tx_deadline, wait);
    } else if (tp->tx_state == TX_SENDING) {
        wait = until(now, tp->tx_next_ms, wait);
    }
    return wait;
}
