/* The device application: the protocol loop (docs/protocol.md) on any board. The board's port opens
 * the link (sp_port_link_open: a board's UART with the link kind detected automatically, COBS frames
 * or SLCAN lines, docs/protocol.md 5.2; on host the flags of ports/host/port_link.c) and waits while
 * idle; the board's name and clock come from its board.mk (sp_port.h). */
#include <stdint.h>
#include <string.h>

#include "sp_port.h"
#include "sp_protocol_device.h"
#include "sp_update.h"

/* sp_port_link.kind carries enum sp_link_mode's values */
typedef char
    sp_link_kinds_agree[((int)SP_PORT_LINK_AUTO == (int)SP_LINK_AUTO &&
                         (int)SP_PORT_LINK_SERIAL == (int)SP_LINK_SERIAL && (int)SP_PORT_LINK_CAN == (int)SP_LINK_CAN)
                            ? 1
                            : -1];

static sp_device dev;
/* Longest wait for input when no protocol timer is due: the host port checks its parent and link
 * this often. A board whose wait has a periodic wake-up of its own may set SP_PORT_WAIT_NO_DEADLINE
 * (ports/stm32f405/board.mk, which says why). */
#ifndef SP_BOARD_IDLE_MAX_MS
#define SP_BOARD_IDLE_MAX_MS 20u
#endif

static void write_link(void *ctx, const uint8_t *data, size_t n)
{
    (void)ctx;
    sp_port_write(data, (int)n);
}

/* Milliseconds from the cycle counter, wrap-safe (accumulates deltas). */
static uint32_t last_cycles;
static uint32_t carry_cycles;
static uint32_t now_ms;

static uint32_t tick_ms(void)
{
    uint32_t c = sp_port_cycles();
    uint32_t d = c - last_cycles;
    last_cycles = c;
    carry_cycles += d;
    now_ms += carry_cycles / SP_PORT_CYCLES_PER_MS;
    carry_cycles %= SP_PORT_CYCLES_PER_MS;
    return now_ms;
}

int main(int argc, char **argv)
{
    sp_port_link link = {SP_PORT_LINK_AUTO, SP_CAN_DEFAULT_RX_ID, SP_CAN_DEFAULT_TX_ID};
    int r = sp_port_link_open(argc, argv, &link);
    if (r != SP_PORT_RUN) {
        return r;
    }
    const sp_device_config cfg = {SP_BOARD_NAME,   SP_BOARD_CYCLES_US ? SP_CYCLES_US : SP_CYCLES_CPU,
                                  SP_BOARD_CPU_HZ, link.kind,
                                  link.can_rx_id,  link.can_tx_id};
    sp_port_init();
    sp_update_boot(); /* the boot state picks the model (a trial found here falls back) before the dispatcher starts */
    last_cycles = sp_port_cycles();
    sp_device_init(&dev, &cfg, write_link, NULL, sp_port_cycles);
    static uint8_t buf[256];
    for (;;) {
        int n = sp_port_read(buf, (int)sizeof buf);
        if (n > 0) {
            sp_device_poll(&dev, tick_ms());
            sp_device_feed(&dev, buf, (size_t)n);
            continue;
        }
        sp_device_poll(&dev, tick_ms());
        r = sp_port_link_idle(sp_isotp_tx_busy(&dev.isotp));
        if (r == SP_PORT_LINK_NEW) {
            sp_device_link_new(&dev); /* drop the old client's partial input; auto decides anew */
        } else if (r != SP_PORT_RUN) {
            return r;
        } else {
            /* sleep until input or the next protocol timer, SP_BOARD_IDLE_MAX_MS at most */
            (void)sp_port_wait_input(sp_device_idle_ms(&dev, SP_BOARD_IDLE_MAX_MS));
        }
    }
}
