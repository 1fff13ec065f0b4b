/* SysTick as the cycle counter of a Cortex-M board, and sp_port_init (the board's UART, then
 * SysTick). SysTick runs on the processor clock (SP_BOARD_CPU_HZ); under qemu -icount that clock
 * advances by a fixed time per instruction, so ticks are proportional to instructions
 * (docs/budget.md). 24-bit counter, extended by counting wraps in the interrupt. */
#include <stdint.h>

#include "cortex_m.h"
#include "sp_port.h"

#define SYST_CSR    (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR    (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR    (*(volatile uint32_t *)0xE000E018u)
#define SYST_RELOAD (SP_SYSTICK_PERIOD - 1u)

static volatile uint32_t systick_wraps;

void SysTick_Handler(void) { systick_wraps++; }

void sp_port_init(void)
{
    sp_board_uart_init();
    SYST_RVR = SYST_RELOAD;
    SYST_CVR = 0;
    SYST_CSR = 7u; /* processor clock, interrupt, enable */
}

uint32_t sp_port_cycles(void)
{
    uint32_t hi, lo;
    do {
        hi = systick_wraps;
        lo = SYST_CVR;
    } while (hi != systick_wraps);
    /* lo counts RELOAD..1, 0 (the wrap interrupt fires on reaching 0): ticks within the period */
    return hi * (SYST_RELOAD + 1u) + ((SYST_RELOAD - lo + 1u) & SYST_RELOAD);
}
