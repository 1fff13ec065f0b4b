/* libFuzzer harness for the protocol's input side: the COBS frame receiver + frame parser, the
 * SLCAN line parser and the ISO-TP receiver, all fed the same arbitrary bytes. Built through the
 * firmware Makefile (fuzz/frame/app.mk) and run for a bounded time by bench/fuzz_protocol.sh. */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "sp_isotp.h"
#include "sp_protocol.h"
#include "sp_slcan.h"

static sp_frame_rx rx;
static sp_slcan sl;
static sp_isotp tp;
static size_t sent;

static void on_send(void *ctx, const sp_can_frame *f)
{
    (void)ctx;
    if (f->dlc > 8) {
        __builtin_trap();
    }
    sent++;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    sp_frame_rx_init(&rx);
    sp_slcan_init(&sl);
    sp_isotp_init(&tp, 0x6A0, 0x6A8, on_send, NULL);
    uint32_t now = 0;
    for (size_t i = 0; i < size; i++) {
        size_t raw_len = 0;
        int err = 0;
        if (sp_frame_rx_byte(&rx, data[i], &raw_len, &err) == SP_RX_FRAME) {
            sp_frame f;
            if (raw_len > SP_PROTO_MAX_ENCODED) {
                __builtin_trap();
            }
            if (sp_frame_parse(rx.buf, raw_len, &f) == SP_PERR_NONE &&
                (size_t)f.length + SP_PROTO_HEADER_SIZE + SP_PROTO_CRC_SIZE != raw_len) {
                __builtin_trap();
            }
        }
        sp_can_frame cf;
        char reply[SP_SLCAN_REPLY_MAX];
        size_t rl = 0;
        unsigned r = sp_slcan_byte(&sl, data[i], &cf, reply, &rl);
        if (rl > SP_SLCAN_REPLY_MAX) {
            __builtin_trap();
        }
        if (r & SP_SLCAN_FRAME) {
            cf.id = 0x6A0;
            if (sp_isotp_on_frame(&tp, &cf, now) == SP_ISOTP_MESSAGE && tp.rx_len > SP_ISOTP_MAX_MESSAGE) {
                __builtin_trap();
            }
        }
    }
    /* ISO-TP directly: the input as a sequence of 9-byte records (dlc, data[8]) with time steps. */
    sp_isotp_init(&tp, 0x6A0, 0x6A8, on_send, NULL);
    if (size > 0 && (data[0] & 1u)) {
        uint8_t msg[SP_ISOTP_MAX_MESSAGE];
        memset(msg, 0xA5, sizeof msg);
        (void)sp_isotp_send(&tp, msg, (size_t)(data[0] * 3u) % (SP_ISOTP_MAX_MESSAGE + 1u), now);
    }
    for (size_t i = 0; i + 9 <= size; i += 9) {
        sp_can_frame f;
        f.id = 0x6A0;
        f.dlc = data[i] % 10u;
        memcpy(f.data, data + i + 1, 8);
        now += (uint32_t)(data[i] >> 4) * 100u;
        sp_isotp_poll(&tp, now);
        if (sp_isotp_on_frame(&tp, &f, now) == SP_ISOTP_MESSAGE && tp.rx_len > SP_ISOTP_MAX_MESSAGE) {
            __builtin_trap();
        }
    }
    return 0;
}
