/* N-pose calibration on the device (docs/hub.md "Calibration", golden model codegen/golden_calib.py,
 * bit for bit): a window of raw sensor readings taken while the wearer stands still in the N-pose
 * gives each sensor's mounting offset q_mount = canonical(normalize(r* (x) mean)), stored through
 * sp_calstore; once calibrated, every inference input is a raw reading and becomes
 * q_segment = q_sensor (x) q_mount* before the learner. Integers only; no allocation. */
#ifndef SP_CALIB_DEVICE_H
#define SP_CALIB_DEVICE_H

#include <stdbool.h>
#include <stdint.h>

#include "sp_calstore.h"

#define SP_CALIB_MAX_WINDOW 32768u /* frames: the int32 sums stay below 2^31 */

/* sp_calib_add results (>= 0) and refusals (< 0, with *detail) */
#define SP_CALIB_MORE        0    /* the window needs more frames */
#define SP_CALIB_DONE        1    /* calibrated (and stored, when the board has a store) */
#define SP_CALIB_E_MISSING   (-1) /* a sensor is missing (NaN-like reading); detail = its index */
#define SP_CALIB_E_INPUT     (-2) /* a reading failed the input checks; detail = the sp_infer code */
#define SP_CALIB_E_NOT_STILL (-3) /* the window moved; detail = its largest sin(theta/2), Q14 */
#define SP_CALIB_E_STORE     (-4) /* the store failed; detail = the sp_flash code */
#define SP_CALIB_E_IDLE      (-5) /* no window is open */

typedef struct {
    bool calibrated; /* mounts are valid and applied to every input */
    bool persistent; /* the mounts in use are the stored record */
    bool collecting; /* a window is open */
    bool raw_can;    /* the open window takes raw-CAN sets */
    uint8_t n_sensors;
    uint16_t want, got;         /* frames of the open window */
    uint16_t max_motion_q14;    /* its stillness limit */
    uint16_t window_motion_q14; /* the open (or last) window's largest sin(theta/2) so far, Q14 */
    uint16_t motion_q14;        /* that of the calibration in use */
    uint16_t frames;            /* frames of the calibration in use */
    uint16_t req_seq;           /* raw-CAN window: the seq of the CALIBRATE that opened it */
    uint32_t seq;               /* the stored record's sequence number (0: none) */
    int16_t mounts[SP_PROTO_MAX_SENSORS][4];
    int16_t ref[SP_PROTO_MAX_SENSORS][4];
    int16_t first[SP_PROTO_MAX_SENSORS][4];
    int32_t sum[SP_PROTO_MAX_SENSORS][4];
} sp_calib;

/* Start with the stored calibration when there is one for n_sensors sensors. */
void sp_calib_init(sp_calib *c, uint8_t n_sensors);
/* Open a window of `frames` frames (1..SP_CALIB_MAX_WINDOW) with a stillness limit (sin(theta/2)
 * in Q14) and the segments' N-pose orientations (NULL: identity, the ideal N-pose). */
void sp_calib_begin(sp_calib *c, uint16_t frames, uint16_t max_motion_q14, const int16_t (*ref)[4]);
/* One frame of raw readings (n_sensors x 4): SP_CALIB_MORE, SP_CALIB_DONE or a refusal (the window
 * is closed, the calibration in use stays). */
int sp_calib_add(sp_calib *c, const int16_t (*frame)[4], int16_t *detail);
/* Forget the calibration (stored as an uncalibrated record, so the store stays two-copy safe). */
int sp_calib_clear(sp_calib *c, int16_t *detail);
/* When calibrated: check the raw readings (sp_check_quaternion) and turn them into segment
 * orientations in place. Returns SP_OK or the first failing reading's sp_infer code. */
int sp_calib_apply(const sp_calib *c, int16_t (*sensors)[4], uint8_t n);

#endif /* SP_CALIB_DEVICE_H */
