/* Per-stream sensor history for temporal features: the last `depth` frames of the sensor
 * quaternions (Q14) in a ring, and each sensor's rotation since t - d frames,
 * m = canonical(q(t - d)* (x) q(t)). Mirrors codegen/golden_history.py operation for operation.
 *
 * Use per frame: compute the features with sp_history_motion() (and sp_motion_inputs() for an
 * MLP), then sp_history_push() the frame. STREAM_START and RESET call sp_history_reset(); a
 * stateless INFER uses a reset history, i.e. zero motion, like the first frame of a stream. */
#ifndef SP_HISTORY_H
#define SP_HISTORY_H

#include <stdint.h>

#ifndef SP_HISTORY_MAX_DEPTH
#define SP_HISTORY_MAX_DEPTH 8 /* frames: 0.1 s up to 80 Hz */
#endif
#ifndef SP_HISTORY_MAX_SENSORS
#define SP_HISTORY_MAX_SENSORS 8
#endif

typedef struct sp_history {
    int16_t ring[SP_HISTORY_MAX_DEPTH][SP_HISTORY_MAX_SENSORS][4];
    uint8_t depth;     /* frames held (the largest delta) */
    uint8_t n_sensors; /* quaternions per frame */
    uint8_t seen;      /* frames pushed since the last reset, at most depth */
    uint8_t head;      /* the slot the next frame goes to */
} sp_history;

/* 0 on success, -1 when depth or n_sensors is 0 or above its maximum (h is then left reset). */
int sp_history_init(sp_history *h, unsigned depth, unsigned n_sensors);
/* Forget every frame: the next frame has zero motion. */
void sp_history_reset(sp_history *h);
/* Append one frame of n_sensors quaternions, after its features were computed. */
void sp_history_push(sp_history *h, const int16_t q[][4]);
/* The quaternion of `sensor` d frames back (1 <= d <= depth), or the oldest held when fewer were
 * seen; `now` itself when the history is empty or d is out of range. */
const int16_t *sp_history_past(const sp_history *h, unsigned d, unsigned sensor, const int16_t now[4]);
/* m[s] = canonical(past(d, s)* (x) now[s]) for every sensor. */
void sp_history_motion(const sp_history *h, unsigned d, const int16_t now[][4], int16_t m[][4]);
/* Delta in frames at rate_hz: max(1, (delta_us * rate_hz + 500000) / 1000000), integer division
 * (sparsepose/core/motion.py MotionFeatures.frames, codegen/golden_history.py delta_frames). */
unsigned sp_motion_depth(uint32_t delta_us, uint16_t rate_hz);
/* An MLP's motion inputs: the vector part of m times 2^gain_shift (0..14), int16-saturated. */
void sp_motion_inputs(const int16_t m[4], unsigned gain_shift, int16_t out[3]);

#endif /* SP_HISTORY_H */
