/* Cortex-M port code shared by every board: the calibration loop and a semihosting exit (under
 * qemu: the program's exit status; on a real part with a debugger attached: reported to it). */
#include <stdint.h>

#include "sp_port.h"

/* 2 instructions per iteration (SUBS, BNE; both Thumb-1, so on every Cortex-M): exactly 2 * n. */
void sp_port_known_loop(uint32_t n)
{
#if defined(__ARM_ARCH_6M__) /* gcc writes ARMv6-M code in divided syntax: say SUBS in unified */
    __asm volatile(".syntax unified\n1: subs %0, %0, #1\n bne 1b\n .syntax divided" : "+l"(n) : : "cc");
#else
    __asm volatile("1: subs %0, %0, #1\n bne 1b" : "+l"(n) : : "cc");
#endif
}

static int semihost(int op, void *arg)
{
    register int r0 __asm("r0") = op;
    register void *r1 __asm("r1") = arg;
    __asm volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void sp_port_exit(int code)
{
    /* SYS_EXIT_EXTENDED (0x20): {ADP_Stopped_ApplicationExit, code}; qemu exits with `code` */
    uint32_t block[2] = {0x20026u, (uint32_t)code};
    semihost(0x20, block);
    for (;;) {}
}
