/* SysTick calibration shared by the measuring apps (cycles, emlearn_bench): a loop of known
 * instruction count is timed and printed as
 *   calib loop_instructions=N ticks=T empty_ticks=E
 * which codegen/budget.py turns into instructions per tick. Header-only so each app stays one
 * translation unit. */
#ifndef SP_CALIB_H
#define SP_CALIB_H

#include <stdint.h>

#include "sp_port.h"
#include "sp_print.h"

#define SP_CALIB_ITERS 200000u

/* Time the known loop and an empty measurement, print the calib line. */
static inline void sp_calib_print(void)
{
    uint32_t t0 = sp_port_cycles();
    const uint32_t empty = sp_port_cycles() - t0;
    t0 = sp_port_cycles();
    sp_port_known_loop(SP_CALIB_ITERS);
    const uint32_t loop = sp_port_cycles() - t0;
    sp_print("calib");
    sp_print_kv("loop_instructions", (int32_t)(2u * SP_CALIB_ITERS));
    sp_print_kv("ticks", (int32_t)loop);
    sp_print_kv("empty_ticks", (int32_t)empty);
    sp_print("\n");
}

#endif /* SP_CALIB_H */
