/* Cortex-M port core shared by the boards: sp_port_init (the board's UART, then SysTick), the
 * SysTick tick counter, the calibration loop and a semihosting exit. SysTick runs on the processor
 * clock (SP_BOARD_CPU_HZ); under qemu -icount that clock advances by a fixed time per instruction,
 * so ticks are proportional to instructions (docs/budget.md). */
#include <stdint.h>

#include "cortex_m.h"
#include "sp_port.h"

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_RELOAD 0x00FFFFFFu

static volatile uint32_t systick_wraps;

void SysTick_Handler(void) { systick_wraps++; }

void sp_port_init(void) {
    sp_board_uart_init();
    SYST_RVR = SYST_RELOAD;
    SYST_CVR = 0;
    SYST_CSR = 7u; /* processor clock, interrupt, enable */
}

uint32_t sp_port_cycles(void) {
    uint32_t hi, lo;
    do {
        hi = systick_wraps;
        lo = SYST_CVR;
    } while (hi != systick_wraps);
    /* lo counts RELOAD..1, 0 (the wrap interrupt fires on reaching 0): ticks within the period */
    return hi * (SYST_RELOAD + 1u) + ((SYST_RELOAD - lo + 1u) & SYST_RELOAD);
}

/* 2 instructions per iteration (SUBS, BNE; both Thumb-1, so on every Cortex-M): exactly 2 * n. */
void sp_port_known_loop(uint32_t n) { __asm volatile("1: subs %0, %0, #1\n bne 1b" : "+l"(n) : : "cc"); }

static int semihost(int op, void *arg) {
    register int r0 __asm("r0") = op;
    register void *r1 __asm("r1") = arg;
    __asm volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void sp_port_exit(int code) {
    /* SYS_EXIT_EXTENDED (0x20): {ADP_Stopped_ApplicationExit, code}; qemu exits with `code` */
    uint32_t block[2] = {0x20026u, (uint32_t)code};
    semihost(0x20, block);
    for (;;) {
    }
}
