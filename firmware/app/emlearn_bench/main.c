/* emlearn's float MLP for both halves, timed like app/cycles (SysTick under qemu -icount). */
#include <stdint.h>

#include "../common/sp_calib.h"
#include "emlearn_model.h"
#include "sp_port.h"
#include "sp_print.h"

static float in_upper[EMB_UPPER_IN], out_upper[EMB_UPPER_OUT];
static float in_lower[EMB_LOWER_IN], out_lower[EMB_LOWER_OUT];

int main(void)
{
    sp_port_init();
    sp_calib_print();
    uint32_t t0;
    for (int i = 0; i < EMB_UPPER_IN; i++) in_upper[i] = 0.01f * (float)(i % 7);
    for (int i = 0; i < EMB_LOWER_IN; i++) in_lower[i] = 0.02f * (float)(i % 5);
    for (int rep = 0; rep < 3; rep++) {
        t0 = sp_port_cycles();
        const int32_t e1 = upper_regress(in_upper, EMB_UPPER_IN, out_upper, EMB_UPPER_OUT);
        const int32_t e2 = lower_regress(in_lower, EMB_LOWER_IN, out_lower, EMB_LOWER_OUT);
        const uint32_t dt = sp_port_cycles() - t0;
        sp_print("infer");
        sp_print_kv("index", rep);
        sp_print_kv("rc", e1 | e2);
        sp_print_kv("ticks", (int32_t)dt);
        sp_print("\n");
    }
    sp_print("stack");
    sp_print_kv("used", (int32_t)sp_port_stack_used());
    sp_print("\n");
    sp_port_exit(0);
    return 0;
}
