/* The in-process device's entry points (firmware/app/inproc/inproc.c; ctypes in
 * host/transports/inproc.py). The caller owns the sp_inproc memory: sp_inproc_size() bytes,
 * 8-byte aligned. */
#ifndef SP_INPROC_H
#define SP_INPROC_H

#include <stddef.h>
#include <stdint.h>

size_t sp_inproc_size(void);
/* link: 0 auto, 1 serial (COBS), 2 CAN (SLCAN + ISO-TP); ids as sp_device_config. 0 or -1. */
int sp_inproc_reset(void *mem, int link, unsigned rx_id, unsigned tx_id, uint32_t now_ms);
void sp_inproc_feed(void *mem, const uint8_t *data, size_t n, uint32_t now_ms);
void sp_inproc_poll(void *mem, uint32_t now_ms);
size_t sp_inproc_drain(void *mem, uint8_t *out, size_t cap);
uint32_t sp_inproc_lost(const void *mem);

#endif
