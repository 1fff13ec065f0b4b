/* SLCAN (LAWICEL) serial-line CAN, device side (docs/protocol.md 5.2): the device acts as its own
 * USB-CAN adapter. ASCII command lines ending in CR; fixed line buffer; O(1) work per byte. */
#ifndef SP_SLCAN_H
#define SP_SLCAN_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "sp_isotp.h"

#define SP_SLCAN_LINE_MAX       31u /* longest valid line: "T" + 8 + 1 + 16 = 26 characters */
#define SP_SLCAN_REPLY_MAX      8u
#define SP_SLCAN_FRAME_TEXT_MAX 23u /* "tIIILDDDDDDDDDDDDDDDD\r" + NUL */

typedef struct {
    char line[SP_SLCAN_LINE_MAX + 1];
    size_t len;
    bool overlong;
    bool open;
    uint8_t bitrate; /* S0..S8 code; 8 = 1 Mbit/s */
    uint32_t errors;
} sp_slcan;

/* Flags returned by sp_slcan_byte. */
#define SP_SLCAN_FRAME 1u /* *frame holds a received standard data frame */
#define SP_SLCAN_REPLY 2u /* reply[0..*reply_len) must be written back on the line */
#define SP_SLCAN_VALID 4u /* a complete, valid command line was processed (link auto-detection) */
#define SP_SLCAN_ERROR 8u /* the line was invalid (reply is BEL) */

void sp_slcan_init(sp_slcan *s);
/* Forget a partial line (a reconnect; a 0x00 byte does the same). */
void sp_slcan_discard_line(sp_slcan *s);
unsigned sp_slcan_byte(sp_slcan *s, uint8_t b, sp_can_frame *frame, char reply[SP_SLCAN_REPLY_MAX], size_t *reply_len);
/* Encode a standard frame as "tIIILDD..\r" (no NUL written). Returns the length, 0 if cap too small. */
size_t sp_slcan_encode(const sp_can_frame *frame, char *out, size_t cap);

#endif
