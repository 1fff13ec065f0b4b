/* Times sp_sig_verify on a real signed image header (sp_sig_vector.h, written by
 * bench/bench_update.py) and on the same header with one bit flipped; prints
 *   calib loop_instructions=N ticks=T empty_ticks=E
 *   sig good=0 good_ticks=T bad=-1 bad_ticks=T
 * and exits 0 when the good one verifies and the bad one does not. */
#include <stdint.h>
#include <string.h>

#include "sp_calib.h"
#include "sp_port.h"
#include "sp_print.h"
#include "sp_sig.h"
#include "sp_sig_vector.h"

int main(void)
{
    static uint8_t msg[sizeof sp_sig_msg];
    sp_port_init();
    sp_calib_print();
    memcpy(msg, sp_sig_msg, sizeof msg);
    uint32_t t0 = sp_port_cycles();
    const int good = sp_sig_verify(sp_sig_sig, msg, (uint32_t)sizeof msg, sp_sig_pk);
    const uint32_t good_ticks = sp_port_cycles() - t0;
    msg[sizeof msg / 2] ^= 0x10u;
    t0 = sp_port_cycles();
    const int bad = sp_sig_verify(sp_sig_sig, msg, (uint32_t)sizeof msg, sp_sig_pk);
    const uint32_t bad_ticks = sp_port_cycles() - t0;
    sp_print("sig");
    sp_print_kv("good", good);
    sp_print_kv("good_ticks", (int32_t)good_ticks);
    sp_print_kv("bad", bad);
    sp_print_kv("bad_ticks", (int32_t)bad_ticks);
    sp_print("\n");
    sp_port_exit(good == 0 && bad != 0 ? 0 : 1);
    return 0;
}
