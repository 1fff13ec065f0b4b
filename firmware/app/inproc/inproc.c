/* The device on in-memory buffers, for the host tool's in-process transport (inproc:// URLs).
 *
 * One sp_inproc holds a whole device (sp_device: receiver, dispatcher, ISO-TP, SLCAN, workspace)
 * and the bytes it has written but the host has not yet drained. The caller owns the memory
 * (sp_inproc_size() bytes, 8-byte aligned; no allocation here), so one process may run several
 * independent devices. The host feeds the bytes it would write to a serial line, the device
 * answers synchronously into the output buffer, and the host drains them:
 *
 *   sp_inproc_reset(mem, link, rx_id, tx_id, now_ms)  -> 0, or -1 for a bad link mode / CAN ids
 *   sp_inproc_feed(mem, data, n, now_ms)              one call per write, any split
 *   sp_inproc_poll(mem, now_ms)                       advance the device clock (ISO-TP timers)
 *   sp_inproc_drain(mem, out, cap)                    -> bytes copied (oldest first)
 *   sp_inproc_lost(mem)                               -> bytes dropped because the buffer was full
 *
 * Time is the host's: every call takes the current millisecond count, as the board's main loop
 * passes tick_ms() to sp_device_poll. Inference cycles come from the host port's microsecond
 * counter (sp_port_cycles), so INFO reports cycle unit "us" as the host binary does. */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "sp_inproc.h"
#include "sp_port.h"
#include "sp_protocol_device.h"

/* Room for the largest burst one feed can produce: a raw-mode pose is 25 SLCAN lines of at most
 * 22 characters, an ISO-TP POSE 29 lines; a COBS frame is at most 524 bytes. 64 KiB holds far more
 * than any single call emits, so a host that drains after each call never loses a byte. */
#define SP_INPROC_OUT_CAP 65536u

typedef struct {
    sp_device dev;
    uint8_t out[SP_INPROC_OUT_CAP];
    size_t out_len;
    uint32_t lost;
} sp_inproc;

static void inproc_write(void *ctx, const uint8_t *data, size_t n)
{
    sp_inproc *p = (sp_inproc *)ctx;
    size_t room = SP_INPROC_OUT_CAP - p->out_len;
    size_t take = n < room ? n : room;
    memcpy(p->out + p->out_len, data, take);
    p->out_len += take;
    p->lost += (uint32_t)(n - take);
}

size_t sp_inproc_size(void) { return sizeof(sp_inproc); }

int sp_inproc_reset(void *mem, int link, unsigned rx_id, unsigned tx_id, uint32_t now_ms)
{
    sp_inproc *p = (sp_inproc *)mem;
    if (p == NULL || link < SP_LINK_AUTO || link > SP_LINK_CAN || rx_id > 0x7FFu || tx_id > 0x7FFu || rx_id == tx_id) {
        return -1;
    }
    const sp_device_config cfg = {"host-inproc", SP_CYCLES_US, 0u, (uint8_t)link, (uint16_t)rx_id, (uint16_t)tx_id};
    memset(p, 0, sizeof *p);
    sp_port_init();
    sp_device_init(&p->dev, &cfg, inproc_write, p, sp_port_cycles);
    sp_device_poll(&p->dev, now_ms);
    return 0;
}

void sp_inproc_feed(void *mem, const uint8_t *data, size_t n, uint32_t now_ms)
{
    sp_inproc *p = (sp_inproc *)mem;
    sp_device_poll(&p->dev, now_ms);
    sp_device_feed(&p->dev, data, n);
}

void sp_inproc_poll(void *mem, uint32_t now_ms) { sp_device_poll(&((sp_inproc *)mem)->dev, now_ms); }

size_t sp_inproc_drain(void *mem, uint8_t *out, size_t cap)
{
    sp_inproc *p = (sp_inproc *)mem;
    size_t n = p->out_len < cap ? p->out_len : cap;
    memcpy(out, p->out, n);
    memmove(p->out, p->out + n, p->out_len - n);
    p->out_len -= n;
    return n;
}

uint32_t sp_inproc_lost(const void *mem) { return ((const sp_inproc *)mem)->lost; }
