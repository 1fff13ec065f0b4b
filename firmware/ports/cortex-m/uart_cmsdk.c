/* Arm CMSDK APB UART (the MPS2 boards' UART0), polled; the wait for input sleeps (WFI) until a byte
 * arrives or the timeout ends. SP_UART_CMSDK_BASE comes from board.mk.
 *
 * Why sleep: a guest that busy-polls the UART status register under qemu without -icount (a link
 * device, wall-clock time) keeps one host core at 100 % and takes qemu's I/O lock on every MMIO
 * read, so qemu's own main loop (which moves the socket's bytes into the one-byte RX register) and
 * the host client on the other end of the socket starve: measured on the 2-core CI machine, 60 Hz
 * raw-CAN streaming lost or delayed most frames (docs/protocol.md section 7). With WFI the vCPU
 * halts until the UART's RX interrupt or a wake-up timer fires.
 *
 * The sleep needs no interrupt handler: PRIMASK is set around WFI (a pending enabled interrupt wakes
 * WFI even when masked), and the UART's and the timer's NVIC lines are enabled only while asleep and
 * cleared (device flag first, then the NVIC's pending bit) before PRIMASK is released. SysTick (the
 * cycle counter's wrap) is taken as usual once PRIMASK is cleared. The wake-up timer is a CMSDK
 * APB timer counting SP_PORT_CYCLES_PER_MS per ms (its clock is the CPU clock on every MPS2 image);
 * the deadline itself is always checked on sp_port_cycles, the timer only ends the sleep.
 *
 * Where the UART's RX interrupt and the timer are (NVIC numbers): the MPS2 images AN385/386/500
 * (UART0 at 0x40004000: UARTRX0 is IRQ 0, TIMER0 at 0x40000000 is IRQ 8) by default; any other
 * board names them in board.mk: SP_UART_RX_IRQ, SP_WAKE_TIMER_BASE, SP_WAKE_TIMER_IRQ (AN505: the
 * SSE-200 has 32 interrupts of its own, so the FPGA's UART0 RX is IRQ 32, and its TIMER0 is IRQ 3
 * at the Secure alias 0x50000000). */
#include <stdint.h>

#include "cortex_m.h"
#include "sp_port.h"

#define REG(addr)         (*(volatile uint32_t *)(addr))
#define UART_DATA         REG(SP_UART_CMSDK_BASE + 0x00u)
#define UART_STATE        REG(SP_UART_CMSDK_BASE + 0x04u)
#define UART_CTRL         REG(SP_UART_CMSDK_BASE + 0x08u)
#define UART_INTCLEAR     REG(SP_UART_CMSDK_BASE + 0x0Cu)
#define UART_BAUDDIV      REG(SP_UART_CMSDK_BASE + 0x10u)
#define UART_STATE_TXFULL 1u
#define UART_STATE_RXFULL 2u
#define UART_CTRL_TX_RX   3u
#define UART_CTRL_RXINT   8u
#define UART_INT_RX       2u

#if !defined(SP_UART_RX_IRQ) && SP_UART_CMSDK_BASE == 0x40004000u /* MPS2 AN385/AN386/AN500 */
#define SP_UART_RX_IRQ     0
#define SP_WAKE_TIMER_BASE 0x40000000u
#define SP_WAKE_TIMER_IRQ  8
#endif

#ifdef SP_UART_RX_IRQ
#define SP_UART_SLEEP      1
#define TIMER_CTRL         REG(SP_WAKE_TIMER_BASE + 0x00u)
#define TIMER_VALUE        REG(SP_WAKE_TIMER_BASE + 0x04u)
#define TIMER_RELOAD       REG(SP_WAKE_TIMER_BASE + 0x08u)
#define TIMER_INTCLEAR     REG(SP_WAKE_TIMER_BASE + 0x0Cu)
#define TIMER_CTRL_RUN_IRQ 9u /* enable, interrupt enable */
/* NVIC set-enable, clear-enable and clear-pending registers: one bit per IRQ, 32 per word */
#define NVIC_WORD(base, irq) REG((base) + 4u * ((unsigned)(irq) / 32u))
#define NVIC_BIT(irq)        (1u << ((unsigned)(irq) % 32u))
#define NVIC_ISER            0xE000E100u
#define NVIC_ICER            0xE000E180u
#define NVIC_ICPR            0xE000E280u

static void nvic(uint32_t reg)
{
    NVIC_WORD(reg, SP_UART_RX_IRQ) = NVIC_BIT(SP_UART_RX_IRQ);
    NVIC_WORD(reg, SP_WAKE_TIMER_IRQ) = NVIC_BIT(SP_WAKE_TIMER_IRQ);
}
#else
#define SP_UART_SLEEP 0 /* a board with neither: the wait polls */
#endif

void sp_board_uart_init(void)
{
    UART_BAUDDIV = 16;
    UART_CTRL = UART_CTRL_TX_RX | (SP_UART_SLEEP ? UART_CTRL_RXINT : 0u);
}

int sp_port_read(uint8_t *buf, int max)
{
    int n = 0;
    while (n < max && (UART_STATE & UART_STATE_RXFULL)) buf[n++] = (uint8_t)UART_DATA;
    return n;
}

#if SP_UART_SLEEP
/* Halt until a byte is in the RX register or about `cycles` have passed (the timer's interrupt). */
static void sleep_for(uint32_t cycles)
{
    __asm volatile("cpsid i" ::: "memory");
    TIMER_CTRL = 0;
    TIMER_INTCLEAR = 1u;
    UART_INTCLEAR = UART_INT_RX;
    nvic(NVIC_ICPR);
    TIMER_VALUE = cycles;
    TIMER_RELOAD = cycles;
    TIMER_CTRL = TIMER_CTRL_RUN_IRQ;
    nvic(NVIC_ISER);
    /* a byte that came after the caller's check set the RX flag above or after: WFI returns at once */
    if (!(UART_STATE & UART_STATE_RXFULL)) __asm volatile("dsb\n wfi" ::: "memory");
    nvic(NVIC_ICER);
    TIMER_CTRL = 0;
    TIMER_INTCLEAR = 1u;
    UART_INTCLEAR = UART_INT_RX;
    nvic(NVIC_ICPR);
    __asm volatile("cpsie i\n isb" ::: "memory");
}
#endif

int sp_port_wait_input(uint32_t timeout_ms)
{
    const uint32_t t0 = sp_port_cycles(), span = timeout_ms * SP_PORT_CYCLES_PER_MS;
    while (!(UART_STATE & UART_STATE_RXFULL)) {
        const uint32_t spent = sp_port_cycles() - t0;
        if (spent >= span) return 0;
#if SP_UART_SLEEP
        sleep_for(span - spent);
#endif
    }
    return 1;
}

void sp_port_write(const uint8_t *buf, int n)
{
    for (int i = 0; i < n; i++) {
        while (UART_STATE & UART_STATE_TXFULL) {}
        UART_DATA = buf[i];
    }
}
