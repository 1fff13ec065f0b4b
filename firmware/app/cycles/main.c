/* Measures ticks per inference and calibrates ticks against a loop of known instruction count.
 * Output (parsed by codegen/budget.py):
 *   calib loop_instructions=N ticks=T empty_ticks=E
 *   infer index=i rc=r ticks=T
 *   half index=h ticks=T            (each learner alone, first vector)
 *   layer half=h index=l macs=M ticks_x8=T   (MLP)
 *   smooth ticks=T bytes=B          (the stream output smoother with both stages, one frame; its state's size)
 *   stack used=B simd=0|1
 */
#include <stdint.h>
#include <string.h>

#include "../common/sp_calib.h"
#include "sp_golden_vectors.h"
#include "sp_infer.h"
#include "sp_kernels.h"
#include "sp_port.h"
#include "sp_print.h"
#include "sp_smooth.h"
#include "sp_types.h"

static sp_workspace ws;
static int16_t sensors[SP_GV_SENSORS][4];
static int16_t pose[SP_NUM_SEGMENTS][4];
static sp_smooth smooth;

int main(void)
{
    sp_port_init();
    sp_calib_print();
    uint32_t t0, smooth_max = 0;
    for (int i = 0; i < SP_GV_COUNT; i++) {
        memcpy(sensors, &sp_gv_inputs[i * SP_GV_SENSORS * 4], sizeof sensors);
        t0 = sp_port_cycles();
        const int rc = sp_infer((const int16_t(*)[4])sensors, pose, &ws);
        const uint32_t dt = sp_port_cycles() - t0;
        /* the stream output smoother: the vectors' poses as one 60 Hz stream (the first frame only
         * initialises), both stages (the slowest setting); the slowest later frame is reported below */
        if (i == 0) sp_smooth_init(&smooth, 60, sp_infer_output_segments(), SP_SMOOTH_MAX_STAGES);
        t0 = sp_port_cycles();
        sp_smooth_step(&smooth, pose);
        const uint32_t ds = sp_port_cycles() - t0;
        if (i > 0 && ds > smooth_max) smooth_max = ds;
        sp_print("infer");
        sp_print_kv("index", i);
        sp_print_kv("rc", rc);
        sp_print_kv("ticks", (int32_t)dt);
        sp_print("\n");
    }
    /* per half (learner), on the first vector */
    memcpy(sensors, &sp_gv_inputs[0], sizeof sensors);
    for (int h = 0; h < 2; h++) {
        t0 = sp_port_cycles();
        sp_infer_half(h, (const int16_t(*)[4])sensors, pose, &ws);
        const uint32_t dt = sp_port_cycles() - t0;
        sp_print("half");
        sp_print_kv("index", h);
        sp_print_kv("ticks", (int32_t)dt);
        sp_print("\n");
    }
    /* per dense layer (MLP, and the MLP member of mlp+nns): 8 repetitions to beat the tick granularity */
    const sp_model_desc *m = sp_model_desc_get();
    for (int h = 0; h < 2 && m->kind != SP_KIND_NNS; h++) {
        for (int l = 0; l < m->halves[h]->n_layers; l++) {
            const sp_dense_layer *L = &m->halves[h]->layers[l];
            memset(ws.act[0].v, 0, sizeof ws.act[0].v);
            t0 = sp_port_cycles();
            for (int r = 0; r < 8; r++) sp_dense(L, ws.act[0].v, ws.act[1].v, ws.acc32);
            const uint32_t dt = sp_port_cycles() - t0;
            sp_print("layer");
            sp_print_kv("half", h);
            sp_print_kv("index", l);
            sp_print_kv("macs", (int32_t)L->n_in * L->n_out);
            sp_print_kv("ticks_x8", (int32_t)dt);
            sp_print("\n");
        }
    }
    sp_print("smooth");
    sp_print_kv("ticks", (int32_t)smooth_max);
    sp_print_kv("bytes", (int32_t)sizeof smooth);
    sp_print("\n");
    sp_print("stack");
    sp_print_kv("used", (int32_t)sp_port_stack_used());
    sp_print_kv("simd", sp_dense_is_simd());
    sp_print("\n");
    sp_port_exit(0);
    return 0;
}
