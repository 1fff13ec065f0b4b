/* The CALIBRATE request (docs/protocol.md 3.11): its payload checks and the CALIBRATED reply, on top
 * of sp_calib_device. The dispatcher (protocol_device.c) sends what this returns. */
#ifndef SP_CALIB_MSG_H
#define SP_CALIB_MSG_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "sp_calib_device.h"

enum sp_calib_op { SP_CALIB_OP_QUERY = 0, SP_CALIB_OP_BEGIN = 1, SP_CALIB_OP_SAMPLES = 2, SP_CALIB_OP_CLEAR = 3 };
#define SP_CALIB_FLAG_RAW_CAN   1u /* BEGIN: the window's frames are the raw-CAN stream's sets */
#define SP_CALIB_FLAG_REFERENCE 2u /* BEGIN: n_sensors N-pose segment orientations follow */
#define SP_CALIB_BEGIN_SIZE     8u
#define SP_CALIB_SAMPLES_HEADER 4u
#define SP_CALIB_SMALL_SIZE     4u  /* QUERY, CLEAR */
#define SP_CALIB_REPLY_HEADER   16u /* CALIBRATED: header, then n_sensors mounts */
/* BAD_INPUT details of CALIBRATE (checked in this order) */
#define SP_DETAIL_CALIB_OP       101 /* unknown op */
#define SP_DETAIL_CALIB_RESERVED 102 /* unknown flag bits or a reserved byte not 0 */
#define SP_DETAIL_CALIB_FRAMES \
    103                              /* BEGIN frames 0 or above SP_CALIB_MAX_WINDOW; SAMPLES count 0 or
                                        more than the window still needs */
#define SP_DETAIL_CALIB_RAW_LINK 104 /* BEGIN raw-CAN window without a running raw-CAN stream */

/* What the device answers to CALIBRATE with payload req[0..len): 0 and the CALIBRATED payload in out
 * (*out_len bytes), or the ERROR code (SP_PERR_*) with *detail. `stream` and `raw_stream`: a stream
 * (of that mode) is running; seq is the request's (a raw-CAN window answers with it at its end). */
int sp_calib_request(sp_calib *c, const uint8_t *req, size_t len, bool stream, bool raw_stream, uint16_t seq,
                     uint8_t *out, size_t *out_len, int16_t *detail);
/* The CALIBRATED payload of the current state into out; returns its size. */
size_t sp_calib_reply(const sp_calib *c, uint8_t *out);
/* The ERROR code (SP_PERR_*) of an sp_calib_add / sp_calib_clear refusal. */
uint8_t sp_calib_error_code(int rc);

#endif /* SP_CALIB_MSG_H */
