/* Runs every golden vector (MODEL_DIR/sp_golden_vectors.h) through sp_infer and compares codes and
 * poses bit for bit with the golden model. Prints one summary line; exit code = mismatches (max 100). */
#include <stdint.h>
#include <string.h>

#include "sp_golden_vectors.h"
#include "sp_infer.h"
#include "sp_kernels.h"
#include "sp_port.h"
#include "sp_print.h"

static sp_workspace ws;
static int16_t sensors[SP_GV_SENSORS][4];
static int16_t pose[SP_NUM_SEGMENTS][4];

int main(void)
{
    sp_port_init();
    const sp_model_signature *sig = sp_model_signature_get();
    int bad = 0;
    if (memcmp(sig->hash, sp_gv_hash, sizeof sp_gv_hash) != 0 || sig->n_sensors != SP_GV_SENSORS) {
        sp_print("golden: vectors are for another model\n");
        sp_port_exit(100);
    }
    uint32_t tmax = 0;
    for (int i = 0; i < SP_GV_COUNT; i++) {
        memcpy(sensors, &sp_gv_inputs[i * SP_GV_SENSORS * 4], sizeof sensors);
        memset(pose, 0x7f, sizeof pose);
        const uint32_t t0 = sp_port_cycles();
        const int rc = sp_infer((const int16_t(*)[4])sensors, pose, &ws);
        const uint32_t dt = sp_port_cycles() - t0;
        if (rc == SP_OK && dt > tmax) tmax = dt;
        int mismatch = rc != sp_gv_codes[i];
        if (!mismatch && rc == SP_OK) mismatch = memcmp(pose, &sp_gv_poses[i * 23 * 4], sizeof pose) != 0;
        if (mismatch) {
            if (bad < 5) {
                sp_print("mismatch");
                sp_print_kv("vector", i);
                sp_print_kv("rc", rc);
                sp_print_kv("expected_rc", sp_gv_codes[i]);
                for (int s = 0; s < SP_NUM_SEGMENTS && rc == SP_OK; s++) {
                    for (int c = 0; c < 4; c++) {
                        if (pose[s][c] != sp_gv_poses[(i * 23 + s) * 4 + c]) {
                            sp_print_kv("segment", s);
                            sp_print_kv("component", c);
                            sp_print_kv("got", pose[s][c]);
                            sp_print_kv("want", sp_gv_poses[(i * 23 + s) * 4 + c]);
                            s = SP_NUM_SEGMENTS;
                            break;
                        }
                    }
                }
                sp_print("\n");
            }
            bad++;
        }
    }
    sp_print("golden:");
    sp_print_kv("vectors", SP_GV_COUNT);
    sp_print_kv("mismatches", bad);
    sp_print_kv("simd", sp_dense_is_simd());
    sp_print_kv("max_ticks", (int32_t)tmax);
    sp_print(" kind=");
    sp_print(sig->kind);
    sp_print("\n");
    sp_port_exit(bad > 100 ? 100 : bad);
    return 0;
}
