/* The calibration store: the mounting offsets kept in the CALIBRATION region of the board's flash
 * (sp_flash.h) as two copies, so that a power cut at any moment of a store leaves the old or the
 * new calibration, never a mix (docs/hub.md "Calibration store").
 *
 * Copy i lives in page i of the region. A record is
 *   magic "SPCL" (u32) | format 1 (u8) | n_sensors (u8) | flags (u8, bit 0 calibrated) | 0 (u8)
 *   | seq (u32) | frames (u16) | motion_q14 (u16) | mounts (n_sensors x 4 x i16) | CRC-16 (u16)
 * (little-endian, CRC-16/CCITT-FALSE over everything before it), padded with 0xFF to the region's
 * write_unit, then a commit unit of write_unit zero bytes written by a second, separate operation.
 * A copy counts when its magic, format, size, CRC and commit unit (all zero) are right; of two, the
 * one with the later seq (serial-number arithmetic) wins. A store writes seq + 1 into the other
 * copy's page: erase, record, commit, so the current copy is never touched. */
#ifndef SP_CALSTORE_H
#define SP_CALSTORE_H

#include <stdbool.h>
#include <stdint.h>

#include "sp_protocol.h" /* SP_PROTO_MAX_SENSORS */

#define SP_CALSTORE_MAGIC     0x4C435053u /* "SPCL" */
#define SP_CALSTORE_FORMAT    1u
#define SP_CALSTORE_MAX_UNIT  16u /* largest write_unit the store supports */
#define SP_CALSTORE_HEADER    16u
#define SP_CALSTORE_E_NOSTORE (-20) /* the board has no CALIBRATION region (or one too small) */

typedef struct {
    bool calibrated;
    uint8_t n_sensors;
    uint32_t seq;
    uint16_t frames;
    uint16_t motion_q14;
    int16_t mounts[SP_PROTO_MAX_SENSORS][4];
} sp_cal_record;

/* Whether the board has a usable CALIBRATION region. */
bool sp_calstore_available(void);
/* The newest valid record into *out: 1 found, 0 none, < 0 an sp_flash error. */
int sp_calstore_load(sp_cal_record *out);
/* Store rec with seq = (newest seq) + 1 (rec->seq is set). 0 or an sp_flash / SP_CALSTORE error. */
int sp_calstore_save(sp_cal_record *rec);

#endif /* SP_CALSTORE_H */
