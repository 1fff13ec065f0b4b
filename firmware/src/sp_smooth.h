/* The stream output smoother: a causal one-euro filter per estimated segment of the answered pose,
 * in integers (codegen/golden_smooth.py is the golden twin and states every step; the constants are
 * SP_SMOOTH_* of sp_scheme.h). Per stream, switched on by STREAM_START flag bit 1 (docs/protocol.md
 * 3.4): the first frame passes unchanged, every later one is pulled towards the previous answer by
 * a factor that rises with the segment's angular speed (never below 1/2: at most one frame of lag).
 * With flag bit 2 a second, identical filter smooths the first one's answers (at most two frames of
 * lag, for learners that jitter more than one stage takes out). INFER never uses it (stateless). */
#ifndef SP_SMOOTH_H
#define SP_SMOOTH_H

#include <stdint.h>

#include "sp_scheme.h" /* SP_NUM_SEGMENTS, SP_SMOOTH_* incl. SP_SMOOTH_MAX_STAGES (generated) */

typedef struct sp_smooth_stage {
    int16_t y[SP_NUM_SEGMENTS][4];    /* the stage's last answer */
    int16_t prev[SP_NUM_SEGMENTS][4]; /* the stage's last input */
    int32_t speed[SP_NUM_SEGMENTS];   /* filtered angular speed of its input, rad/s in Q14 */
} sp_smooth_stage;

typedef struct sp_smooth {
    uint32_t segments;    /* bit s: pose row s is smoothed (the model's output segments) */
    uint16_t rate_hz;     /* the stream's rate, 1..1000 */
    uint16_t speed_alpha; /* the speed estimate's low-pass factor A(SP_SMOOTH_SPEED_CUTOFF_MHZ), Q14 */
    uint8_t started;      /* a frame was answered since the last reset */
    uint8_t stages;       /* filters in series, 1..SP_SMOOTH_MAX_STAGES: stage i + 1 smooths stage i's answer */
    sp_smooth_stage stage[SP_SMOOTH_MAX_STAGES];
} sp_smooth;

/* A(c): round(2^14 * w / (w + 1000 * rate_hz)), w = (c * SP_TWO_PI_Q16) >> 16, c in mHz. */
uint16_t sp_smooth_cutoff_alpha(uint32_t cutoff_mhz, uint16_t rate_hz);
/* A fresh smoother for a stream at rate_hz (1..1000) over the pose rows of the mask `segments`, with
 * `stages` filters in series (clamped to 1..SP_SMOOTH_MAX_STAGES). */
void sp_smooth_init(sp_smooth *s, uint16_t rate_hz, uint32_t segments, uint8_t stages);
/* Forget the stream: the next frame passes unchanged. */
void sp_smooth_reset(sp_smooth *s);
/* Smooth one answered pose in place (unit Q14 quaternions, as sp_infer writes them). */
void sp_smooth_step(sp_smooth *s, int16_t pose[SP_NUM_SEGMENTS][4]);

#endif /* SP_SMOOTH_H */
